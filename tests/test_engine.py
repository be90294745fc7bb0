"""The closed loop against the high-accuracy references, and the batch semantics of the scan.

The references are the compact copy in tests/data/ (q1 every 5 ms of the independent solution,
the measures of its full 1 ms grid; see tests/data/README.md). Every tolerance is about 4x the
figure measured with the engine of commit 481016f (float64 unless said), written beside it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fjtune import Status, load
from fjtune.config import load_config, problem_from
from fjtune.sim import compiler
from fjtune.sim.metrics import summarize
from fjtune.sim.params import StepControl, broadcast, stack
from fjtune.sim.simulate import simulate

from helpers import CASES, reference


def build(experiment, *overrides):
    """(robot, controller, one member, settings) of a configured experiment."""
    p = load(experiment, *overrides)
    return p.robot, p.controller, p.params, p.settings


def _run(experiment, *overrides, trajectories=True):
    robot, controller, params, settings = build(experiment, *overrides)
    res = simulate(robot, broadcast(params, 1), controller=controller, settings=settings, trajectories=trajectories)
    return res, settings


def _max_q1_error(res, settings, ref):
    """max |q1 - q1_ref| over joints and the times both the run saved and the reference holds.

    The compact reference samples every 5 ms: a run saving every 1 ms is compared every 5 ms,
    one saving every 4 ms (8 ms) every 20 ms (40 ms). Times are matched to the microsecond."""
    q1 = np.asarray(res.trajectories["q1"][0])
    t = getattr(res, "t", None)
    t = np.arange(q1.shape[0]) * settings.save_every if t is None else np.asarray(t)
    us = lambda x: np.rint(np.asarray(x, float) * 1e6).astype(np.int64)
    common, i, j = np.intersect1d(us(t), us(ref["t"]), return_indices=True)
    end = min(us(t)[-1], us(ref["t"])[-1])
    assert len(common) >= 100 and common[0] == 0 and common[-1] == end, (len(common), common[-1:], end)
    rq1 = ref["q1"].reshape(len(ref["t"]), -1)[j]
    return np.abs(q1.reshape(len(t), -1)[i] - rq1).max()


# Default dt = 1 ms over the full 20 s (targets: 1e-5 rad). Measured: max |q1 - q1_ref| at the
# 5 ms samples (the full 1 ms grid gives the same to 3 digits, the blind and nominal runs too);
# the measures relative to metrics.json (rms_e_10_20, ub_max_abs_e_10_20, max_abs_u).
#  case:                 (q1 [rad], rms_error rel, ultimate_bound rel, peak_torque rel)
TOLERANCES = {
    "single_link": (1e-7, 8e-8, 1.6e-7, 4e-7),  # measured 2.30e-8, 2.0e-8, 4.0e-8, 9.5e-8
    "single_link_nominal": (2e-9, 4e-5, 2.5e-4, 4e-7),  # measured 4.34e-10, 1.1e-5, 6.3e-5, 9.7e-8
    "single_link_fast": (1e-7, 4e-8, 5e-9, 5e-8),  # measured 2.31e-8, 1.1e-8, 1.1e-9, 1.4e-8
    "two_link": (2.5e-8, 5e-8, 2.5e-8, 1e-8),  # measured 5.90e-9, 1.4e-8, 5.6e-9, 2.3e-9
    "two_link_diff": (3.5e-8, 1.2e-8, 1.8e-7, 1e-12),  # measured 8.83e-9, 3.0e-9, 4.5e-8, 0
}
# two_link_diff's peak torque is u(0) (both differences are 0 at t = 0): equal to rounding, so
# 1e-12 is a rounding floor. single_link_nominal's measures are ~1e-10 rad yet agree to 1e-5.


@pytest.mark.parametrize("experiment", list(CASES))
def test_five_cases_match_reference(experiment):
    ref = reference(CASES[experiment])
    res, settings = _run(experiment)
    assert res.metrics.status[0] == Status.OK
    q1_tol, rms_rtol, ub_rtol, peak_rtol = TOLERANCES[experiment]
    err = _max_q1_error(res, settings, ref)
    m = ref["metrics"]
    rel = lambda name, key: abs(float(res.metrics.column(name)[0]) / m[key] - 1)
    print(
        f"{experiment}: q1 {err:.3g} rad, rms_error {rel('rms_error', 'rms_e_10_20'):.2g}, ultimate_bound "
        f"{rel('ultimate_bound', 'ub_max_abs_e_10_20'):.2g}, peak_torque {rel('peak_torque', 'max_abs_u'):.2g}"
    )
    assert err < q1_tol
    np.testing.assert_allclose(res.metrics.rms_error[0], m["rms_e_10_20"], rtol=rms_rtol, atol=0)
    np.testing.assert_allclose(res.metrics.ultimate_bound[0], m["ub_max_abs_e_10_20"], rtol=ub_rtol, atol=0)
    np.testing.assert_allclose(res.metrics.peak_torque[0], m["max_abs_u"], rtol=peak_rtol, atol=0)


def test_accurate_setting_dt_half_ms_matches_reference():
    ref = reference("E42")
    res, settings = _run("two_link", "sim.dt=0.0005", "sim.t_end=12")
    assert _max_q1_error(res, settings, ref) < 5e-9  # measured 1.14e-9


def test_convergence_order_on_nominal_case():
    """Halving dt on the smooth nominal case: RK4's fourth order (slope of log error)."""
    ref = reference("E41_nominal")
    errs = []
    for dt in (0.008, 0.004):  # compared every 40 ms and 20 ms (common samples with the 5 ms grid)
        res, s = _run("single_link_nominal", f"sim.dt={dt}", f"sim.save_every={dt}", "sim.t_end=4")
        errs.append(_max_q1_error(res, s, ref))
    order = np.log2(errs[0] / errs[1])
    print(f"errors {errs[0]:.3g}, {errs[1]:.3g}, order {order:.3f}")
    assert errs[0] < 7e-6 and errs[1] < 4.5e-7, errs  # measured 1.75e-6, 1.12e-7
    assert abs(order - 4) < 0.15, (errs, order)  # measured 3.971 (|order - 4| = 0.029)


