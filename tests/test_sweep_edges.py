"""Sweep paths that run in every real study and had no test: the short last chunk, a damaged
resume store, the axes other than the gains, and float32 through a sweep.

Each is checked against an independent source: the engine called directly on samples built by
hand, or ``fjtune.load`` of the config key an axis stands for. The sweeps are the tiny ones of
test_study.py (single_link, 0.2 s, chunks of 8), so they share its compiled programs.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from test_study import MEASURES, SEEDS, build, column, config, read_csv

import fjtune
from fjtune.sim.montecarlo import draw
from fjtune.sim.params import stack
from fjtune.sim.simulate import simulate
from fjtune.study import sweep as sweep_lib
from fjtune.study.grid import grid_from
from fjtune.study.samples import sample_params
from fjtune.study.sweep import STORED_NAMES
from fjtune.verbs import sweep as sweep_verb

# 3 points x 4 draws = 12 samples in chunks of 8: the second chunk has 4 samples.
SHORT_SCALES = [0.5, 1.0, 2.0]
SHORT = "sweep.axes=[{key:gains.scale,values:[" + ",".join(map(str, SHORT_SCALES)) + "]}]"


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """The 12-sample sweep, run once: (config, run directory, sweep.json)."""
    tmp = tmp_path_factory.mktemp("short")
    cfg = config(SHORT, f"sweep.store={tmp / 'store'}", "sweep.figures=false")
    return cfg, tmp / "run", sweep_verb.main(cfg, tmp / "run")


def by_hand(cfg, scales):
    """Samples built without the sweep's code: the gains scaled by hand, then draw per seed."""
    _, _, base, _ = build(cfg)
    members = [base.replace(gains=base.gains * s) for s in scales for _ in range(SEEDS)]
    return draw(stack(members), cfg.montecarlo, cfg.seed, np.tile(np.arange(SEEDS), len(scales)))


# ---- the short last chunk ------------------------------------------------------------------------


def test_short_last_chunk_holds_exactly_its_samples(short):
    """The last chunk is filled up to the chunk size with samples from the start (one program
    for all chunks); what is stored and tabled must be samples 8..11 only, as the engine
    computes them when given exactly those four."""
    cfg, out, record = short
    assert record["samples"] == 12 and record["chunks"]["count"] == 2
    robot, controller, _, settings = build(cfg)
    last = by_hand(cfg, SHORT_SCALES[2:])  # samples 8..11: gains.scale 2, draws 0..3
    direct = simulate(robot, last, controller=controller, settings=settings).metrics
    with np.load(Path(record["store"]) / "chunk_00001.npz") as z:
        stored = {k: z[k] for k in z.files}
    assert {len(v) for v in stored.values()} == {4}  # the filler is not kept
    np.testing.assert_array_equal(stored["gains"], np.asarray(last.gains))
    np.testing.assert_array_equal(stored["pert_amp"], np.asarray(last.plant.pert_amp))
    rows = read_csv(out / "samples.csv")
    assert [int(r["sample"]) for r in rows] == list(range(12))
    for m in (*MEASURES, "status", "t_final"):
        np.testing.assert_array_equal(stored[m], direct.column(m), err_msg=m)
        if m != "status":
            np.testing.assert_array_equal(column(rows[8:], m), direct.column(m), err_msg=m)
    assert [r["status"] for r in rows[8:]] == list(fjtune.Status.labels(direct.status))


# ---- chunks computed together ----------------------------------------------------------------------


def test_groups_are_runs_of_consecutive_chunks_within_the_size(monkeypatch):
    monkeypatch.setattr(sweep_lib, "GROUP_MEMBERS", 20)
    assert sweep_lib.groups([0, 1, 2, 3, 5, 6, 9], 8) == [[0, 1], [2, 3], [5, 6], [9]]
    assert sweep_lib.groups([0, 1], 64) == [[0], [1]]  # a chunk over the size is a group of its own


def test_chunks_verified_together_give_the_numbers_of_chunks_verified_one_by_one(tmp_path, monkeypatch):
    """Verification on, every member re-run (verify_fraction=1): the 12-sample sweep as one group
    (one simulate call, its re-runs one batch) and chunk by chunk store the same arrays, bit for bit."""
    extra = ("sim.verify=true", "sim.verify_fraction=1", "sweep.figures=false")
    together = sweep_verb.main(config(SHORT, *extra, f"sweep.store={tmp_path / 'a'}"), tmp_path / "ra")
    monkeypatch.setattr(sweep_lib, "GROUP_MEMBERS", 1)
    apart = sweep_verb.main(config(SHORT, *extra, f"sweep.store={tmp_path / 'b'}"), tmp_path / "rb")
    assert together["chunks"]["computed"] == apart["chunks"]["computed"] == [0, 1]
    for k in range(2):
        name = f"chunk_{k:05d}.npz"
        with np.load(Path(together["store"]) / name) as a, np.load(Path(apart["store"]) / name) as b:
            assert a["verified"].all() and len(a["verified"]) == (8, 4)[k]
            for key in STORED_NAMES:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name} {key}")


# ---- a damaged store ------------------------------------------------------------------------------


def _truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(b"not an npz at all\n" * 10)


def _short_arrays(path: Path) -> None:  # a whole npz, one sample short
    with np.load(path) as z:
        arrays = {k: z[k][:-1] for k in z.files}
    np.savez(path, **arrays)


