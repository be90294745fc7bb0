"""Gain tuning: gradients, the search space, the optax loop, the objective and the CLI verb.

The simulation tests share one configuration (two_link, 1 s, 4 training members) with the
CLI run, so that they share its compiled programs.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import optax
import pytest

import fjtune
from fjtune.cli import main
from fjtune.sim.montecarlo import draw
from fjtune.sim.params import GAIN_NAMES, StepControl, with_gains
from fjtune.tune import Optimiser, Space, Tuning, tune
from fjtune.tune.loop import Descent, Evaluation, descend, optimizer
from fjtune.tune.objective import Objective, cost, cvar, member_costs, value_and_grad
from fjtune.tune.sensitivity import sensitivity_fn
from fjtune.tune.transforms import GoalsAt, augmented_lagrangian, finite_value_only, onto_linearized_goals

from helpers import compile_events, loop_copies, step_arithmetic

SHORT = ["+experiment=two_link", "sim.t_end=1", "sim.progress=false"]
TRAIN = 4

# jax.jacfwd of the forward run, the reference the tuner's sensitivities replaced: its own
# programs compile for about a minute per process, so its cases run with -m slow, not in CI
# (the sensitivities, which the tuner uses, keep every case here).
JACFWD = pytest.param("jacfwd", marks=pytest.mark.slow)


def setup(overrides=()):
    c = fjtune.config.load_config("two_link", *SHORT[1:], *overrides)  # SHORT[0] is +experiment=two_link
    p = fjtune.config.problem_from(c)
    base = p.params
    return c, p.robot, p.controller, base, p.settings, draw(base, c.montecarlo, c.seed, np.arange(TRAIN))


# ---- gradients ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def measure_fd():
    """(a measure function per gradient mode, the base log-gains, the plain forward run's
    measures there, central differences of them), shared by both modes' tests. The differences
    come from ``fjtune.simulate`` at the same fixed step: forward runs alone, not the code that
    carries the tangents."""
    c, robot, kind, base, settings, train = setup()
    train = train.replace(gains=jnp.broadcast_to(base.gains, train.gains.shape))
    make = lambda gradient: sensitivity_fn(robot, kind, settings, train, tuple(range(6)), TRAIN, gradient=gradient)
    theta = np.log(np.asarray(base.gains))

    def forward(th):
        return fjtune.simulate(
            robot,
            with_gains(train, np.exp(th)),
            controller=kind,
            settings=settings,
            step=StepControl(auto=False, verify=False),
        ).metrics

    h = 1e-5  # in log-gain: truncation ~h^2, rounding ~1e-16 / h, both far below the tolerance
    fd = {name: np.zeros((TRAIN, 6)) for name in ("rms_error", "rms_torque")}
    for j in range(6):
        up, dn = forward(theta + h * np.eye(6)[j]), forward(theta - h * np.eye(6)[j])
        for name in fd:
            fd[name][:, j] = (up.column(name) - dn.column(name)) / (2 * h)
    return make, theta, forward(theta), fd


@pytest.mark.parametrize("gradient", ["sensitivity", JACFWD])
def test_gradients_match_central_differences(gradient, measure_fd):
    make, theta, s0, fd = measure_fd
    s = make(gradient)(theta)
    assert np.all(np.asarray(s.ok))
    for name, d in fd.items():
        # Both modes' primal is the plain forward run's.
        np.testing.assert_allclose(getattr(s, name), s0.column(name), rtol=1e-12)
        ad = np.asarray(getattr(s, f"d_{name}"))
        for j in range(6):
            scale = np.max(np.abs(d[:, j]))
            assert np.max(np.abs(ad[:, j] - d[:, j])) <= 1e-4 * scale, (name, GAIN_NAMES[j], ad[:, j], d[:, j])


def test_the_sensitivities_chunks_are_at_most_a_tile_per_device_and_give_the_same_numbers(monkeypatch):
    """Twice the gradient tests' batch with the CPU tile at half of it per device: two chunks of
    the tests' own size (its compiled program), against the batch as one chunk; each member's
    measures and derivatives are its own, whatever the chunking (the derivatives to rounding)."""
    import jax

    from fjtune.sim import engine
    from fjtune.tune import sensitivity

    c, robot, kind, base, settings, _ = setup()
    batch = draw(base, c.montecarlo, c.seed, np.arange(2 * TRAIN))
    make = lambda: sensitivity_fn(robot, kind, settings, batch, tuple(range(6)), 2 * TRAIN)
    theta = np.log(np.asarray(base.gains))
    calls = []
    counted = lambda *a: calls.append(a[1].gains.shape[0]) or sensitivity._by_tangents(*a)
    monkeypatch.setitem(sensitivity.GRADIENTS, "sensitivity", counted)
    whole = make()(theta)
    assert calls == [2 * TRAIN]
    calls.clear()
    monkeypatch.setattr(engine, "CPU_TILE", TRAIN // jax.device_count())  # chunks of TRAIN
    split = make()(theta)
    assert calls == [TRAIN, TRAIN] and jax.default_backend() == "cpu"
    for name in ("rms_error", "rms_torque", "smooth_peak"):
        np.testing.assert_allclose(getattr(split, name), getattr(whole, name), rtol=1e-13, atol=0)
        # Another chunk shape is other compiled code: the derivatives agree to rounding, relative
        # to each gain's largest (measured 1e-17 absolute on a component 1e-4 of its column's).
        d, ref = np.asarray(getattr(split, f"d_{name}")), np.asarray(getattr(whole, f"d_{name}"))
        assert np.all(np.abs(d - ref) <= 1e-12 * np.max(np.abs(ref), axis=0)), name


@pytest.mark.parametrize("gradient", ["sensitivity", JACFWD])
def test_a_new_theta_reuses_the_compiled_sensitivities(gradient, measure_fd):
    """Only theta changes from one evaluation to the next: no trace and no compile per call (a
    fresh closure as a static argument had made each evaluation trace, lower and fetch its
    program again)."""
    make, theta, _, _ = measure_fd
    fn = make(gradient)
    first = fn(theta)
    with compile_events() as events:
        second = fn(theta + 0.01)
    assert events == {"traces": 0, "compiles": 0}
    assert np.all(np.isfinite(second.d_rms_error)) and not np.array_equal(first.d_rms_error, second.d_rms_error)


def _lowered(program: str):
    """The gradient tests' batch, placed as fjtune.simulate and sensitivity_fn place it, lowered
    for one of the three launches: the same programs, so their compilations come from the cache
    (the step, not the run's length, is what takes the time)."""
    import jax

    from fjtune.sim import engine, shard
    from fjtune.sim.engine import Engine, _reference_rows
    from fjtune.tune import sensitivity

    c, robot, kind, base, settings, train = setup()
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), with_gains(train, base.gains))
    stepper = Engine(robot, kind, settings).stepper(settings.dt)
    rows, idx = _reference_rows(params)
    params, rows = shard.place(params, rows)
    theta, free = jnp.log(jnp.asarray(base.gains)), tuple(range(6))
    if program == "forward":
        return engine._run.full.lower(
            stepper, params, rows, idx, shared_delays=True, save_stride=0, jac_points=StepControl().jac_points
        )
    if program == "sensitivity":
        return sensitivity._tangent_run.full.lower(
            stepper, params, rows, idx, theta, shared_delays=True, param_fn=sensitivity.log_gains_setter(free)
        )
    return sensitivity._by_jacfwd.lower(stepper, params, rows, idx, theta, True, free)