def test_switch_placement_beats_blind_stepping():
    ref = reference("E41")
    e = {}
    for mode in ("blind", "corrected"):  # full 20 s: "corrected" reuses the five cases' program
        res, s = _run("single_link", f"sim.switching={mode}")
        e[mode] = _max_q1_error(res, s, ref)
    print(e)
    assert e["blind"] / e["corrected"] > 250, e  # measured 2.20e-5 / 2.30e-8 = 956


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
            p = p.replace(
                plant=p.plant.replace(
                    tau=jnp.asarray(v.get("tau", p.plant.tau), float),
                    scales=jnp.asarray(v.get("scales", p.plant.scales), float),
                )
            )
        out.append(p)
    return robot, controller, out, settings


def _batch_and_singles(variations):
    """The batch run whole, and the same members one at a time (chunk_size=1: a loop of single runs),
    at the fixed step without verification: batch semantics only (the chunk-invariance of
    verification and of the groups by step are test_sweep_edges' and test_stability's)."""
    robot, controller, members, settings = _members(variations)
    kw = dict(controller=controller, settings=settings, step=StepControl(auto=False, verify=False))
    return simulate(robot, stack(members), **kw).metrics, simulate(robot, stack(members), chunk_size=1, **kw).metrics


def _assert_same(a, b):
    # A member's numbers may not depend on its neighbours. The batches here mix delays, so they
    # run the per-member-delay program and the singles the shared-delay one. With loops compiled
    # whole (fjtune.configure) LLVM optimises a step as one function, and the two programs' code
    # is no longer the same instruction for instruction (XLA:CPU lets LLVM fuse a multiply and an
    # add into an FMA): 3.6e-16 relative measured on 12-17, bit for bit with FJTUNE_WHOLE_LOOPS=0.
    # Mixing members up would show far above 1e-13.
    # (With one member per device the compiled arithmetic used to differ: up to 1.7e-14 relative,
    # see shard.MIN_PER_DEVICE.)
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque"):
        np.testing.assert_allclose(a.column(k), b.column(k), rtol=1e-13, atol=0, err_msg=k)
    np.testing.assert_array_equal(a.status, b.status)


def test_batch_equals_loop_of_single_runs_with_per_member_delays():
    batch, singles = _batch_and_singles(
        [
            {},
            {"gains": [3.0, 12.0, 25.0, 30.0, 50.0, 70.0]},
            {"tau": [0.3, 1.7]},
            {"tau": [0.0123, 0.5], "scales": [2.0, 0.5, 1.5]},
        ]
    )
    _assert_same(batch, singles)
    assert len(np.unique(batch.rms_error)) == 4  # the members really differ


