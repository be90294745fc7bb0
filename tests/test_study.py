"""Sweeps: grid expansion, Monte-Carlo reproducibility, agreement with the engine, resume, the
multirun aggregate, the joblib launcher, bad input, and sharding over simulated devices.

Every simulation here is single_link over 0.2 s in chunks of 8 with 4 draws per grid point, so
that one compiled program (4 time signatures per chunk) serves all of them; the subprocesses
find it in the persistent compilation cache.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import fjtune
from fjtune.cli import main
from fjtune.config import AxisConfig, SweepConfig, compose, names
from fjtune.sim.montecarlo import DRAW_BLOCK, draw, draw_one
from fjtune.sim.params import GAIN_NAMES, stack
from fjtune.sim.simulate import simulate
from fjtune.study.grid import grid_from
from fjtune.study.samples import sample_params
from fjtune.verbs import sweep as sweep_verb

REPO = Path(__file__).resolve().parent.parent
# 300: gains far too high for dt = 1 ms: with the step forced and verification off (the tiny
# sweep's settings) the integrator fails there, which is what the failure bookkeeping needs.
SCALES = [0.5, 1.0, 2.0, 300.0]
SEEDS = 4
TINY = [
    "+experiment=single_link",
    "sim.t_end=0.2",
    "sim.chunk_size=8",
    "sim.progress=false",
    "sim.dt=0.001",
    "sim.verify=false",
    f"sweep.seeds={SEEDS}",
    "sweep.axes=[{key:gains.scale,values:[" + ",".join(map(str, SCALES)) + "]}]",
]
MEASURES = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque")


def config(*overrides):
    """The tiny sweep's config, as ``python -m fjtune sweep`` composes and checks it."""
    (cfg,) = compose([*TINY, *overrides], verb="sweep")
    sweep_verb.validate(cfg)
    return cfg


def build(cfg):
    """(robot, controller, one member, settings) of a config."""
    p = fjtune.config.problem_from(cfg)
    return p.robot, p.controller, p.params, p.settings