# The sensitivities' program split over the devices is the suite's costliest compile (32 s cold):
# its two HLO checks (no buffer copies, no collectives), guards of throughput rather than of any
# number, run with -m slow; the forward run's stay in CI.
SENSITIVITY_HLO = pytest.param("sensitivity", marks=pytest.mark.slow)


@pytest.mark.parametrize("program", ["forward", SENSITIVITY_HLO, JACFWD])
def test_no_compiled_step_copies_the_delay_buffer(program):
    """The delay buffer (buffer_len x 6n x B, and its tangents) is written in place in every
    step of every launch: the forward run, the sensitivities and jax.jacfwd of the forward run.
    Reads at the top of a step that only a derivative used were not ordered before the write,
    and XLA copied the whole buffer twice in every step of jacfwd (found on 12-16); the step now
    carries its windows from the step before."""
    import jax

    settings = setup()[4]
    hlo = _lowered(program).compile().as_text()
    local = TRAIN // jax.device_count()  # the compiled program is one device's share of the batch
    shape = rf"f64\[(?:\d+,)*{settings.buffer_len}(?:,\d+)+,{local}\]"  # the buffer or its tangents, any axis order
    assert re.search(shape, hlo) and "body=" in hlo, "no buffer of that shape, or no loop, in the program"
    assert not loop_copies(hlo, shape)


