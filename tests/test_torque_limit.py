"""Actuator limits in the plant: the torque that reaches the joints saturates, in the forward
run and in the sensitivities; the measures stay the commanded torque's."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

import fjtune
from fjtune.sim import tangent
from fjtune.sim.montecarlo import draw
from fjtune.sim.params import StepControl, broadcast, with_gains
from fjtune.sim.simulate import simulate
from fjtune.tune.sensitivity import sensitivity_fn

# Example 4.1 with every perturbation, delayed term and disturbance off: J q2'' + B q2' +
# K (q2 - q1) = sat(u) exactly, so the actuator equation can be checked from the trajectory.
NOMINAL = [
    "sim.t_end=1",
    "uncertainty.perturbation_scale=0",
    "uncertainty.delayed_term_scale=0",
    "uncertainty.disturbance_scale=0",
]


def test_the_actuator_sees_the_saturated_torque_and_the_measures_the_commanded_one():
    limit = 15.0
    p = fjtune.load("single_link", *NOMINAL, f"plant.torque_limit={limit}")
    res = simulate(p, trajectories=True)
    tr = {k: v[0] for k, v in res.trajectories.items()}
    u = tr["u"][:, 0]
    assert np.abs(u).max() > 1.5 * limit  # the command goes well past the limit
    np.testing.assert_allclose(res.metrics.peak_torque[0], np.abs(u).max(), rtol=1e-12)
    # the saturated fraction: grid points with |u| over the limit, counted from the trajectory
    np.testing.assert_allclose(res.metrics.saturated_fraction[0], np.mean(np.abs(u) > limit), rtol=1e-12)
    # q2'' from the saved q2' (central differences) against J q2'' + B q2' + K (q2 - q1) = sat(u)
    th = np.asarray(p.robot.theta0)  # [M, mgl, K, J, B]
    h = res.t[1] - res.t[0]
    q2dd = (tr["q2d"][2:, 0] - tr["q2d"][:-2, 0]) / (2 * h)
    rest = lambda v: (v - th[4] * tr["q2d"][1:-1, 0] - th[2] * (tr["q2"][1:-1, 0] - tr["q1"][1:-1, 0])) / th[3]
    smooth = np.abs(np.abs(u[1:-1]) - limit) > 2.0  # away from the kinks
    sat_err = np.abs(q2dd - rest(np.clip(u[1:-1], -limit, limit)))[smooth]
    raw_err = np.abs(q2dd - rest(u[1:-1]))[smooth & (np.abs(u[1:-1]) > limit + 2)]
    assert sat_err.max() < 1e-2 * np.abs(q2dd).max()  # O(h^2) differencing error
    assert raw_err.min() > 1.0  # the unsaturated command would not explain the motion


def test_no_limit_is_the_paper_plant_exactly():
    a = simulate(fjtune.load("two_link", "sim.t_end=1")).metrics
    b = simulate(fjtune.load("two_link", "sim.t_end=1", "plant.torque_limit=null")).metrics
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque"):
        np.testing.assert_array_equal(a.column(k), b.column(k))
    assert a.saturated_fraction[0] == 0


def test_per_joint_limits_and_a_sweep_axis_set_the_member_like_the_config_key():
    cfg = fjtune.config.load_config("two_link", "sim.t_end=1", "plant.torque_limit=[20,30]")
    p = fjtune.config.problem_from(cfg)
    np.testing.assert_array_equal(np.asarray(p.params.plant.torque_limit), [20.0, 30.0])
    from fjtune.study.axes import set_axes

    batch = set_axes(broadcast(p.params, 2), {"plant.torque_limit": jnp.asarray([10.0, 20.0])})
    swept = simulate(p, batch).metrics
    for i, v in enumerate((10.0, 20.0)):
        direct = simulate(fjtune.load("two_link", "sim.t_end=1", f"plant.torque_limit={v}")).metrics
        np.testing.assert_array_equal(swept.rms_error[i], direct.rms_error[0])
    assert swept.saturated_fraction[0] > swept.saturated_fraction[1] > 0


def test_sensitivities_through_active_saturation_match_central_differences():
    """d(rms error, rms torque, smooth peak)/d(log gains) with the limit active: the tuner's forward
    sensitivities (the saturation's derivative 0 where it is active) against central differences
    of fjtune.simulate at the same fixed step. The batch is the tuning tests' (two_link, 1 s, four
    training draws; the limit is a number of the batch), so both share their compiled programs."""
    cfg = fjtune.config.load_config("two_link", "sim.t_end=1", "plant.torque_limit=25")
    p = fjtune.config.problem_from(cfg)
    train = draw(p.params, cfg.montecarlo, cfg.seed, np.arange(4))
    train = train.replace(gains=jnp.broadcast_to(p.params.gains, train.gains.shape))
    theta = np.log(np.asarray(p.params.gains))
    out = sensitivity_fn(p.robot, p.controller, p.settings, train, tuple(range(6)), 4)(theta)
    assert np.all(np.asarray(out.ok))

    def measures(th):
        m = simulate(
            p.robot,
            with_gains(train, np.exp(th)),
            controller=p.controller,
            settings=p.settings,
            step=StepControl(auto=False, verify=False),
        ).metrics
        return np.stack([m.column(k) for k in tangent.MEASURES], axis=1), m.saturated_fraction  # (4, 3), (4,)

    _, frac = measures(theta)
    assert np.all((0.01 < frac) & (frac < 0.9)), frac  # the limit is active for part of every run
    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        fd = (measures(theta + e)[0] - measures(theta - e)[0]) / (2 * h)  # (4, 3)
        ad = np.stack([np.asarray(getattr(out, f"d_{k}"))[:, j] for k in tangent.MEASURES], axis=1)
        np.testing.assert_allclose(ad, fd, rtol=2e-3, atol=1e-6 * np.abs(fd).max())