def read_csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def column(rows, name) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The tiny sweep, run once: (its config, its run directory, its sweep.json)."""
    tmp = tmp_path_factory.mktemp("sweep")
    cfg = config(f"sweep.store={tmp / 'store'}")
    out = tmp / "run"
    return cfg, out, sweep_verb.main(cfg, out)


# ---- grid ------------------------------------------------------------------------------------


def test_grid_is_the_product_of_its_axes_in_spec_order():
    grid = grid_from(
        SweepConfig(
            axes=[
                AxisConfig(key="gains.k2", start=1.0, stop=100.0, num=3, log=True),
                AxisConfig(key="plant.tau1", start=0.0, stop=1.0, num=5),
                AxisConfig(key="reference.omega", values=[2.0, 0.5]),
            ],
            seeds=7,
        )
    )
    np.testing.assert_allclose(grid.values[0], [1.0, 10.0, 100.0], rtol=1e-14)  # log: geometric
    np.testing.assert_allclose(grid.values[1], [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-15)
    pts = grid.points
    assert pts.shape == (3 * 5 * 2, 3) and grid.n_samples == 3 * 5 * 2 * 7
    assert len({tuple(p) for p in pts}) == len(pts)  # every combination once
    # First axis slowest, last fastest: point p = ((i * 5) + j) * 2 + k.
    np.testing.assert_array_equal(pts[(2 * 5 + 3) * 2 + 0], [100.0, 0.75, 2.0])
    ids = np.arange(grid.n_samples)
    assert np.array_equal(np.bincount(grid.point_of(ids)), np.full(30, 7))
    assert set(grid.seed_of(ids)) == set(range(7))


def test_without_montecarlo_each_point_runs_once_with_no_draw():
    grid = grid_from(SweepConfig(axes=[AxisConfig(key="gains.scale", values=[1.0, 2.0])], seeds=0))
    assert grid.n_samples == 2 and list(grid.seed_of(np.arange(2))) == [-1, -1]


def test_montecarlo_draws_do_not_depend_on_chunking_or_order():
    cfg = config()
    _, _, base, _ = build(cfg)
    grid = grid_from(cfg.sweep)
    mc = cfg.montecarlo
    ids = np.arange(grid.n_samples)
    whole = sample_params(base, grid, mc, cfg.seed, ids)
    parts = [sample_params(base, grid, mc, cfg.seed, c) for c in (ids[:8], ids[8:])]
    order = np.random.default_rng(1).permutation(ids)
    shuffled = sample_params(base, grid, mc, cfg.seed, order)
    chunked = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    for a, b, c in zip(*(jax.tree.leaves(t) for t in (whole, chunked, shuffled))):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.asarray(a)[order], c)
    amp = np.asarray(whole.plant.pert_amp)
    # Common random numbers: draw j is the same plant at every grid point, and draws differ.
    np.testing.assert_array_equal(amp[0 * SEEDS + 1], amp[2 * SEEDS + 1])
    assert not np.array_equal(amp[1], amp[2])
    other_seed = sample_params(base, grid, mc, cfg.seed + 1, ids)
    assert not np.array_equal(amp, np.asarray(other_seed.plant.pert_amp))


def test_a_draw_is_its_key_alone_on_either_side_of_a_block():
    """Member b of a batch is ``draw_one`` of its own key fold_in(PRNGKey(seed), ids[b]), drawn by
    itself op by op (no blocks, no jit): in the first block, the second (padded) one, and for a
    batch of per-member bases."""
    cfg = config()
    _, _, base, _ = build(cfg)
    mc, seed = cfg.montecarlo, cfg.seed + 3
    ids = np.arange(100, 100 + DRAW_BLOCK + 9)
    batch = draw(base, mc, seed, ids)
    bases = stack([base.replace(gains=base.gains * (1 + j / 8)) for j in range(ids.size)])
    per_member = draw(bases, mc, seed, ids)
    for b in (0, 5, DRAW_BLOCK - 1, DRAW_BLOCK, ids.size - 1):
        key = jax.random.fold_in(jax.random.PRNGKey(seed), np.uint32(ids[b]))
        alone = draw_one(base, mc, key)
        for a, e in zip(jax.tree.leaves(batch), jax.tree.leaves(alone)):
            np.testing.assert_array_equal(np.asarray(a)[b], np.asarray(e))
        own = draw_one(jax.tree.map(lambda a: jax.numpy.asarray(a)[b], bases), mc, key)  # noqa: B023 called within the iteration
        for a, e in zip(jax.tree.leaves(per_member), jax.tree.leaves(own)):
            np.testing.assert_array_equal(np.asarray(a)[b], np.asarray(e))
    assert not np.array_equal(np.asarray(batch.plant.pert_amp)[0], np.asarray(batch.plant.pert_amp)[DRAW_BLOCK])


# ---- the verb ---------------------------------------------------------------------------------


def test_sweep_equals_a_direct_simulate_of_the_same_points(swept):
    cfg, out, _ = swept
    robot, controller, base, settings = build(cfg)
    # Independently of the sweep's own code: scale the gains by hand, then draw per seed.
    members = [base.replace(gains=base.gains * s) for s in SCALES for _ in range(SEEDS)]
    params = draw(stack(members), cfg.montecarlo, cfg.seed, np.tile(np.arange(SEEDS), len(SCALES)))
    direct = simulate(robot, params, controller=controller, settings=settings, chunk_size=8).metrics
    rows = read_csv(out / "samples.csv")
    assert len(rows) == len(SCALES) * SEEDS
    for m in MEASURES:
        np.testing.assert_array_equal(column(rows, m), direct.column(m), err_msg=m)
    assert [r["status"] for r in rows] == [("ok", "diverged", "non-finite")[s] for s in direct.status]
    np.testing.assert_array_equal(np.array([[float(r[g]) for g in GAIN_NAMES] for r in rows]), np.asarray(params.gains))
    np.testing.assert_array_equal(column(rows, "tau1"), np.asarray(params.plant.tau[:, 0]))
    assert [int(r["seed"]) for r in rows] == list(np.tile(np.arange(SEEDS), len(SCALES)))


def test_failures_are_counted_never_averaged(swept):
    _, out, record = swept
    rows = read_csv(out / "samples.csv")
    ok = np.array([r["status"] == "ok" for r in rows])
    scale = column(rows, "gains.scale")
    assert not ok[scale == 300.0].any() and ok[scale < 300.0].all()  # the point of the fixture
    s = record["summary"]
    assert s["failures"] == (~ok).sum() and s["count"] == len(rows)
    assert s["ultimate_bound_mean"] == pytest.approx(column(rows, "ultimate_bound")[ok].mean(), rel=1e-12)
    points = read_csv(out / "summary.csv")
    assert len(points) == len(SCALES) and [float(p["gains.scale"]) for p in points] == SCALES
    assert float(points[-1]["failure_rate"]) == 1.0 and points[-1]["ultimate_bound_median"] == "nan"
    assert float(points[0]["failure_rate"]) == 0.0 and int(points[0]["count"]) == SEEDS


def test_run_directory_has_tables_record_and_figures(swept):
    _, out, _ = swept
    for f in ("samples.csv", "summary.csv", "sweep.json", "bound_vs_gains.scale.png", "histograms.png"):
        assert (out / f).stat().st_size > 0, f
    rec = json.loads((out / "sweep.json").read_text())
    t = rec["timings"]
    assert t["engine_s"] >= t["engine_compile_s"] >= 0 and t["engine_run_s"] > 0 and t["total_s"] >= t["engine_s"]
    assert rec["versions"]["jax"] and rec["config"]["sweep"]["seeds"] == SEEDS
    assert rec["chunks"] == {"size": 8, "count": 2, "computed": [0, 1], "reused": [], "replaced": []}


def test_samples_csv_has_every_drawn_number_and_a_sample_replays_bit_for_bit(swept, tmp_path, monkeypatch):
    """``simulate montecarlo.draw=SEED`` at a sample's axis value is that sample: the plant of
    samples.csv's drawn columns, and the same measures to the last bit."""
    cfg, out, _ = swept
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the CLI hands its own argv to Hydra
    rows = read_csv(out / "samples.csv")
    drawn = [
        k for k in rows[0] if k.rsplit("_", 1)[0] in ("pert_amp", "pert_freq", "pert_phase", "dist_coef", "init_offset")
    ]
    assert len(drawn) == 3 * 5 + 7 + 1  # single_link: 5 perturbed parameters, 7 coefficients, 1 joint
    base = fjtune.load("single_link", "sim.t_end=0.2").params
    for i in (2, 7, 9):  # gains.scale 0.5, 1 and 2; in 2 and 7 a batch of one differs in the last bits
        r = rows[i]
        replay = ["sim.t_end=0.2", f"gains.scale={r['gains.scale']}", f"montecarlo.draw={r['seed']}"]
        p = fjtune.load("single_link", *replay).params
        plant = {
            f"{name}_{j}": v
            for name in ("pert_amp", "pert_freq", "pert_phase", "dist_coef")
            for j, v in enumerate(np.asarray(getattr(p.plant, name)))
        }
        plant["init_offset_0"] = float(p.x0[0] - base.x0[0])
        assert {k: float(r[k]) for k in drawn} == plant
        assert [float(r["tau1"]), float(r["tau2"])] == np.asarray(p.plant.tau).tolist()
        run = tmp_path / f"replay{i}"
        main(["simulate", "+experiment=single_link", *replay, f"hydra.run.dir={run}"])
        m = json.loads((run / "metrics.json").read_text())
        assert {k: m[k] for k in MEASURES} == {k: float(r[k]) for k in MEASURES} and m["status"] == r["status"]
        assert m["parameters"]["montecarlo"]["draw"] == int(r["seed"])


