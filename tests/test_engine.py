"""The closed loop against the high-accuracy references, and the batch semantics of the scan."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from fjtune.config import build
from fjtune.sim.metrics import OK, summarize
from fjtune.sim.problem import broadcast, stack
from fjtune.sim.simulate import simulate

from helpers import CASES, compose, reference


def _run(experiment, *overrides, trajectories=True):
    robot, controller, params, settings = build(compose(experiment, *overrides))
    res = simulate(robot, broadcast(params, 1), controller=controller, settings=settings,
                   trajectories=trajectories)
    return res, settings


def _max_q1_error(res, settings, ref):
    """max |q1 - q1_ref| over the saved times, which are a subset of the reference's 1 ms grid."""
    stride = int(round(settings.save_every / 1e-3))
    q1 = res.trajectories["q1"][0]
    rq1 = ref["q1"].reshape(len(ref["t"]), -1)[::stride][: len(q1)]
    return np.abs(q1[: len(rq1)] - rq1).max()


@pytest.mark.parametrize("experiment", list(CASES))
def test_five_cases_match_reference(experiment):
    """Default dt = 1 ms over the full 20 s: q1 within 1e-6 rad (target 1e-5), measures 0.5 %."""
    ref = reference(CASES[experiment])
    res, settings = _run(experiment)
    assert res.metrics["status"][0] == OK
    assert _max_q1_error(res, settings, ref) < 1e-6
    m = ref["metrics"]
    if experiment != "single_link_nominal":  # there the error is ~1e-10: reference accuracy
        np.testing.assert_allclose(res.metrics["rms_error"][0], m["rms_e_10_20"], rtol=5e-3)
        np.testing.assert_allclose(res.metrics["ultimate_bound"][0], m["ub_max_abs_e_10_20"], rtol=5e-3)
    np.testing.assert_allclose(res.metrics["peak_torque"][0], m["max_abs_u"], rtol=5e-3)


def test_accurate_setting_reaches_1e7():
    ref = reference("E42")
    res, settings = _run("two_link", "sim.dt=0.0005", "sim.t_end=12")
    assert _max_q1_error(res, settings, ref) < 1e-7


def test_convergence_order_on_nominal_case():
    """Halving dt on the smooth nominal case: RK4's fourth order (slope of log error)."""
    ref = reference("E41_nominal")
    errs = []
    for dt in (0.008, 0.004):
        res, s = _run("single_link_nominal", f"sim.dt={dt}", f"sim.save_every={dt}", "sim.t_end=4")
        errs.append(_max_q1_error(res, s, ref))
    order = np.log2(errs[0] / errs[1])
    assert 3.5 < order < 4.6, (errs, order)


def test_switch_placement_beats_blind_stepping():
    ref = reference("E41")
    e = {}
    for mode in ("blind", "corrected"):
        res, s = _run("single_link", f"sim.switching={mode}", "sim.t_end=8")
        e[mode] = _max_q1_error(res, s, ref)
    assert e["corrected"] < e["blind"] / 20, e


def _members(experiment, variations, t_end=2.0):
    """Single-member params varied per dict in ``variations`` (keys: gains, tau, scales)."""
    robot, controller, params, settings = build(compose(experiment, f"sim.t_end={t_end}"))
    out = []
    for v in variations:
        p = params
        if "gains" in v:
            p = p.replace(gains=jnp.asarray(v["gains"], float))
        if "tau" in v or "scales" in v:
            p = p.replace(plant=p.plant.replace(tau=jnp.asarray(v.get("tau", p.plant.tau), float),
                                                scales=jnp.asarray(v.get("scales", p.plant.scales), float)))
        out.append(p)
    settings = dataclasses.replace(settings, tau_max=2.0)
    return robot, controller, out, settings


def _assert_same(a, b):
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "status"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=0)


def test_batch_equals_loop_of_single_runs_with_per_member_delays():
    variations = [
        {},
        {"gains": [3.0, 12.0, 25.0, 30.0, 50.0, 70.0]},
        {"tau": [0.3, 1.7]},
        {"tau": [0.0123, 0.5], "scales": [2.0, 0.5, 1.5]},
    ]
    robot, controller, members, settings = _members("two_link", variations)
    batch = simulate(robot, stack(members), controller=controller, settings=settings).metrics
    for i, p in enumerate(members):
        single = simulate(robot, broadcast(p, 1), controller=controller, settings=settings).metrics
        _assert_same({k: v[i : i + 1] for k, v in batch.items()}, single)
    # Chunking changes nothing.
    chunked = simulate(robot, stack(members), controller=controller, settings=settings, chunk_size=3).metrics
    _assert_same(batch, chunked)


def test_delay_off_the_grid_matches_finer_grid():
    """tau = 1.0005 s is not a multiple of dt = 1 ms; at dt = 0.5 ms it is."""
    coarse, s1 = _run("single_link", "plant.tau1=1.0005", "plant.tau2=1.9995", "sim.t_end=6")
    fine, s2 = _run("single_link", "plant.tau1=1.0005", "plant.tau2=1.9995", "sim.t_end=6",
                    "sim.dt=0.0005", "sim.save_every=0.001")
    assert np.abs(coarse.trajectories["q1"] - fine.trajectories["q1"]).max() < 1e-7
    # and the delay matters at this resolution: the on-grid delays give a visibly different run
    base, _ = _run("single_link", "sim.t_end=6")
    assert np.abs(coarse.trajectories["q1"] - base.trajectories["q1"]).max() > 1e-5


def test_diverging_member_is_flagged_and_others_unchanged():
    variations = [{}, {"gains": [2.0, 10.0, 20.0, 30.0, 40.0, 6000.0]}, {"tau": [0.5, 1.0]}]
    robot, controller, members, settings = _members("two_link", variations, t_end=1.0)
    batch = simulate(robot, stack(members), controller=controller, settings=settings).metrics
    assert batch["status"][1] != OK and batch["status"][0] == OK and batch["status"][2] == OK
    for i in (0, 2):
        single = simulate(robot, broadcast(members[i], 1), controller=controller, settings=settings).metrics
        _assert_same({k: v[i : i + 1] for k, v in batch.items()}, single)
    stats = summarize(batch)
    assert stats["failures"] == 1 and np.isfinite(stats["rms_error_mean"])
