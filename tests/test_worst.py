"""The worst case searched (``python -m fjtune worst``, fjtune.worst, fjtune.sim.uncertainty):
the box against the Monte-Carlo draws it mirrors, the model's validity over it against closed
forms, the directional derivatives by two methods and central differences, the search against a
brute-force scan of a one-dimensional box, the record and its replay with ``simulate``, bad input.

Every simulation is single_link over 0.5 s (a few small programs, reused through the cache).
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune import FjtuneError
from fjtune.cli import main
from fjtune.sim.montecarlo import draw
from fjtune.sim.uncertainty import box_from, check_valid
from fjtune.worst import Search, worst_case
from fjtune.worst.probe import Probe
from fjtune.worst.search import iterations_for

from helpers import assert_refused

SHORT = ("sim.t_end=0.5", "sim.progress=false")
# one coordinate: the initial offset (every other range a point)
ONE_D = (
    "montecarlo.amp_factor=[1,1]",
    "montecarlo.freq_factor=[1,1]",
    "montecarlo.phase_jitter=0",
    "montecarlo.dist_factor=[1,1]",
    "montecarlo.init_offset=0.3",
)
SMALL = ("worst.budget=60", "worst.first_batch=8", "worst.starts=2", "worst.directions=3")


def config(*overrides):
    return fjtune.config.load_config("single_link", *SHORT, *overrides)


def problem(*overrides):
    return fjtune.config.problem_from(config(*overrides))


def test_the_box_holds_every_monte_carlo_draw_at_its_coordinates():
    cfg = fjtune.config.load_config("two_link", *SHORT)
    p = fjtune.config.problem_from(cfg)
    mc, base = cfg.montecarlo, p.params
    box = box_from(p.robot, base, mc)
    # two_link: 8 perturbed parameters (amplitude, frequency, phase), 14 coefficients, 2 joints
    assert box.size == 3 * 8 + 14 + 2 and len(set(box.names)) == box.size
    draws = draw(base, mc, 3, np.arange(16))
    z = box.coordinates(base, draws)
    assert z.shape == (16, box.size) and np.all((z > 0) & (z < 1))  # uniform draws: strictly inside
    again = box.members(base, jnp.asarray(z))
    perturbed = np.asarray(base.plant.pert_amp) != 0
    for leaf, mask in (
        ("pert_amp", perturbed),
        ("pert_freq", perturbed),
        ("pert_phase", perturbed),
        ("dist_coef", slice(None)),
        ("tau", slice(None)),
    ):
        np.testing.assert_allclose(
            np.asarray(getattr(again.plant, leaf))[:, mask],
            np.asarray(getattr(draws.plant, leaf))[:, mask],
            rtol=1e-13,
            atol=1e-15,
        )
    np.testing.assert_allclose(np.asarray(again.x0), np.asarray(draws.x0), atol=1e-15)
    np.testing.assert_array_equal(np.asarray(again.gains), np.asarray(draws.gains))
    # the corners are the ranges' ends
    ends = box.members(base, jnp.asarray(np.stack([np.zeros(box.size), np.ones(box.size)])))
    amp = np.asarray(base.plant.pert_amp)
    np.testing.assert_allclose(np.asarray(ends.plant.pert_amp)[:, perturbed], np.outer(mc.amp_factor, amp[perturbed]))
    np.testing.assert_allclose(np.asarray(ends.x0)[:, :2] - np.asarray(base.x0)[:2], [[-0.05] * 2, [0.05] * 2])
    # a drawn delay is a coordinate of its own
    tau_box = box_from(p.robot, base, dataclasses.replace(mc, tau2=[0.5, 3.0]))
    assert tau_box.names[-1] == "tau2" and tau_box.size == box.size + 1


def test_validity_over_the_box_matches_the_closed_form():
    """single_link: J = theta_3 = 1 and M = theta_0 = 1, each perturbed by 0.2 sin: both stay
    positive iff 1 - 0.2 X > 0 for the largest amplitude factor X, i.e. X < 5."""
    p = problem()
    mc = config().montecarlo
    check_valid(p.robot, p.params, dataclasses.replace(mc, amp_factor=[0.5, 4.9]))
    with pytest.raises(FjtuneError) as e:
        check_valid(p.robot, p.params, dataclasses.replace(mc, amp_factor=[0.5, 5.1]))
    assert e.value.key == "montecarlo.amp_factor" and "J1 = -0.02" in str(e.value)
    check_valid(
        p.robot,
        p.params.replace(plant=p.params.plant.replace(scales=jnp.asarray([0.5, 1.0, 1.0]))),
        dataclasses.replace(mc, amp_factor=[0.5, 9.9]),
    )  # perturbation scale 1/2: X < 10


@pytest.fixture(scope="module")
def probe():
    p = problem()
    box = box_from(p.robot, p.params, config().montecarlo)
    return Probe(p.robot, p.controller, p.settings, p.params, box, "ultimate_bound", power=16)


def test_directional_derivatives_agree_by_jvp_forward_and_central_differences(probe):
    rng = np.random.default_rng(1)
    d = probe.box.size
    z = rng.uniform(0.2, 0.8, (2, d))
    v = rng.standard_normal((2, 3, d))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    center, slopes = probe.jvp(z, v)
    h = 1e-4
    c0, moved = probe.differences(z, h * v)
    fd = (moved.smooth - c0.smooth[:, None]) / h
    plus = probe.values(np.concatenate([z[k] + 1e-5 * v[k] for k in range(2)])).smooth.reshape(2, 3)
    minus = probe.values(np.concatenate([z[k] - 1e-5 * v[k] for k in range(2)])).smooth.reshape(2, 3)
    central = (plus - minus) / 2e-5
    np.testing.assert_allclose(center.smooth, c0.smooth, rtol=1e-12)  # the same runs, two programs
    np.testing.assert_allclose(slopes, central, rtol=1e-5, atol=1e-9 * np.abs(central).max())
    np.testing.assert_allclose(fd, central, rtol=2e-2, atol=1e-3 * np.abs(central).max())  # O(h) apart
    # the stand-in is a p-norm mean of |e| over the window: below the maximum, within points^(1/p)
    points = probe.settings.n_steps // 2 + 1
    assert np.all(c0.smooth <= c0.true) and np.all(c0.smooth >= c0.true / points ** (1 / 16))


def test_the_search_finds_the_brute_force_maximum_of_a_one_dimensional_box():
    """The initial offset alone (31-point scan): the peak torque is largest at one end, with a
    lower local maximum at the other; starts from the worst draws reach the global one."""
    c = config(*ONE_D)
    p = fjtune.config.problem_from(c)
    box = box_from(p.robot, p.params, c.montecarlo)
    assert box.names == ("init_offset[0]",)
    scan = fjtune.simulate(p, box.members(p.params, jnp.linspace(0.0, 1.0, 31)[:, None]), step=p.step).metrics
    # the library takes the search and the ranges as objects (the worst verb builds them from worst.*)
    search = Search(measure="peak_torque", budget=40, first_batch=8, starts=4, directions=1, compare=False)
    wc = worst_case(p, search, c.montecarlo, seed=c.seed)
    assert wc.metrics["peak_torque"] >= np.max(scan.peak_torque) * (1 - 1e-6)
    assert wc.metrics["peak_torque"] >= wc.montecarlo["first_batch"]["max"]
    spent = sum(wc.compute[k] for k in ("first_batch", "ascent", "final"))
    assert spent <= 40 and wc.compute["ascent"] == iterations_for(40, 8, 4, 1) * 4 * 2


def test_a_search_is_checked_when_built_and_the_command_line_names_its_keys(tmp_path, capsys):
    """Search(...) refuses a bad field by its name; the worst verb says the config's key."""
    with pytest.raises(FjtuneError) as e:
        Search(step=2.0)
    assert e.value.key == "search.step"
    with pytest.raises(FjtuneError) as e:
        Search(budget=10, first_batch=8, starts=4, directions=1)
    assert e.value.key == "search.budget"
    out = tmp_path / "run"
    assert_refused(
        ["worst", "+experiment=single_link", "worst.step=2", f"hydra.run.dir={out}"], "worst.step=2", tmp_path, capsys
    )