def test_two_axis_grid_gets_a_heat_map(tmp_path):
    cfg = config(
        "sweep.axes=[{key:gains.k2,values:[5,20]},{key:gains.k4,values:[30,120]}]", f"sweep.store={tmp_path / 'store'}"
    )
    sweep_verb.main(cfg, tmp_path / "run")
    assert (tmp_path / "run" / "bound_heatmap.png").stat().st_size > 0
    points = read_csv(tmp_path / "run" / "summary.csv")
    assert [(float(p["gains.k2"]), float(p["gains.k4"])) for p in points] == [(5, 30), (5, 120), (20, 30), (20, 120)]


def test_resume_recomputes_only_the_missing_chunk(swept, tmp_path):
    cfg, out, record = swept
    store = Path(record["store"])
    kept = store / "chunk_00000.npz"
    stamp = kept.stat().st_mtime_ns
    (store / "chunk_00001.npz").unlink()  # as if interrupted during the second chunk
    again = sweep_verb.main(cfg, tmp_path / "rerun")
    assert again["hash"] == record["hash"]
    assert again["chunks"]["computed"] == [1] and again["chunks"]["reused"] == [0]
    assert kept.stat().st_mtime_ns == stamp
    assert (tmp_path / "rerun" / "samples.csv").read_text() == (out / "samples.csv").read_text()