def test_diverging_member_is_flagged_and_others_unchanged():
    batch, singles = _batch_and_singles(
        [
            {},
            {"gains": [2.0, 10.0, 20.0, 30.0, 40.0, 6000.0]},
            {"tau": [0.5, 1.0]},
            {"scales": [0, 0, 0]},
        ]
    )
    assert batch.status[1] != Status.OK and np.all(batch.status[[0, 2, 3]] == Status.OK)
    _assert_same(batch, singles)
    stats = summarize(batch)
    assert stats["failures"] == 1 and np.isfinite(stats["rms_error_mean"])
    assert np.isinf(batch.rms_error[1])  # a failed member reports no number to average


def test_delay_off_the_grid_matches_finer_grid():
    """tau = 1.0005 s is not a multiple of dt = 1 ms; at dt = 0.5 ms it is."""
    off = ("plant.tau1=1.0005", "plant.tau2=0.9995", "sim.tau_max=2", SHORT)
    coarse, _ = _run("two_link", *off)
    fine, _ = _run("two_link", *off, "sim.dt=0.0005", "sim.save_every=0.001")
    assert np.abs(coarse.trajectories["q1"] - fine.trajectories["q1"]).max() < 1e-8  # measured 2.57e-9
    # and the half-step shift of the delays is resolved: on-grid delays give a different run
    on, _ = _run("two_link", "plant.tau1=1.0", "plant.tau2=1.0", "sim.tau_max=2", SHORT)
    assert np.abs(coarse.trajectories["q1"] - on.trajectories["q1"]).max() > 7e-7  # measured 2.82e-6


def test_float32_is_safe_for_the_measures():
    """float32 (sim.precision=float32): within the 1e-5 rad target, measured 1.00e-6 rad."""
    ref = reference("E42")
    robot, controller, params, settings = build("two_link")
    res = simulate(
        robot, broadcast(params, 1), controller=controller, settings=settings, trajectories=True, dtype=jnp.float32
    )
    assert res.trajectories["q1"].dtype == np.float32
    assert _max_q1_error(res, settings, ref) < 4e-6  # measured 1.00e-6
    m = ref["metrics"]  # measured rel: 1.1e-6, 5.6e-6, 3.9e-6
    np.testing.assert_allclose(res.metrics.rms_error[0], m["rms_e_10_20"], rtol=5e-6, atol=0)
    np.testing.assert_allclose(res.metrics.ultimate_bound[0], m["ub_max_abs_e_10_20"], rtol=2.2e-5, atol=0)
    np.testing.assert_allclose(res.metrics.peak_torque[0], m["max_abs_u"], rtol=1.6e-5, atol=0)


def test_compiled_step_does_not_repeat_its_arithmetic():
    """XLA's fusion copies cheap elementwise producers into every kernel that reads them; the
    perturbed parameters theta(t), read by nearly all of the step's kernels, made the compiled
    two_link step do 2.13x the adds, subtracts, multiplies and divides of the program it was
    given (12-17). The step computes them once (fjtune.fusion.computed_once): 1.42x
    measured with it, 1.8x is the bound."""
    from fjtune.sim import engine
    from fjtune.sim.montecarlo import draw

    from helpers import step_arithmetic

    cfg = load_config("two_link", "sim.t_end=0.05")
    p = problem_from(cfg)
    params = jax.tree.map(lambda a: np.asarray(a, np.float64), draw(p.params, cfg.montecarlo, cfg.seed, np.arange(8)))
    stepper = engine.Engine(p.robot, p.controller, p.settings).stepper(p.settings.dt)
    rows, idx = engine._reference_rows(params)
    lowered = engine._run.full.lower(stepper, params, rows, idx, shared_delays=True)
    given, compiled = step_arithmetic(lowered.as_text(dialect="hlo")), step_arithmetic(lowered.compile().as_text())
    assert given > 0 and compiled / given < 1.8