@pytest.mark.parametrize("program", ["forward", SENSITIVITY_HLO, JACFWD])
def test_no_launch_split_over_devices_waits_on_another_device(program):
    """Members never interact, so a launch split over the devices needs no collective. With
    shared delays the windows' offset was member 0's, which the other device had to be sent: an
    all-reduce in every forward and sensitivity program, at which XLA:CPU's two devices, with a
    Monte-Carlo batch's chunks queued, waited on each other until XLA aborted the process (2 of
    4 runs of 4096 members on 12-17, with and without whole loops). The offset is now that of the
    reference rows' first member, replicated on every device."""
    import jax

    assert jax.device_count() >= 2  # the suite's configure(): one device per core
    hlo = _lowered(program).compile().as_text()
    assert not re.findall(r" (all-reduce|all-gather|all-to-all|collective-permute|reduce-scatter)(?:-start)?\(", hlo)


def test_the_sensitivities_step_is_one_loop_that_does_not_repeat_its_arithmetic():
    """The compiled sensitivities' step against the program it was given (12-17, two_link):
    with every RK4 stage's tangents fused into the later stages' tangent kernels it did 2.15x
    the adds, subtracts, multiplies and divides; with them computed once
    (fjtune.fusion.tangents_computed_once) 1.53x, 1.75x is the bound. And no loop inside the
    step: setting the free gains by a scatter made XLA:CPU loop over them there, every step
    (step_arithmetic finds exactly one innermost loop)."""
    import jax

    lowered = _lowered("sensitivity")
    given = step_arithmetic(lowered.as_text(dialect="hlo")) / TRAIN  # per member: the program given is the
    compiled = step_arithmetic(lowered.compile().as_text()) / (
        TRAIN // jax.device_count()
    )  # batch, the compiled one a device's share
    assert given > 0 and compiled / given < 1.75


# ---- the loop on a toy problem (no simulation) -------------------------------------------


def test_apply_if_finite_skips_a_non_finite_step():
    target = np.array([1.0, -2.0])
    calls = []

    def evaluate(theta):
        calls.append(len(calls))
        theta = np.asarray(theta)
        g = 2 * (theta - target)
        if len(calls) == 3:
            return Evaluation(float("nan"), g)  # a nan cost with a finite gradient: skipped all the same
        if len(calls) == 5:
            return Evaluation(1.0, np.array([np.nan, 0.0]))
        return Evaluation(float(np.sum((theta - target) ** 2)), g)

    box = (np.full(2, -10.0), np.full(2, 10.0))
    d = descend(evaluate, np.zeros(2), box, optimizer("adam", 0.1), steps=8, patience=100)
    assert d.skipped == 2
    th = d.thetas
    np.testing.assert_array_equal(th[3], th[2])  # the update after evaluation 3 was no update
    np.testing.assert_array_equal(th[5], th[4])
    assert not np.array_equal(th[4], th[3]) and not np.array_equal(th[6], th[5])
    assert np.all(np.isfinite(th))