def test_fresh_recomputes_and_other_configs_keep_their_own_store(swept, tmp_path):
    cfg, out, record = swept
    fresh = sweep_verb.main(config(f"sweep.store={cfg.sweep.store}", "sweep.fresh=true"), tmp_path / "fresh")
    assert fresh["hash"] == record["hash"] and fresh["chunks"]["computed"] == [0, 1]
    other = sweep_verb.main(config(f"sweep.store={cfg.sweep.store}", "gains.k1=3"), tmp_path / "other")
    assert other["hash"] != record["hash"] and other["store"] != record["store"]
    assert (tmp_path / "fresh" / "samples.csv").read_text() == (out / "samples.csv").read_text()


@pytest.mark.parametrize("experiment", names())
def test_every_experiment_has_a_default_sweep(experiment):
    (cfg,) = compose([f"+experiment={experiment}"], verb="sweep")
    sweep_verb.validate(cfg)
    assert grid_from(cfg.sweep).n_samples > 0
    fjtune.load(experiment)  # the sweep group leaves other verbs be


# ---- command line: multirun, launchers, bad input ----------------------------------------------


def cli(*args, env=None, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fjtune", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        timeout=600,
    )


def test_multirun_with_the_joblib_launcher_aggregates_one_row_per_job(tmp_path):
    r = cli(
        "sweep",
        "-m",
        *TINY,
        "gains.k1=2,3",
        "hydra/launcher=local",
        f"hydra.sweep.dir={tmp_path / 'mr'}",
        f"sweep.store={tmp_path / 'store'}",
        "sweep.figures=false",
        cwd=tmp_path,
    )  # any working dir
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in r.stdout + r.stderr
    rows = read_csv(tmp_path / "mr" / "aggregate.csv")
    assert [row["job"] for row in rows] == ["0", "1"] and [row["gains.k1"] for row in rows] == ["2", "3"]
    for row in rows:
        assert int(row["count"]) == len(SCALES) * SEEDS and int(row["failures"]) == SEEDS
        assert float(row["engine_compile_s"]) >= 0  # each job's compile time, measured in the job
        assert (tmp_path / "mr" / row["job"] / "samples.csv").exists()


