"""Verdicts that do not depend on the step: RK4's stability region, the closed loop's stiffness,
the auto step, verification by refinement and divergence judged by growth.

Simulations: single_link over 1 s (the stiff cases) or two_link over 2 s, batches of a few.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune import Status
from fjtune.sim import forward, stability, verify
from fjtune.sim.engine import Engine
from fjtune.sim.montecarlo import draw
from fjtune.sim.params import StepControl, broadcast, stack
from fjtune.sim.simulate import simulate

# all six gains x 32 on Example 4.1: bounded, but along the run |h lambda| leaves RK4's region at
# dt = 1 ms (the state stiffens the loop: the margin at t = 0 is 1.04, along the run 0.94)
STIFF = ["gains.scale=32", "sim.t_end=5"]


# ---- the region -----------------------------------------------------------------------------


def test_amplification_is_rk4s_and_the_region_meets_the_axes_where_it_should():
    z = np.array([0.3 - 0.2j, -1.7 + 0.5j, 2.0j])
    # R is one RK4 step of y' = lambda y from y = 1 (z = h lambda), written out stage by stage
    k1 = z
    k2 = z * (1 + k1 / 2)
    k3 = z * (1 + k2 / 2)
    k4 = z * (1 + k3)
    np.testing.assert_allclose(stability.amplification(z), 1 + (k1 + 2 * k2 + 2 * k3 + k4) / 6, rtol=1e-15)
    # on the real axis the region ends where R(z) = 1 again: z (1 + z/2 + z^2/6 + z^3/24) = 0
    roots = np.roots([1 / 24, 1 / 6, 1 / 2, 1])
    real_end = roots[np.abs(roots.imag) < 1e-9].real.min()
    np.testing.assert_allclose(stability.boundary_radius(np.array([np.pi]))[0], -real_end, rtol=1e-9)
    # on the imaginary axis |R(iy)|^2 = 1 - y^6/72 + y^8/576: the boundary is y = 2 sqrt 2
    np.testing.assert_allclose(stability.boundary_radius(np.array([np.pi / 2 + 1e-12]))[0], 2 * np.sqrt(2), rtol=1e-6)
    # every radius is on the boundary: |R| = 1 there, < 1 just inside
    phi = np.linspace(np.pi / 2 + 0.01, 3 * np.pi / 2 - 0.01, 41)
    r = stability.boundary_radius(phi)
    d = np.exp(1j * phi)
    np.testing.assert_allclose(np.abs(stability.amplification(r * d)), 1.0, atol=1e-6)
    assert np.all(np.abs(stability.amplification(0.99 * r * d)) < 1)


def test_margin_of_a_linear_system_predicts_where_rk4_blows_up():
    """A decaying oscillator lambda = -50 +- 400i: RK4 on y' = A y is bounded just below the
    stable step and grows just above it (brute-force iteration of the step matrix)."""
    lam = np.array([-50 + 400j, -50 - 400j])
    h_star = stability.stable_step(lam[None])[0]
    A = np.array([[-50.0, 400.0], [-400.0, -50.0]])

    def growth(h):
        I = np.eye(2)  # noqa: E741 the identity
        hA = h * A
        step = I + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
        return np.abs(np.linalg.eigvals(step)).max()

    assert growth(0.99 * h_star) < 1 < growth(1.01 * h_star)
    np.testing.assert_allclose(stability.margin(lam[None], np.array([h_star / 2]))[0], 2.0, rtol=1e-12)


def test_a_growing_mode_limits_the_step_only_through_its_oscillation():
    lam = np.array([[0.5 + 0j, -10 + 0j], [0.5 + 100j, -10 + 0j]])
    h = stability.stable_step(lam)
    np.testing.assert_allclose(h[0], stability.boundary_radius(np.array([np.pi]))[0] / 10, rtol=1e-12)
    np.testing.assert_allclose(h[1], min(2 * np.sqrt(2) / 100, stability.boundary_radius(np.array([np.pi]))[0] / 10))


def test_step_for_picks_the_largest_step_on_the_ladder_of_halvings():
    stable = np.array([np.inf, 1e-3, 3.1e-4, 1e-5, 2e-3])
    dt = stability.step_for(stable, 1e-3, 1e-3, 0.8)
    np.testing.assert_allclose(dt, [1e-3, 1e-3 / 2, 1e-3 / 8, 1e-3 / 128, 1e-3])
    rungs = np.log2(1e-3 / dt)
    assert np.all(np.abs(rungs - np.round(rungs)) < 1e-9)  # accuracy step / 2^j: each divides the grid
    assert np.all((dt <= 1e-3) & ((dt <= 0.8 * stable) | ~np.isfinite(stable)))
    coarser = np.minimum(2 * dt, 1e-3)
    assert np.all((coarser > 0.8 * stable) | (dt == 1e-3))  # and one rung coarser would not do
    # An accuracy step that is not the grid: the ladder starts at the largest divisor <= dt_max.
    dt = stability.step_for(np.array([np.inf, 1e-3]), 3e-3, 1e-2, 0.8)
    np.testing.assert_allclose(dt, [1e-2 / 4, 1e-2 / 16])


# ---- the closed loop's stiffness --------------------------------------------------------------


def test_the_start_program_does_not_depend_on_the_runs_length_window_stride_or_threshold():
    """Runs that differ only in t_end, the measuring window, the recording stride and the
    threshold share one compiled start program (the times along the run and the stepper's span
    are data), and its stable steps are those of the start Jacobians at each run's own times
    (computed here on the two members alone, on one device, by a plain jit: see the next test)."""
    from fjtune.sim import compiler
    from fjtune.sim.engine import _reference_rows

    base = fjtune.load("two_link", "sim.t_end=0.2")
    params = stack([base.params, base.params.replace(gains=base.params.gains * 3)])
    rows, idx = _reference_rows(params)
    sizes = []
    for extra in ((), ("sim.t_end=0.5", "sim.settle=0.1", "sim.save_every=0.002", "sim.divergence_threshold=1e4")):
        q = fjtune.load("two_link", "sim.t_end=0.2", *extra)
        eng = Engine(q.robot, q.controller, q.settings)
        got = eng.start_stiffness(params, 3)
        sizes.append(compiler.compiled()["start_points"] + compiler.compiled()["jacobian"])
        st = eng.stepper(q.settings.dt)
        times = np.linspace(0.0, q.settings.t_end, 4)[1:]
        jac = np.asarray(forward.start_jacobians(st, params, rows, idx, times))  # another jit's cache
        np.testing.assert_array_equal(got, np.min(stability.stable_step(stability.eigenvalues(jac)), axis=0))
    assert sizes[1] == sizes[0]  # the second run compiled nothing new


def _rhs_at_start(st, params, rows):
    """(y0 (S, B), y -> dy/dt at t = 0 with the delayed states and switching signals held):
    what forward.jacobian differentiates."""
    _, c, ref0, carry = forward.start(st, params, rows, None, True)
    F, Y = forward.held_derivative(st.loop, c.p, c.nom, forward.held_at(st, c, carry, ref0))
    return Y, lambda y: F(jnp.asarray(y))


def test_the_jacobians_do_not_depend_on_how_the_batch_is_placed_on_the_devices():
    """The closed loop's Jacobians of a batch on one device equal, bit for bit, those of the
    same batch split over two (the engine's placement), and each column equals a single jvp
    along that unit vector. With the columns as one vmap, XLA compiled the two placements
    differently and d(q1'')/d(q1) came out 1 ulp apart on this box's AMD EPYC (12-17), so a
    member's stable step and step margin depended on the device count."""
    from fjtune.sim import shard
    from fjtune.sim.engine import _reference_rows, _start_jacobians
    from fjtune.sim.params import padded_chunks

    assert jax.device_count() >= 2, "the tests run on two CPU devices (fjtune.configure in conftest)"
    p = fjtune.load("two_link", "sim.t_end=0.5")
    params = stack([p.params, p.params.replace(gains=p.params.gains * 3)])
    st = Engine(p.robot, p.controller, p.settings).stepper(p.settings.dt)
    times = np.linspace(0.0, 0.5, 4)[1:]
    ((_, chunk),) = padded_chunks(params, 2 * jax.device_count())
    rows, idx = _reference_rows(chunk)
    one = np.asarray(_start_jacobians(st, chunk, rows, idx, times))
    placed, prow = shard.place(chunk, rows)
    assert len(placed.gains.sharding.device_set) == jax.device_count()
    split = np.asarray(_start_jacobians(st, placed, prow, idx, times))
    np.testing.assert_array_equal(split, one)
    # each column against one jvp of the right-hand side along e_j, at t = 0
    Y, F = _rhs_at_start(st, chunk, rows)
    for j in (0, 2, Y.shape[0] - 1):
        col = jax.jit(lambda e: jax.jvp(F, (Y,), (e,))[1])(jnp.zeros_like(Y).at[j].set(1.0))
        np.testing.assert_allclose(one[0][:, :, j], np.asarray(col).T, rtol=1e-13, atol=1e-12)


def test_jacobian_is_the_derivative_of_the_right_hand_side():
    """forward.jacobian (jvp columns over the batch) against central differences of the same
    derivative, member by member."""
    p = fjtune.load("two_link", "sim.t_end=0.2")
    eng = Engine(p.robot, p.controller, p.settings)
    params = stack([p.params, p.params.replace(gains=p.params.gains * 3)])
    st = eng.stepper(p.settings.dt)
    from fjtune.sim.engine import _reference_rows

    rows, idx = _reference_rows(params)
    J = np.asarray(forward.start_jacobians(st, params, rows, idx, np.zeros(0)))[0]
    Y, rhs = _rhs_at_start(st, params, rows)
    F = lambda y: np.asarray(rhs(y))
    y0 = np.asarray(Y)
    eps = 1e-6
    for j in range(y0.shape[0]):
        e = np.zeros_like(y0)
        e[j] = eps
        fd = (F(y0 + e) - F(y0 - e)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, j].T, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_explicit_step_outside_the_region_is_flagged_and_auto_stays_inside():
    p = fjtune.load("single_link", *STIFF)
    fixed = simulate(p, step=StepControl(auto=False)).metrics
    auto = simulate(p, step=StepControl(auto=True)).metrics
    assert fixed.step_margin[0] < 1  # flagged: the run's verdict is the integrator's
    assert fixed.status[0] != Status.OK
    assert auto.step_margin[0] >= 1 / 0.8 * 0.999 and auto.status[0] == Status.OK
    assert auto.dt[0] < 1e-3 and abs(1e-3 / auto.dt[0] - round(1e-3 / auto.dt[0])) < 1e-9
    # the auto step's bound agrees with a run at a quarter of it (1 %)
    fine = simulate(
        p, settings=dataclasses.replace(p.settings, dt=float(auto.dt[0]) / 4), step=StepControl(auto=False)
    ).metrics
    np.testing.assert_allclose(auto.ultimate_bound[0], fine.ultimate_bound[0], rtol=1e-2)


def test_paper_cases_keep_the_accuracy_step_under_auto():
    for name in ("single_link", "two_link"):
        m = simulate(fjtune.load(name, "sim.t_end=0.5"), step=StepControl(auto=True)).metrics
        assert m.dt[0] == 1e-3 and m.step_margin[0] > 10


def test_members_needing_different_steps_run_in_groups_with_their_own():
    p = fjtune.load("single_link", "sim.t_end=1")
    batch = stack([p.params, p.params.replace(gains=p.params.gains * 32), p.params])
    m = simulate(p, batch, step=StepControl(auto=True)).metrics
    assert m.dt[0] == m.dt[2] == 1e-3 and m.dt[1] < 1e-3
    alone = simulate(p, broadcast(p.params, 1), step=StepControl(auto=True)).metrics
    for k in ("rms_error", "ultimate_bound", "peak_torque"):  # the stiff member did not slow or change the rest
        np.testing.assert_allclose(m.column(k)[[0, 2]], alone.column(k)[0], rtol=1e-13)


def test_small_groups_side_by_side_give_the_numbers_of_groups_split_over_the_devices(monkeypatch):
    """Groups by step, each whole on one device at the same time, against each split over every
    device in turn: the same numbers to the bit (a placement is not part of the result)."""
    from fjtune.sim import shard

    assert jax.device_count() >= 2, "the suite runs with a CPU device per core (fjtune.configure)"
    cfg = fjtune.config.load_config("single_link", "sim.t_end=1")
    p = fjtune.config.problem_from(cfg)
    scales = [1, 32, 1, 64, 32, 1, 1]
    batch = stack([p.params.replace(gains=p.params.gains * s) for s in scales])
    seen = []
    real = shard.placements
    monkeypatch.setattr(shard, "placements", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    side = simulate(p, batch, step=StepControl(auto=True)).metrics
    assert len(set(side.dt)) == 3 and sorted({d for s in seen for d in s if d is not None}) == [0, 1]
    monkeypatch.setattr(shard, "placements", lambda groups, *a, **k: [None] * len(groups))
    split = simulate(p, batch, step=StepControl(auto=True)).metrics
    for k, v in side.as_dict().items():
        np.testing.assert_array_equal(v, split.column(k), err_msg=k)


@pytest.mark.slow
def test_a_member_alone_has_the_numbers_it_has_among_forty():
    """The paper's two_link case alone (a small group: 16 members whole on one device) against
    the same member in a batch of 40 (split over the devices), trajectories saved as the report
    saves them. Run as 2 members per device (the placement before small groups ran whole), its
    RMS error and torque came out 1 ulp away from the batch's. With -m slow (45 s, two programs
    with trajectories over 20 s): the next test asks the same of Monte-Carlo draws in CI."""
    cfg = fjtune.config.load_config("two_link")
    p = fjtune.config.problem_from(cfg)
    run = lambda b: simulate(p.robot, b, controller=p.controller, settings=p.settings, trajectories=True).metrics
    alone, among = run(broadcast(p.params, 1)), run(broadcast(p.params, 40))
    for k in ("rms_error", "rms_torque", "ultimate_bound", "peak_torque", "status"):
        assert alone.column(k)[0] == among.column(k)[0] and np.all(among.column(k) == among.column(k)[0]), k


def test_a_draws_stable_step_does_not_depend_on_its_launch():
    """Monte-Carlo draws of two_link alone (16 members whole on one device) against the same
    draws among 40 (split over the devices, 32 a device): every measure to the bit, the stable
    step and the step margin from the closed loop's Jacobians included. Until 12-17 the start
    Jacobians of a member alone ran at 1 member a device, whose code rounds apart from wider
    launches' (shard.WIDE_PER_DEVICE): draws 0 and 39 had stable steps 1 ulp away."""
    cfg = fjtune.config.load_config("two_link", "sim.t_end=4")
    p = fjtune.config.problem_from(cfg)
    draws = draw(p.params, cfg.montecarlo, cfg.seed, np.arange(40))
    among = fjtune.simulate(p, draws).metrics
    for i in (0, 39):
        alone = fjtune.simulate(p, jax.tree.map(lambda a: a[i : i + 1], draws)).metrics  # noqa: B023 called within the iteration
        for k, v in alone.as_dict().items():
            np.testing.assert_array_equal(v[0], among.column(k)[i], err_msg=f"{k} of draw {i}")


def test_placements_put_small_groups_on_the_least_loaded_device_most_steps_first(monkeypatch):
    from fjtune.sim.shard import SIDE_BY_SIDE_MAX, SMALL_GROUP, placements

    monkeypatch.setattr(jax, "device_count", lambda: 2)
    few, mid, many = np.arange(SMALL_GROUP), np.arange(SMALL_GROUP + 1), np.arange(SIDE_BY_SIDE_MAX + 1)
    # loads in steps per second of horizon: 1/dt
    assert placements([(1e-3, few), (2.5e-4, few), (5e-4, few)]) == [1, 0, 1]  # 4000 | 2000 + 1000
    assert placements([(1e-3, few), (1e-3 / 8, few), (5e-4, mid), (2.5e-4, few)]) == [1, 0, 1, 1]
    assert placements([(1e-3, few)]) == [0]  # a small group alone too: one program per size
    assert placements([(1e-3, mid)]) == [None]  # a larger one alone: split over both
    assert placements([(1e-3, mid), (5e-4, mid)]) == [1, 0]  # beside another: whole
    assert placements([(1e-3, many), (5e-4, mid)]) == [None, None]
    assert placements([(1e-3, many), (5e-4, few), (2.5e-4, few)]) == [None, 1, 0]
    # memory: groups on different devices run at once; past the budget one queues behind the largest
    assert placements([(1e-3, few), (5e-4, few)], [3.0, 2.0], budget=5.0) == [1, 0]
    assert placements([(1e-3, few), (5e-4, few)], [3.0, 2.0], budget=4.0) == [0, 0]
    assert placements([(1e-3, few), (5e-4, few), (2.5e-4, few)], [1.0, 1.0, 3.0], budget=2.0) == [0, 0, 0]


# ---- verification ---------------------------------------------------------------------------


def _fake(status, ub, margin, dt):
    n = len(status)
    return {
        "status": np.asarray(status, np.int32),
        "ultimate_bound": np.asarray(ub, float),
        "step_margin": np.asarray(margin, float),
        "dt": np.asarray(dt, float),
        "rms_error": np.asarray(ub, float),
        "t_final": np.ones(n),
    }


def test_agreement_rules():
    coarse = _fake([0, 0, 1, 1, 2, 1], [1.0, 1.0, np.inf, np.inf, np.inf, np.inf], [2, 2, 0.5, 2, 2, 2], [1e-3] * 6)
    fine = _fake([0, 0, 1, 2, 1, 0], [1.005, 1.1, np.inf, np.inf, np.inf, 1.0], [8, 8, 2, 8, 8, 8], [2.5e-4] * 6)
    same, change = verify.agree(coarse, fine, 0.01)
    # ok/ok within 1 %; ok/ok 10 % apart; failed outside the region then inside; failed twice
    # inside (diverged or non-finite: both failures); failed then ok
    assert list(same) == [True, False, False, True, True, False]
    np.testing.assert_allclose(change[:2], [0.005 / 1.005, 0.1 / 1.1])


class _Runs:
    """A stand-in engine: the verdict of member i at step dt from a table."""

    def __init__(self, table):
        self.table, self.calls = table, []

    def __call__(self, idx, dts):
        self.calls.append((list(idx), list(dts)))
        status, ub, margin = zip(*[self.table[i](d) for i, d in zip(idx, dts)])
        return _fake(status, ub, margin, dts)


def test_refinement_decides_resolves_and_gives_up():
    p = fjtune.load("single_link", "sim.t_end=0.2")
    params = stack([p.params.replace(gains=p.params.gains * (1 + i)) for i in range(4)])
    table = {
        # outside the region at 1 ms, diverged there; ok and steady at the finer steps
        0: lambda d: (1, np.inf, 0.5) if d > 5e-4 else (0, 0.2, 4.0),
        1: lambda d: (1, np.inf, 2.0 * 1e-3 / d),  # diverges at every step, inside the region
        2: lambda d: (0, 0.3 + 20 * d, 1.1 * 1e-3 / d),  # the bound moves with the step by > 1 % each time
        3: lambda d: (0, 0.5, 50.0),  # ok, wide margin; not sampled: not verified
    }
    first = _fake([1, 1, 0, 0], [np.inf, np.inf, 0.32, 0.5], [0.5, 2.0, 1.1, 50.0], [1e-3] * 4)
    control = StepControl(verify=True, sample_fraction=0.0, thin_margin=1.25)
    runs = _Runs(table)
    out = verify.refine(runs, params, first, control)
    assert list(Status.labels(out["status"])) == ["ok", "diverged", "unresolved", "ok"]
    np.testing.assert_allclose(out["dt"], [1e-3 / 16, 2.5e-4, 1e-3 / 16, 1e-3])
    np.testing.assert_allclose(out["ultimate_bound"][[0, 2]], [0.2, 0.3 + 20e-3 / 16])
    assert list(out["verified"]) == [True, True, True, False]
    assert runs.calls[0][0] == [0, 1, 2] and runs.calls[1][0] == [0, 2]  # member 1 decided after one refinement
    assert np.isnan(out["bound_change"][3])


def test_the_random_sample_is_the_same_whatever_the_order():
    p = fjtune.load("single_link", "sim.t_end=0.2")
    params = stack([p.params.replace(gains=p.params.gains * (1 + 0.01 * i)) for i in range(400)])
    mask = verify.sample_mask(params, 0.05)
    assert 5 <= mask.sum() <= 40  # about 5 % of 400
    order = np.random.default_rng(0).permutation(400)
    np.testing.assert_array_equal(verify.sample_mask(jax.tree.map(lambda a: a[order], params), 0.05), mask[order])


def test_verification_turns_the_integrators_failure_into_ok():
    """The stiff case at a forced 1 ms step diverges; verified, it is re-run inside the region
    and reported ok, with the step that decided it."""
    p = fjtune.load("single_link", *STIFF)
    m = simulate(p, step=StepControl(auto=False, verify=True)).metrics
    assert m.status[0] == Status.OK and m.verified[0] and m.dt[0] < 1e-3
    assert m.step_margin[0] >= 1


# ---- divergence is growth -----------------------------------------------------------------------


def test_a_transient_past_the_threshold_that_comes_back_is_ok():
    """two_link over 2 s: take the state norm of a run, put the threshold between the settle
    window's largest norm and the run's peak; the member passes the threshold early and comes back."""
    p = fjtune.load("two_link", "sim.t_end=2", "init.q1=[1.5,-1.5]", "init.q1d=[3.0,3.0]")
    fixed = StepControl(auto=False, verify=False)  # the flags of one run, not a verified verdict
    res = simulate(p, trajectories=True, step=fixed)
    tr = res.trajectories
    x = np.concatenate([tr[k][0] for k in ("q1", "q1d", "q2", "q2d")], axis=1)
    norm = np.linalg.norm(x, axis=1)
    window = res.t >= p.settings.settle_time - 1e-9
    peak, late = norm.max(), norm[window].max()
    assert peak > 1.2 * late, (peak, late)  # the run has a transient bigger than its window
    np.testing.assert_allclose(res.metrics.peak_state[0], peak, rtol=1e-12)
    between = dataclasses.replace(p.settings, divergence_threshold=float((peak + late) / 2))
    below = dataclasses.replace(p.settings, divergence_threshold=float(late * 0.9))
    m_between = simulate(p, settings=between, step=fixed).metrics
    m_below = simulate(p, settings=below, step=fixed).metrics
    assert m_between.status[0] == Status.OK
    np.testing.assert_allclose(m_between.ultimate_bound[0], res.metrics.ultimate_bound[0], rtol=1e-12)
    assert m_below.status[0] == Status.DIVERGED  # above the threshold inside the settle window