def test_projection_keeps_the_box_and_plateau_stops():
    box = (np.array([-1.0, -1.0]), np.array([0.5, 1.0]))
    d = descend(
        lambda th: Evaluation(float(-np.sum(th)), -np.ones(2)),
        np.zeros(2),
        box,
        optimizer("sgd", 1.0),
        steps=50,
        patience=3,
    )
    assert np.all(d.thetas >= box[0]) and np.all(d.thetas <= box[1])
    np.testing.assert_allclose(d.theta, box[1])
    assert d.stopped_early and len(d.costs) < 50


def test_a_continued_descent_is_the_same_as_one_run():
    """Two descents, the second continuing from the first's last update and transform state
    (what robust tuning's rounds do), visit the iterates one descent of both lengths visits."""
    target = np.array([1.0, -0.5])
    f = lambda th: Evaluation(float(np.sum((np.asarray(th) - target) ** 2)), 2 * (np.asarray(th) - target))
    box = (np.full(2, -10.0), np.full(2, 10.0))
    tx = optimizer("adam", 0.1)
    whole = descend(f, np.zeros(2), box, tx, steps=12, patience=100)
    first = descend(f, np.zeros(2), box, tx, steps=5, patience=100, update_last=True)
    rest = descend(f, first.next_theta, box, tx, steps=7, patience=100, state=first.state)
    joined = Descent.joined([first, rest], 12)
    np.testing.assert_array_equal(joined.thetas, whole.thetas)
    np.testing.assert_array_equal(joined.costs, whole.costs)
    assert (joined.best_step, joined.skipped) == (whole.best_step, whole.skipped)


def _sgd_inner():
    return finite_value_only(optax.apply_if_finite(optax.sgd(0.1), 5))


def test_the_lagrangian_restarts_its_optimiser_after_a_penalty_spike_as_a_fresh_one_would():
    """One huge gradient (a penalty switching on at the 3rd evaluation and off at the 4th) fills
    Adam's moments: without a restart the iterates keep moving along the spike for many steps;
    the augmented Lagrangian restarts the optimiser at both changes of form, so that the rest of
    the run is exactly a fresh Adam from the 4th iterate."""
    target = np.array([1.0, -0.5])
    J = lambda th: float(np.sum((np.asarray(th) - target) ** 2))
    dJ = lambda th: 2 * (np.asarray(th) - target)

    def make(as_goal):
        calls = []

        def evaluate(theta):
            calls.append(1)
            spike = len(calls) == 3
            if not as_goal:
                return Evaluation(J(theta), dJ(theta) + (np.array([-1e4, 0.0]) if spike else 0.0))
            # rho = 1: the penalty's gradient is g * grad g = (-1e4, 0) where g = 1e4 (on), none where g = -1
            goals = GoalsAt({"peak_torque_max": 1e4 if spike else -1.0}, {"peak_torque_max": np.array([-1.0, 0.0])})
            return Evaluation(J(theta), dJ(theta), goals, feasible=not spike)

        return evaluate

    box = (np.full(2, -10.0), np.full(2, 10.0))
    adam = Optimiser("adam", 0.1)
    plain = descend(make(False), np.zeros(2), box, adam.transform(), steps=30, patience=100)
    al = Optimiser("adam", 0.1, goal_method="al", al_rho=1.0, al_every=1000).transform(goals=True)
    restarted = descend(make(True), np.zeros(2), box, al, steps=30, patience=100)
    assert restarted.resets == 2 and plain.resets == 0
    fresh = descend(lambda th: Evaluation(J(th), dJ(th)), restarted.thetas[3], box, adam.transform(), 27, patience=100)
    np.testing.assert_array_equal(restarted.thetas[3:], fresh.thetas)
    # ... which gets far closer to the minimum than the run whose moments kept the spike.
    assert J(restarted.thetas[-1]) < 0.05 * J(plain.thetas[-1])