BAD = {
    "unknown key": (["sweep.axes=[{key:gains.k9,values:[1]}]"], "must be one of gains.k1, gains.k2"),
    "empty axis": (["sweep.axes=[{key:gains.k2,values:[]}]"], "empty axis"),
    "empty range": (["sweep.axes=[{key:gains.k2,start:1,stop:2,num:0}]"], "must be >= 1"),
    "empty grid": (["sweep.axes=[]", "sweep.seeds=0"], "empty grid"),
    "log through zero": (["sweep.axes=[{key:plant.tau1,start:0,stop:2,num:3,log:true}]"], "cannot pass through 0"),
    "negative seeds": (["sweep.seeds=-1"], "sweep.seeds=-1"),
    "bad value": (["sweep.axes=[{key:gains.k2,values:[5,-1]}]"], "gains.k2=-1"),
    "same key twice": (["sweep.axes=[{key:gains.k2,values:[1]},{key:gains.k2,values:[2]}]"], "appears twice"),
    "drawn and swept": (["sweep=delays", "montecarlo.tau1=[0.5,1.0]"], "conflicts with montecarlo.tau1"),
    "buffer too short": (["sweep=delays", "sim.tau_max=2"], "'plant.tau1=3': sim.tau_max=2.0"),
    "bad job in multirun": (["-m", "gains.k2=5,-1"], "gains.k2=-1"),
    # splitting one sweep over jobs or processes (tests/test_scaleout.py runs the good cases)
    "shard not i/N": (["sweep.shard=half"], "sweep.shard='half': must be i/N"),
    "shard i >= N": (["sweep.shard=2/2"], "sweep.shard='2/2': must be i/N"),
    "more shards than chunks": (["sweep.shard=1/2"], "the sweep has 1 chunk(s): N must be <= 1"),
    "shard and merge": (["sweep.shard=0/2", "sweep.merge=true"], "sweep.merge=True: merges every shard's chunks"),
    "merge and fresh": (["sweep.merge=true", "sweep.fresh=true"], "sweep.fresh=True: with sweep.merge=true"),
    "shard and distributed": (["sweep.shard=0/2", "sweep.distributed=true"], "or one job over processes"),
    "merge of nothing": (["sweep.merge=true"], "sweep.merge=True: no chunk of this sweep in"),
    "process id alone": (["sweep.process_id=1"], "sweep.process_id=1: needs sweep.distributed=true"),
    "process id too big": (
        ["sweep.distributed=true", "sweep.num_processes=2", "sweep.process_id=2"],
        "sweep.process_id=2: must be in [0, sweep.num_processes=2)",
    ),
    "no processes": (["sweep.distributed=true", "sweep.num_processes=0"], "sweep.num_processes=0: must be >= 1"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys):
    overrides, expected = BAD[case]
    args = [
        "sweep",
        "+experiment=single_link",
        *overrides,
        f"hydra.run.dir={tmp_path / 'run'}",
        f"hydra.sweep.dir={tmp_path / 'mr'}",
        f"sweep.store={tmp_path / 'store'}",
    ]
    with pytest.raises(SystemExit) as exit_:
        main(args)
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2
    assert len(err.splitlines()) == 1 and err.startswith("fjtune: error:") and expected in err, err
    assert list(tmp_path.iterdir()) == []


def test_unwritable_store_is_refused_before_anything_runs(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = cli("sweep", "+experiment=single_link", f"sweep.store={blocker / 'store'}", f"hydra.run.dir={tmp_path / 'run'}")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "sweep.store=" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


# ---- scale-out ---------------------------------------------------------------------------------


def test_another_device_count_gives_the_same_numbers_in_other_chunks(swept, tmp_path):
    cfg, out, _ = swept
    devices = 1 if jax.device_count() > 1 else 2  # simulated CPU devices, other than this process's
    r = cli(
        "sweep",
        *TINY,
        "sim.chunk_size=4",
        f"hydra.run.dir={tmp_path / 'run'}",
        f"sweep.store={tmp_path / 'store'}",
        "sweep.figures=false",
        env={"XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    rec = json.loads((tmp_path / "run" / "sweep.json").read_text())
    assert rec["devices"] == devices and rec["chunks"]["size"] == 4 and rec["chunks"]["count"] == 4
    sharded, single = read_csv(tmp_path / "run" / "samples.csv"), read_csv(out / "samples.csv")
    for m in (*MEASURES, "k1", "tau1"):
        np.testing.assert_array_equal(column(sharded, m), column(single, m), err_msg=m)
    assert [r["status"] for r in sharded] == [r["status"] for r in single]


def test_csv_text_keeps_every_rows_columns_and_round_trips_floats():
    """A table whose rows differ in their keys (a front point with no design has a reason, not
    numbers) gets every column; a missing cell is empty; floats read back exactly."""
    import csv as _csv
    import io as _io

    from fjtune.study.tables import csv_text

    rows = [{"design": "tuned", "rms_error": 0.1 + 0.2}, {"design": "tuned", "no_design": "none met the goals"}]
    back = list(_csv.DictReader(_io.StringIO(csv_text(rows))))
    assert list(back[0]) == ["design", "rms_error", "no_design"]
    assert float(back[0]["rms_error"]) == 0.1 + 0.2 and back[0]["no_design"] == ""
    assert back[1]["rms_error"] == "" and back[1]["no_design"] == "none met the goals"
