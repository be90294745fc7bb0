"""The closed loop against the high-accuracy references, and the batch semantics of the scan."""

import jax.numpy as jnp
import numpy as np
import pytest

from fjtune import Status, load
from fjtune.sim.metrics import summarize
from fjtune.sim.problem import broadcast, stack
from fjtune.sim.simulate import simulate

from helpers import CASES, reference


def build(experiment, *overrides):
    """(robot, controller, one member, settings) of a configured experiment."""
    p = load(experiment, *overrides)
    return p.robot, p.controller, p.params, p.settings


def _run(experiment, *overrides, trajectories=True):
    robot, controller, params, settings = build(experiment, *overrides)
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
    assert res.metrics["status"][0] == Status.OK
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
    for mode in ("blind", "corrected"):  # full 20 s: "corrected" reuses the five cases' program
        res, s = _run("single_link", f"sim.switching={mode}")
        e[mode] = _max_q1_error(res, s, ref)
    assert e["corrected"] < e["blind"] / 20, e


# Batch semantics, all on one program shape family: two_link, 2 s, delays up to 2 s.
SHORT = "sim.t_end=2"


def _members(variations):
    """Single-member params of two_link, varied per dict (keys: gains, tau, scales)."""
    robot, controller, params, settings = build("two_link", SHORT)
    out = []
    for v in variations:
        p = params
        if "gains" in v:
            p = p.replace(gains=jnp.asarray(v["gains"], float))
        if "tau" in v or "scales" in v:
            p = p.replace(plant=p.plant.replace(tau=jnp.asarray(v.get("tau", p.plant.tau), float),
                                                scales=jnp.asarray(v.get("scales", p.plant.scales), float)))
        out.append(p)
    return robot, controller, out, settings


def _batch_and_singles(variations):
    """The batch run whole, and the same members one at a time (chunk_size=1: a loop of single runs)."""
    robot, controller, members, settings = _members(variations)
    kw = dict(controller=controller, settings=settings)
    return simulate(robot, stack(members), **kw).metrics, simulate(robot, stack(members), chunk_size=1, **kw).metrics


def _assert_same(a, b):
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "status"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=0)


def test_batch_equals_loop_of_single_runs_with_per_member_delays():
    batch, singles = _batch_and_singles([
        {},
        {"gains": [3.0, 12.0, 25.0, 30.0, 50.0, 70.0]},
        {"tau": [0.3, 1.7]},
        {"tau": [0.0123, 0.5], "scales": [2.0, 0.5, 1.5]},
    ])
    _assert_same(batch, singles)
    assert len(np.unique(batch["rms_error"])) == 4  # the members really differ


def test_diverging_member_is_flagged_and_others_unchanged():
    batch, singles = _batch_and_singles([
        {}, {"gains": [2.0, 10.0, 20.0, 30.0, 40.0, 6000.0]}, {"tau": [0.5, 1.0]}, {"scales": [0, 0, 0]},
    ])
    assert batch["status"][1] != Status.OK and np.all(batch["status"][[0, 2, 3]] == Status.OK)
    _assert_same(batch, singles)
    stats = summarize(batch)
    assert stats["failures"] == 1 and np.isfinite(stats["rms_error_mean"])
    assert np.isinf(batch["rms_error"][1])  # a failed member reports no number to average


def test_delay_off_the_grid_matches_finer_grid():
    """tau = 1.0005 s is not a multiple of dt = 1 ms; at dt = 0.5 ms it is."""
    off = ("plant.tau1=1.0005", "plant.tau2=0.9995", "sim.tau_max=2", SHORT)
    coarse, _ = _run("two_link", *off)
    fine, _ = _run("two_link", *off, "sim.dt=0.0005", "sim.save_every=0.001")
    assert np.abs(coarse.trajectories["q1"] - fine.trajectories["q1"]).max() < 1e-8
    # and the half-step shift of the delays is resolved: on-grid delays give a different run
    on, _ = _run("two_link", "plant.tau1=1.0", "plant.tau2=1.0", "sim.tau_max=2", SHORT)
    assert np.abs(coarse.trajectories["q1"] - on.trajectories["q1"]).max() > 1e-7


def test_float32_is_safe_for_the_measures():
    """float32 (sim.precision=float32) stays within the 1e-5 rad target and 0.5 % on the measures."""
    ref = reference("E42")
    robot, controller, params, settings = build("two_link")
    res = simulate(robot, broadcast(params, 1), controller=controller, settings=settings,
                   trajectories=True, dtype=jnp.float32)
    assert res.trajectories["q1"].dtype == np.float32
    assert _max_q1_error(res, settings, ref) < 1e-5
    np.testing.assert_allclose(res.metrics["rms_error"][0], ref["metrics"]["rms_e_10_20"], rtol=5e-3)
    np.testing.assert_allclose(res.metrics["ultimate_bound"][0], ref["metrics"]["ub_max_abs_e_10_20"], rtol=5e-3)