def test_augmented_lagrangian_restarts_when_its_form_changes_and_updates_its_multiplier():
    tx = augmented_lagrangian(_sgd_inner(), rho=10.0, every=3)
    theta = jnp.zeros(2)
    state = tx.init(theta)
    grad = {"peak_torque_max": np.ones(2)}
    restarts = []
    for g in (-0.5, -0.4, 0.2, 0.3, -0.2):  # on at the 3rd; the multiplier update at the 3rd evaluation
        before = state.resets
        _, state = tx.update(jnp.zeros(2), state, theta, value=1.0, goals=GoalsAt({"peak_torque_max": g}, grad))
        restarts.append(state.resets > before)
        if g == 0.2:
            assert state.penalty == pytest.approx(0.5 * 10.0 * 0.2**2)
    assert restarts[:2] == [False, False]
    assert restarts[2]  # the term switched on (and the multiplier moved)
    assert not restarts[3]  # still on, nothing updated
    assert state.lam["peak_torque_max"] == pytest.approx(max(0.0, 10.0 * 0.2))
    assert restarts[4] == (state.lam["peak_torque_max"] / state.rho - 0.2 <= 0)  # off unless the multiplier holds it on


def test_linearized_projection_takes_off_the_step_across_a_limit_and_pulls_back_an_iterate_over_it():
    from fjtune.tune.goals import project_linearized

    box = (np.full(2, -10.0), np.full(2, 10.0))
    a = {"peak_torque_max": np.array([1.0, 1.0])}
    # On the limit: the part of the step across it is taken off, the part along it kept.
    x = project_linearized(np.zeros(2), np.array([1.0, 0.0]), {"peak_torque_max": 0.0}, a, box)
    np.testing.assert_allclose(x, [0.5, -0.5])
    # Inside with room: a step that stays inside is untouched.
    x = project_linearized(np.zeros(2), np.array([0.2, 0.1]), {"peak_torque_max": -0.5}, a, box)
    np.testing.assert_allclose(x, [0.2, 0.1])
    # Over the limit, no step proposed: the Newton step back onto the linearised limit.
    x = project_linearized(np.zeros(2), np.zeros(2), {"peak_torque_max": 0.4}, a, box)
    np.testing.assert_allclose(x, [-0.2, -0.2])
    # With the box: a point of both the box and the half-space.
    x = project_linearized(
        np.zeros(2), np.array([3.0, 0.0]), {"peak_torque_max": 0.0}, a, (np.array([-10.0, 0.0]), np.array([10.0, 10.0]))
    )
    assert x[1] >= 0 and x @ a["peak_torque_max"] <= 1e-9
    # A goal without a gradient (the failure rate) does not move the step.
    x = project_linearized(
        np.zeros(2), np.array([1.0, 0.0]), {"failure_rate_max": 0.5}, {"failure_rate_max": np.zeros(2)}, box
    )
    np.testing.assert_allclose(x, [1.0, 0.0])


def test_projected_adam_slides_along_a_limit_to_the_constrained_minimum():
    """min |theta - (2, 1)|^2 subject to theta_0 + theta_1 <= 1: Adam fed the objective's
    gradient slid along the active limit (``goal_method=projection``'s transform), each step
    projected onto the (here exact) linearised limit, ends at the constrained minimum (1, 0) and
    never leaves the feasible side."""
    target, a = np.array([2.0, 1.0]), np.array([1.0, 1.0])
    box = (np.full(2, -10.0), np.full(2, 10.0))

    def evaluate(theta):
        theta = np.asarray(theta)
        g = float(a @ theta - 1.0)
        goals = GoalsAt({"peak_torque_max": g}, {"peak_torque_max": a})
        return Evaluation(float(np.sum((theta - target) ** 2)), 2 * (theta - target), goals, feasible=g <= 0)

    opt = Optimiser("adam", 0.1, steps=200)
    run = lambda tx: descend(evaluate, np.zeros(2), box, tx, 200, patience=200, project=onto_linearized_goals(box))
    d = run(opt.transform(goals=True))
    assert np.all(d.thetas @ a <= 1.0 + 1e-9)
    np.testing.assert_allclose(d.thetas[-1], [1.0, 0.0], atol=2e-2)
    # Fed the whole gradient, Adam's per-coordinate step on the limit is across it: it sticks
    # where it first met the limit.
    stuck = run(opt.transform(goals=False))
    assert np.linalg.norm(stuck.thetas[-1] - [1.0, 0.0]) > 0.2