def test_the_verb_writes_the_worst_plant_and_it_replays(tmp_path, monkeypatch):
    monkeypatch.setattr("sys.argv", ["fjtune"])
    out = tmp_path / "run"
    main(["worst", "+experiment=single_link", *SHORT, *SMALL, f"hydra.run.dir={out}"])
    rec = json.loads((out / "worst.json").read_text())
    assert (out / "worst_progress.png").stat().st_size > 0
    worst = rec["worst"]["measures"]
    mc = rec["montecarlo"]
    assert mc["budget"]["draws"] == 60 and rec["ratio"] == pytest.approx(worst["ultimate_bound"] / mc["budget"]["max"])
    assert worst["ultimate_bound"] >= mc["first_batch"]["max"]  # the starts are candidates themselves
    assert sum(rec["compute"][k] for k in ("first_batch", "ascent", "final")) <= 60
    best = [r["trial_true"] for r in rec["ascent"]["trace"]]
    assert max(best) == pytest.approx(max(r["top_true"] for r in rec["ascent"]["trace"]))
    overrides = rec["worst"]["replay"]["overrides"]
    assert "sim.t_end=0.5" in overrides and any(o.startswith("plant.pert_amp=") for o in overrides)
    again = fjtune.load("single_link", *overrides)
    plant = rec["worst"]["plant"]
    for k in ("pert_amp", "pert_freq", "pert_phase", "dist_coef", "tau"):
        assert np.asarray(getattr(again.params.plant, k)).tolist() == plant[k]  # every digit
    res = fjtune.simulate(again, again.batch(2 * jax.device_count()))
    for k in ("ultimate_bound", "rms_error", "peak_torque"):
        assert float(res.metrics.column(k)[0]) == pytest.approx(worst[k], rel=1e-9), k