def test_reference_table_is_each_rows_sample_at_each_time():
    """The step's reference table (every (time, row) pair as one flat batch of the model's
    elementwise functions) against reference_sample called on one row at one time, for rows
    with different references and nominal parameters: a function that mixed batch entries
    would show here."""
    from fjtune.model import Reference, reference_sample
    from fjtune.sim.closed_loop import ClosedLoop
    from fjtune.sim.step import reference_at_zero, reference_table

    p = load("two_link")
    rows = stack(
        [
            p.params,
            p.params.replace(
                ref=Reference(
                    omega=jnp.asarray(2.3),
                    amplitude=jnp.asarray([0.7, -0.4]),
                    phase=jnp.asarray([0.3, 1.1]),
                    offset=jnp.asarray([0.1, -0.2]),
                )
            ),
            p.params.replace(plant=p.params.plant.replace(theta0=1.3 * p.params.plant.theta0)),
        ]
    )
    loop = ClosedLoop(p.robot.plant, p.controller)
    k0, length, dt = 37, 5, 1e-3
    table = jax.jit(lambda r: reference_table(loop, r, jnp.asarray(k0), length, dt))(rows)  # (length, 2, n, R)
    zero = jax.jit(lambda r: reference_at_zero(loop, r))(rows)  # (n, R)
    one = jax.jit(lambda ref, theta0, t: reference_sample(loop.plant, ref, theta0, t))  # a single row and time
    for r in range(3):
        ref, theta0 = jax.tree.map(lambda a: a[r], rows.ref), rows.plant.theta0[r]  # noqa: B023 called within the iteration
        cases = [(0.0, jax.tree.map(lambda a: a[:, r], zero))] + [  # noqa: B023 called within the iteration
            ((k0 + i + half) * dt, jax.tree.map(lambda a: a[i, j, :, r], table))  # noqa: B023 called within the iteration
            for i in (0, length - 1)
            for j, half in enumerate((0.5, 1.0))
        ]
        for t, got in cases:
            want = one(ref, theta0, jnp.asarray(t, jnp.float64))
            for name in ("qr", "qr_d", "F0", "F0_d", "F0_dd"):
                np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-13, atol=1e-12)


def test_runs_of_other_lengths_windows_and_thresholds_share_one_program_and_measure_their_own_window():
    """The run's length, measuring window and threshold are data: runs that differ only in them
    share one compiled forward program (the jit's cache does not grow), and each run's measures
    and verdict equal those computed in numpy from one longer run's saved trajectory over that
    run's own grid and window (a prefix of a longer run is the shorter run: chunks start at the
    same steps). Lengths of 300 and 450 steps end in a short chunk."""
    long, s = _run("two_link", "sim.t_end=0.5")
    traj = {k: np.asarray(v[0]) for k, v in long.trajectories.items()}  # (T, n) each
    x = np.sqrt(sum(np.sum(traj[k] ** 2, axis=1) for k in ("q1", "q1d", "q2", "q2d")))
    e = np.linalg.norm(traj["q1"] - traj["qr"], axis=1)
    peak_u = np.max(np.abs(traj["u"]), axis=1)
    sizes = []
    for t_end, settle, threshold in ((0.3, None, 1e6), (0.45, 0.1, 1e6), (0.5, 0.2, float(np.median(x[200:])))):
        over = [] if settle is None else [f"sim.settle={settle}"]
        res, q = _run(
            "two_link", f"sim.t_end={t_end}", *over, f"sim.divergence_threshold={threshold}", trajectories=False
        )
        sizes.append(compiler.compiled()["forward"])
        n = q.n_steps
        window = np.arange(n + 1) * q.dt >= q.settle_time - 1e-9 * q.dt
        diverged = bool(np.any(x[1 : n + 1][window[1:]] > threshold))
        m = {k: np.asarray(v)[0] for k, v in res.metrics.as_dict().items()}
        assert (m["status"] == Status.DIVERGED) == diverged
        assert m["t_final"] == pytest.approx(t_end, rel=1e-15)
        if not diverged:
            assert m["peak_torque"] == peak_u[: n + 1].max()
            np.testing.assert_allclose(m["rms_error"], np.sqrt(np.mean(e[: n + 1][window] ** 2)), rtol=1e-13)
            np.testing.assert_allclose(m["ultimate_bound"], e[: n + 1][window].max(), rtol=1e-15)
            np.testing.assert_allclose(
                m["rms_torque"], np.sqrt(np.mean(np.sum(traj["u"][: n + 1] ** 2, axis=1))), rtol=1e-13
            )
    assert sizes[0] == sizes[1] == sizes[2]
    assert Status.DIVERGED == m["status"]  # the low threshold did decide the last verdict