# ---- objective ---------------------------------------------------------------------------


def test_failed_member_costs_a_finite_penalty_with_finite_gradient():
    obj = Objective(error="ise", torque_weight=0.3, failure_penalty=50.0, window=2.0)
    e, u = jnp.array([0.1, jnp.inf, 0.2]), jnp.array([5.0, jnp.inf, 6.0])
    ok = jnp.array([True, False, True])
    costs = member_costs(obj, e, u, ok)
    assert float(costs[1]) == 50.0 and np.all(np.isfinite(np.asarray(costs)))
    J = jnp.array([[1.0, 0.0], [jnp.nan, jnp.inf], [0.0, 1.0]])
    value, grad = value_and_grad(obj, e, u, ok, J, J)
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))
    np.testing.assert_allclose(float(value), float(cost(obj, e, u, ok)))


def test_cvar_is_the_mean_of_the_worst_fraction():
    c = jnp.array([1.0, 5.0, 2.0, 4.0])
    assert float(cvar(c, 0.0)) == pytest.approx(3.0)
    assert float(cvar(c, 0.5)) == pytest.approx(4.5)
    assert float(cvar(c, 0.75)) == pytest.approx(5.0)
    assert float(cvar(c, 0.625)) == pytest.approx((5.0 + 0.5 * 4.0) / 1.5)


# ---- tuning on a short horizon -----------------------------------------------------------


def test_a_few_steps_reduce_the_training_cost():
    c, robot, kind, base, settings, train = setup()
    g = np.asarray(base.gains, float)
    tuning = Tuning(
        space=Space(start=g, lower=0.1 * g, upper=10.0 * g, free=tuple(range(6))),
        objective=Objective(torque_weight=0.5),
        optimiser=Optimiser(steps=4, lr=0.1),
    )
    res = tune(
        robot,
        train.replace(gains=jnp.broadcast_to(base.gains, train.gains.shape)),
        tuning,
        settings=settings,
        controller=kind,
    )
    d = res.descent
    assert np.all(np.isfinite(d.costs))
    assert d.cost < d.costs[0]
    np.testing.assert_allclose(d.costs[0], 1.5)  # normalised at the start: 1 + torque_weight


@pytest.fixture(scope="module")
def frozen_boxed():
    """One run with two gains frozen and a tight box that a large step must hit."""
    c, robot, kind, base, settings, train = setup(["sim.t_end=0.2"])
    g = np.asarray(base.gains, float)
    tuning = Tuning(
        space=Space(start=g, lower=0.97 * g, upper=1.02 * g, free=(1, 2, 3, 4)),  # k1, k02 frozen
        objective=Objective(torque_weight=0.5),
        optimiser=Optimiser(steps=3, lr=0.5),
    )
    res = tune(
        robot,
        train.replace(gains=jnp.broadcast_to(base.gains, train.gains.shape)),
        tuning,
        settings=settings,
        controller=kind,
    )
    every = np.stack([np.asarray(res.space.gains(th)) for th in res.descent.thetas] + [res.gains])
    return res, every


def test_frozen_gains_stay_fixed(frozen_boxed):
    res, every = frozen_boxed
    assert res.space.free == (1, 2, 3, 4)
    for i in (0, 5):
        assert np.all(every[:, i] == res.start[i])


def test_bounds_are_respected(frozen_boxed):
    res, every = frozen_boxed
    lo, hi = res.space.lower, res.space.upper
    assert np.all(every >= lo * (1 - 1e-12)) and np.all(every <= hi * (1 + 1e-12))
    assert np.all(res.gains >= lo) and np.all(res.gains <= hi)
    free = list(res.space.free)
    assert np.any(np.isclose(every[1:, free], lo[free]) | np.isclose(every[1:, free], hi[free]))


# ---- the CLI verb ------------------------------------------------------------------------