BAD = {
    "measure": (["worst.measure=max_error"], "worst.measure='max_error': must be one of ultimate_bound"),
    "box upside down": (["montecarlo.amp_factor=[1.5,0.5]"], "montecarlo.amp_factor=[1.5, 0.5]: must be [lo, hi]"),
    "inertia": (["montecarlo.amp_factor=[0.5,6]"], "montecarlo.amp_factor=[0.5, 6.0]: the box must keep"),
    "budget": (["worst.budget=10"], "worst.budget=10: must be >="),
    "starts": (["worst.starts=20", "worst.first_batch=8"], "worst.starts=20"),
    "step": (["worst.step=2"], "worst.step=2"),
    "gradient": (["worst.gradient=reverse"], "worst.gradient='reverse'"),
    "nothing uncertain": (list(ONE_D[:-1]) + ["montecarlo.init_offset=0"], "montecarlo='ranges'"),
    "draw": (["montecarlo.draw=3"], "montecarlo.draw=3"),
    "stand-in grid": (["worst.save_every=0.0015"], "worst.save_every=0.0015: must be a multiple of 0.001 s"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys):
    overrides, expected = BAD[case]
    assert_refused(
        ["worst", "+experiment=single_link", *SHORT, *SMALL, *overrides, f"hydra.run.dir={tmp_path / 'run'}"],
        expected,
        tmp_path,
        capsys,
    )


# ---- robust tuning ---------------------------------------------------------------------------


def test_robust_tuning_trains_against_the_worst_case_and_reports_it(tmp_path, monkeypatch):
    """tune.adversary=true on two_link over 1 s (the tuning tests' program): each round's plant,
    re-simulated here at that round's gains and step, has the measure the round reports, at least
    that of every plant the round started from; the design comes from the last batch, and
    tune.json gives the worst case searched against the start's and the tuned gains."""
    monkeypatch.setattr("sys.argv", ["fjtune"])
    out = tmp_path / "tune"
    args = [
        "+experiment=two_link",
        "sim.t_end=1",
        "sim.progress=false",
        "tune.steps=5",
        "tune.train_seeds=4",
        "tune.heldout_seeds=4",
        "tune.adversary=true",
        "tune.adversary_every=2",
        "tune.adversary_iterations=1",
        "worst.measure=rms_error",
        "worst.starts=2",
        "worst.directions=1",
        "worst.first_batch=4",
        "worst.budget=16",
    ]
    main(["tune", *args, f"hydra.run.dir={out}"])
    rec = json.loads((out / "tune.json").read_text())
    rounds = rec["adversary"]
    assert [r["round"] for r in rounds] == [0, 1]  # after evaluations 2 and 4
    cfg = fjtune.config.load_config("two_link", "sim.t_end=1")
    p = fjtune.config.problem_from(cfg)
    box = box_from(p.robot, p.params, cfg.montecarlo)
    train = draw(p.params, cfg.montecarlo, cfg.seed, np.arange(4))
    settings = dataclasses.replace(p.settings, dt=rounds[0]["dt"])
    for r in rounds:
        gains = jnp.asarray(r["gains"])
        worst = box.members(p.params.replace(gains=gains), jnp.asarray([r["point"]]))
        batch = jax.tree.map(
            lambda a, b: jnp.concatenate([a, b]), train.replace(gains=jnp.broadcast_to(gains, (4, 6))), worst
        )
        m = fjtune.simulate(p.robot, batch, settings=settings).metrics.rms_error  # one step, no verification
        assert m[-1] == pytest.approx(r["value"], rel=1e-9) and r["value"] >= max(r["starts"])
        train = jax.tree.map(lambda a, b: a.at[-1].set(b[0]), train, worst)
    feasible = [i for i, f in enumerate(rec["training"]["feasible"]) if f]
    assert (
        rec["training"]["best_step"] is None or rec["training"]["best_step"] >= 4
    )  # the last batch: from evaluation 4
    assert feasible and rec["training"]["evaluations"] == 5  # no early stop
    for label in ("initial",) + (("tuned",) if rec["tuned"] else ()):
        w = rec["worst_case"][label]
        assert w["measures"]["status"] in ("ok", "diverged", "non-finite")
        assert w["measures"]["rms_error"] >= w["first_batch_max"] * (1 - 1e-9) or w["measures"]["status"] != "ok"