def test_narrow_launches_at_a_step_and_a_quarter_of_it_share_one_program_and_the_buffer_length_changes_no_number():
    """The step is data, and a narrow launch at the configured step, half or a quarter of it gets
    one buffer length, so they share one compiled forward program (the jit's cache does not
    grow); the next three halvings get the next length, and a wide launch keeps its own. Each
    run computes, to the bit, what the same step computes with the buffer only as long as it
    needs (a separately compiled program); where the memory budget cannot hold the longer
    buffers, the buffer stays as it was."""
    from fjtune.sim import engine, shard
    from fjtune.sim.montecarlo import draw

    cfg = load_config("single_link", "sim.t_end=0.3")
    p = problem_from(cfg)
    eng = engine.Engine(p.robot, p.controller, p.settings)
    narrow = shard.WIDE_PER_DEVICE
    lengths = [eng.program_settings(p.settings.dt / 2**j, narrow).buffer_len for j in range(6)]
    assert lengths[0] == lengths[1] == lengths[2] < lengths[3] == lengths[4] == lengths[5]
    assert lengths[0] == eng.at(p.settings.dt / 4).buffer_len > eng.at(p.settings.dt).buffer_len
    assert eng.program_settings(p.settings.dt, 2 * narrow).buffer_len == eng.at(p.settings.dt).buffer_len
    params = jax.tree.map(
        lambda a: np.asarray(a, np.float64),
        draw(p.params, cfg.montecarlo, cfg.seed, np.arange(narrow * jax.device_count())),
    )
    rows, idx = engine._reference_rows(params)
    placed, rows = shard.place(params, rows)
    sizes = []
    for dt in (p.settings.dt, p.settings.dt / 4):
        shared = engine._run(eng.stepper(dt, per_device=narrow), placed, rows, idx, shared_delays=True)[0]
        sizes.append(compiler.compiled()["forward"])
        alone = engine._run(eng.stepper(dt), placed, rows, idx, shared_delays=True)[0]  # the buffer it needs
        for k in shared:
            np.testing.assert_array_equal(np.asarray(shared[k]), np.asarray(alone[k]), err_msg=f"{k} at dt={dt}")
    assert sizes[0] + 1 == sizes[1]  # the exact-length program of the first step, not a new shared one
    tight = engine.Engine(p.robot, p.controller, p.settings, memory_budget_mb=1.0)
    assert tight.program_settings(p.settings.dt, narrow).buffer_len == eng.at(p.settings.dt).buffer_len


def test_the_quick_and_the_full_compile_give_the_same_bits():
    """A launch's work chooses its compile effort (compiler.Program: LLVM's level 1 below
    QUICK_WORK member-steps, XLA's default from there), so the same member must compute the
    same bits either way: the forward run's measures and saved trajectory on Monte-Carlo draws
    (switching, both delays, perturbations)."""
    from fjtune.sim import engine, shard
    from fjtune.sim.montecarlo import draw

    cfg = load_config("single_link", "sim.t_end=0.3")
    p = problem_from(cfg)
    params = jax.tree.map(
        lambda a: np.asarray(a, np.float64),
        draw(p.params, cfg.montecarlo, cfg.seed, np.arange(8 * jax.device_count())),
    )
    eng = engine.Engine(p.robot, p.controller, p.settings)
    stepper = eng.stepper(p.settings.dt)
    rows, idx = engine._reference_rows(params)
    placed, rows = shard.place(params, rows)
    s = p.settings
    outs = [
        engine._run.at(work)(
            stepper, placed, rows, idx, shared_delays=True, save_stride=s.save_stride, save_points=s.save_points
        )
        for work in (0, compiler.QUICK_WORK)
    ]
    assert engine._run.at(0) is engine._run.quick and engine._run.at(compiler.QUICK_WORK) is engine._run.full
    (m_quick, t_quick, _), (m_full, t_full, _) = outs
    for k in m_full:
        np.testing.assert_array_equal(np.asarray(m_quick[k]), np.asarray(m_full[k]), err_msg=k)
    for k in t_full:
        np.testing.assert_array_equal(np.asarray(t_quick[k]), np.asarray(t_full[k]), err_msg=k)
    # the Jacobians that choose each member's step, at the start and along the run
    times = np.linspace(0.0, s.t_end, 4)[1:]
    jac = [
        [np.asarray(j(stepper.loop, placed, h)) for h in pts(stepper, placed, rows, idx, times)]
        for pts, j in (
            (engine._points_program.quick, engine._jacobian_program.quick),
            (engine._points_program.full, engine._jacobian_program.full),
        )
    ]
    for a, b in zip(*jac):
        np.testing.assert_array_equal(a, b)