def _one_array_missing(path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "ultimate_bound"}
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    "damage",
    [_truncated, _garbage, _short_arrays, _one_array_missing],
    ids=["truncated", "garbage", "wrong length", "array missing"],
)
def test_a_damaged_chunk_is_recomputed_not_used(short, tmp_path, damage):
    cfg, out, record = short
    store = tmp_path / "store"
    shutil.copytree(Path(cfg.sweep.store), store)
    chunk = store / record["hash"] / "chunk_00000.npz"
    damage(chunk)
    again = sweep_verb.main(config(SHORT, f"sweep.store={store}", "sweep.figures=false"), tmp_path / "run")
    assert again["hash"] == record["hash"]
    assert again["chunks"]["computed"] == [0] and again["chunks"]["reused"] == [1]
    assert again["chunks"]["replaced"] == [0]
    assert (tmp_path / "run" / "samples.csv").read_text() == (out / "samples.csv").read_text()
    with np.load(chunk) as z:  # written whole again
        assert set(STORED_NAMES) <= set(z.files) and {len(z[k]) for k in z.files} == {8}


# ---- the axes besides the gains --------------------------------------------------------------------

# Two values each: delays shorter than the 0.2 s run (a longer one only reads the constant
# initial history) and within the configured buffer (2 s); sampling times multiples of dt.
AXES = {
    "plant.tau1": ([0.05, 0.15], []),
    "plant.tau2": ([0.1, 0.02], []),
    "uncertainty.perturbation_scale": ([0.0, 2.0], []),
    "uncertainty.delayed_term_scale": ([0.0, 2.0], []),
    "uncertainty.disturbance_scale": ([0.0, 2.0], []),
    "reference.omega": ([0.5, 2.0], []),
    "controller.sample_time": ([0.001, 0.004], ["controller.kind=difference"]),
}


@pytest.mark.parametrize("key", list(AXES))
def test_an_axis_sets_the_member_as_its_config_key_does(key, tmp_path):
    """A 2-point sweep of ``key`` at Monte-Carlo draw 0 against ``fjtune.load(KEY=VALUE,
    montecarlo.draw=0)`` simulated directly: the same member, the same measures."""
    values, extra = AXES[key]
    axis = f"sweep.axes=[{{key:{key},values:[{values[0]},{values[1]}]}}]"
    cfg = config(axis, "sweep.seeds=1", *extra, f"sweep.store={tmp_path / 'store'}", "sweep.figures=false")
    sweep_verb.main(cfg, tmp_path / "run")
    rows = read_csv(tmp_path / "run" / "samples.csv")
    grid = grid_from(cfg.sweep)
    swept = sample_params(build(cfg)[2], grid, cfg.montecarlo, cfg.seed, np.arange(2), cfg.gains.scale)
    loaded = [
        fjtune.load("single_link", "sim.t_end=0.2", "sim.dt=0.001", *extra, f"{key}={v}", "montecarlo.draw=0")
        for v in values
    ]
    for j, (p, row) in enumerate(zip(loaded, rows)):
        for a, b in zip(jax.tree.leaves(p.params), jax.tree.leaves(swept)):  # every number of the member
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[j], err_msg=f"{key}={values[j]}")
        m = simulate(p).metrics
        for name in MEASURES:
            # a batch of one and a chunk of eight may differ in the last bits (test_study's replay)
            assert float(row[name]) == pytest.approx(float(m.column(name)[0]), rel=1e-12, abs=0), (key, values[j], name)
        assert row["status"] == fjtune.Status.labels(m.status)[0] == "ok"
    assert any(rows[0][m] != rows[1][m] for m in MEASURES), f"{key}: both values give the same measures"


# ---- float32 through a sweep ----------------------------------------------------------------------

# Largest relative difference float32 vs float64 of any measure (rms_error, ultimate_bound,
# peak_torque, rms_torque) of an ok sample of the 12-sample sweep, measured 2026-12-15: 1.16e-5
# (float32's epsilon is 1.2e-7; 200 steps with gains up to 2 x 80). The tolerance is about 4x that.
FLOAT32_MEASURED = 1.16e-5
FLOAT32_RTOL = 5e-5


def test_float32_sweep_runs_and_agrees_with_float64_to_float32_accuracy(short, tmp_path):
    cfg64, out64, _ = short
    cfg = config(SHORT, "sim.precision=float32", f"sweep.store={tmp_path / 'store'}", "sweep.figures=false")
    rec = sweep_verb.main(cfg, tmp_path / "run")
    with np.load(Path(rec["store"]) / "chunk_00000.npz") as z:
        assert z["rms_error"].dtype == np.float32 and z["gains"].dtype == np.float32
    r32, r64 = read_csv(tmp_path / "run" / "samples.csv"), read_csv(out64 / "samples.csv")
    assert [r["status"] for r in r32] == [r["status"] for r in r64]
    ok = np.array([r["status"] == "ok" for r in r64])
    worst = max(float(np.max(np.abs(column(r32, m)[ok] / column(r64, m)[ok] - 1))) for m in MEASURES)
    print(f"float32 vs float64, largest relative difference: {worst:.3g}")
    assert worst > 1e-9  # float32 was used (float64 would agree to ~1e-15)
    assert worst <= FLOAT32_RTOL, f"{worst:.3g} (measured {FLOAT32_MEASURED:.3g} when written)"