BAD = {
    "empty box": ["tune.lower=[2,10,20,30,40,60]", "tune.upper=[3,10,30,40,50,70]"],
    "start outside": [
        "tune.start=[1,10,20,30,40,60]",
        "tune.lower=[1.5,5,10,15,20,30]",
        "tune.upper=[4,20,40,60,80,120]",
    ],
    "objective": ["tune.error=max"],
    "optimizer": ["tune.optimizer=newton"],
    "goal method": ["tune.goal_method=barrier", "tune.peak_torque_max=60"],
    "gradient": ["tune.gradient=reverse"],
    "no training": ["tune.train_seeds=0"],
    "overlap": ["tune.train_seeds=8", "tune.heldout_start=4"],
    "freeze": ["tune.freeze=[k9]"],
    "stabilize target": ["tune.stabilize_target=0.5"],
    "stabilize budget": ["tune.stabilize_budget=10"],
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_cli_bad_input_exits_2_with_one_line(case, tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["tune", "+experiment=two_link", *BAD[case], f"hydra.run.dir={out}"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("fjtune: error: tune.")
    assert not out.exists()


def test_cli_bad_input_in_a_fresh_process(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "fjtune", "tune", "+experiment=two_link", "tune.train_seeds=0", f"hydra.run.dir={out}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_writes_tune_json(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the CLI hands its own argv to Hydra
    out = tmp_path / "run"
    # In-process: the same programs as the tests above (a subprocess would compile them again).
    main(["tune", *SHORT, "tune.steps=2", f"tune.train_seeds={TRAIN}", "tune.heldout_seeds=4", f"hydra.run.dir={out}"])
    data = json.loads((out / "tune.json").read_text())
    for k in ("initial", "tuned"):
        assert set(data[k]["gains"]) == set(GAIN_NAMES)
        assert set(data[k]["heldout"]) >= {"rms_error", "ultimate_bound", "peak_torque", "rms_torque", "failure_rate"}
        assert all(np.isfinite(v) for v in data[k]["heldout"].values())
    assert len(data["training"]["cost"]) == 2
    assert data["first_stage"] is None  # the paper's gains stabilise two_link at its start: no first stage
    for f in ("tune_cost.png", "tune_closed_loops.png", "history.npz"):
        assert (out / f).stat().st_size > 0


def test_cli_front_holds_each_limit_beside_random_search_and_the_report_draws_it(tmp_path, monkeypatch):
    """tune.front=2: two tunings at two peak-torque limits, each point's design within its limit on
    every held-out draw (or no design, said why); random search at the same budget in forward
    runs; the report's front section draws the stored run and quotes its numbers."""
    from fjtune.report import curated, readme

    monkeypatch.setattr(sys, "argv", list(sys.argv))
    out = tmp_path / curated.FRONT_RUN
    main(
        [
            "tune",
            *SHORT,
            "tune.front=2",
            "tune.front_steps=2",
            "tune.random_search=true",
            f"tune.train_seeds={TRAIN}",
            "tune.heldout_seeds=4",
            f"hydra.run.dir={out}",
        ]
    )
    data = json.loads((out / "front.json").read_text())
    assert len(data["front"]) == 2 and data["limits"][0] < data["limits"][1]  # tightest first
    first, second = data["front"]
    assert first["started_from"] == data["start"]["gains"]
    # the looser limit's descent starts from the tighter one's design, which already meets it
    assert second["started_from"] == (first["gains"] or data["start"]["gains"])
    for p in data["front"]:
        assert (p["peak_torque_worst"] <= p["peak_torque_max"]) if p["gains"] else p["no_design"]
    steps = sum(p["evaluations"] for p in data["front"])
    assert data["random_search"]["candidates"] == steps * (1 + len(GAIN_NAMES))
    for p in data["random_search"]["points"]:
        assert p["gains"] is None or p["peak_torque_worst"] <= p["peak_torque_max"]
    assert (out / "front.png").stat().st_size > 0 and (out / "front.csv").read_text().startswith("design,")
    facts = curated.front_section(tmp_path, tmp_path / "figures")
    assert (tmp_path / "figures" / "two_link_front.png").stat().st_size > 0
    text = "\n".join(readme._front(facts))
    assert "figures/two_link_front.png" in text and readme._g(data["start"]["rms_error"]) in text
    assert "Not in this report" in "\n".join(readme._front(curated.front_section(tmp_path / "none", tmp_path)))


def test_a_fallback_from_the_cheapest_design_is_said_with_the_goal_it_missed_and_by_how_much(capsys):
    """When the cheapest training-feasible design misses a hard goal on the held-out draws, one
    line on stderr names the goal, the miss (relative to the limit), the design reported
    instead and the keys that would let the descent see the worst draws; none when it meets it."""
    from types import SimpleNamespace

    from fjtune.tune.goals import Goals
    from fjtune.verbs.tune import _warn_fallback

    t = SimpleNamespace(train_seeds=8, goal_margin=0.1)
    goals = Goals(peak_torque_max=80.0)
    heldout = {
        "candidate_9": {"peak_torque_worst": 82.0, "rms_torque_worst": 30.0, "rms_error": 0.0068},
        "candidate_2": {"peak_torque_worst": 60.0, "rms_torque_worst": 30.0, "rms_error": 0.0160},
    }
    _warn_fallback(t, goals, heldout, "candidate_9", "candidate_2")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fjtune: warning:")
    assert "tune.peak_torque_max by +2.5 %" in err[0]  # 82 / 80 - 1
    assert "reporting candidate_2 (held-out RMS error 0.016 against 0.0068)" in err[0]
    assert "tune.train_seeds=8" in err[0] and "tune.goal_margin=0.1" in err[0]
    _warn_fallback(t, goals, heldout, "candidate_9", None)
    assert "no candidate meets it" in capsys.readouterr().err


def test_held_out_order_takes_the_cheapest_then_a_ladder_of_roomier_candidates():
    """Under a hard goal the held-out check gets the lowest-cost training-feasible iterates and,
    as fallbacks, the cheapest one at least 1 %, then 3 %, then 10 % inside its tightest goal on
    the training draws (as many as fit before the last), then the roomiest; without a goal, the
    cheapest."""
    from fjtune.tune import FALLBACK_RUNGS, TuneResult, TuneStep
    from fjtune.tune.goals import Goals

    assert FALLBACK_RUNGS == (0.01, 0.03, 0.10)  # the ladder below is written for them
    g = [-0.001, -0.30, -0.002, -0.20, -0.005, -0.02, -0.012, -0.04, -0.11]  # g_peak_torque_max, all feasible
    cost = [0.5, 0.99, 0.4, 0.9, 0.45, 0.6, 0.55, 0.7, 0.8]
    step = lambda c, v: TuneStep(c, {"peak_torque_max": v}, 0, True, 40.0, 1e-3, 0, 0)
    history = tuple(step(c, v) for c, v in zip(cost, g))
    candidates = tuple(sorted(range(9), key=lambda i: cost[i]))  # 2, 4, 0, 6, 5, 7, 8, 3, 1
    res = TuneResult(
        gains=None,
        start=None,
        space=None,
        objective=None,
        descent=None,
        goals=Goals(peak_torque_max=50.0),
        history=history,
        candidates=candidates,
    )
    # four cheapest; then 5 (the cheapest left with g <= -0.01), 7 (g <= -0.03), 8 (g <= -0.10)
    # and 1 (the roomiest left); the roomiest-only rule of the first version gave [2, 4, 0, 6, 1, 3, 8, 7]
    assert res.held_out_order(8) == [2, 4, 0, 6, 5, 7, 8, 1]
    assert res.held_out_order(6) == [2, 4, 0, 6, 7, 1]
    assert res.held_out_order(3) == [2, 4, 1]
    assert res.held_out_order(1) == [2]
    plain = TuneResult(
        gains=None,
        start=None,
        space=None,
        objective=None,
        descent=None,
        goals=Goals(),
        history=history,
        candidates=candidates,
    )
    assert plain.held_out_order(3) == [2, 4, 0]
