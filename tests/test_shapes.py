"""The jaxtyping annotations of the engine's array functions are contracts the code keeps.

Nothing checks them when fjtune runs; here a handful of central functions are wrapped with
``jaxtyping.jaxtyped(typechecker=beartype.beartype)`` and called with batch-last arguments
(q of shape (n, B), theta (p, B)) built from the paper's robots: the shapes the engine passes
must pass, and a transposed batch or a mismatched joint count must raise jaxtyping's
TypeCheckError, where several of these functions would otherwise broadcast to a wrong answer
without a word. The last test runs a short simulation with the checks on, so the engine's own
calls are checked, not only those written here.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from beartype import beartype
from jaxtyping import TypeCheckError, jaxtyped

import fjtune
from fjtune.model import plant as plant_module
from fjtune.model import reference as reference_module
from fjtune.model.plant import Plant
from fjtune.model.reference import Reference
from fjtune.sim import delay, forward, metrics
from fjtune.sim import step as step_module
from fjtune.sim.metrics import Metrics
from fjtune.tune import objective

B = 5  # members; differs from every robot's n, so a transposed (B, n) argument cannot pass as (n, B)


def checked(fn):
    return jaxtyped(typechecker=beartype)(fn)


def batch(robot, seed: int = 0):
    """(q, qd, theta) of B members: joint angles and rates (n, B), parameters moved by up to 20 % (p, B)."""
    rng = np.random.default_rng(seed)
    q = jnp.asarray(rng.uniform(-np.pi, np.pi, (robot.n, B)))
    qd = jnp.asarray(rng.uniform(-2.0, 2.0, (robot.n, B)))
    theta = jnp.asarray(np.asarray(robot.theta0)[:, None] * rng.uniform(0.8, 1.2, (len(robot.theta0), B)))
    return q, qd, theta


@pytest.fixture(scope="module")
def two_link():
    return fjtune.load_robot("two_link")


@pytest.fixture(scope="module")
def single_link():
    return fjtune.load_robot("single_link")


def test_solve_and_matvec_take_batch_last_systems(two_link, single_link):
    solve, matvec = checked(plant_module.solve), checked(plant_module.matvec)
    q, qd, theta = batch(two_link)
    M = two_link.plant.inertia(q, theta)
    assert M.shape == (2, 2, B)
    x = solve(M, qd)
    np.testing.assert_allclose(matvec(M, x), qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(x, np.linalg.solve(np.moveaxis(M, -1, 0), qd.T[..., None])[..., 0].T, rtol=1e-10)
    with pytest.raises(TypeCheckError):
        solve(M, qd.T)  # batch-first right-hand side
    # A one-joint vector against a two-joint matrix: unchecked, matvec sums over the vector's one
    # joint and returns a (2, B) array that is no product at all.
    q1, qd1, theta1 = batch(single_link)
    assert plant_module.matvec(M, qd1).shape == (2, B)
    with pytest.raises(TypeCheckError):
        matvec(M, qd1)
    with pytest.raises(TypeCheckError):
        solve(single_link.plant.inertia(q1, theta1), qd)


def test_coriolis_and_inertia_rate_keep_the_batch_and_p2(two_link):
    coriolis, inertia_rate = checked(Plant.coriolis), checked(Plant.inertia_rate)
    plant = two_link.plant
    q, qd, theta = batch(two_link)
    C, Md = coriolis(plant, q, qd, theta), inertia_rate(plant, q, qd, theta)
    assert C.shape == Md.shape == (2, 2, B)
    S = Md - 2 * C  # property P2: skew-symmetric for every member
    np.testing.assert_allclose(S, -np.swapaxes(S, 0, 1), atol=1e-10)
    with pytest.raises(TypeCheckError):
        coriolis(plant, q, qd.T, theta)
    with pytest.raises(TypeCheckError):
        inertia_rate(plant, q, qd[:, :-1], theta)  # rates of one member fewer than the angles


def test_reference_follows_the_trailing_batch_axes(two_link):
    call = checked(Reference.__call__)
    rng = np.random.default_rng(1)
    amplitude, phase, offset = (jnp.asarray(rng.uniform(0.1, 1.0, (2, B))) for _ in range(3))
    ref = Reference(omega=jnp.asarray(rng.uniform(0.5, 2.0, B)), amplitude=amplitude, phase=phase, offset=offset)
    t = jnp.linspace(0.0, 1.0, B)
    qr = call(ref, t)
    np.testing.assert_allclose(qr, offset + amplitude * np.sin(ref.omega * t + phase), rtol=1e-12)
    one = jax.tree.map(lambda a: a[..., 0], ref)  # one member's reference at one time
    assert call(one, jnp.asarray(0.5)).shape == (2,)
    # Times with an extra leading axis broadcast to a (2, B) answer that drops the axis: the
    # annotation ties the output's trailing axes to t's.
    with pytest.raises(TypeCheckError):
        call(ref, t[None, :])


def test_metrics_update_adds_one_grid_point_per_member(two_link):
    update, rms = checked(metrics.update), checked(metrics.rms)
    rng = np.random.default_rng(2)
    e, u = jnp.asarray(rng.normal(size=(2, B))), jnp.asarray(rng.normal(size=(2, B)))
    x_norm, limit = jnp.ones(B), jnp.full((2, B), 0.5)
    take, in_window = jnp.ones(B, bool), jnp.asarray(True)
    acc = update(metrics.start(B, e.dtype), e, u, x_norm, in_window, take, limit)
    np.testing.assert_allclose(acc.sum_e2, np.sum(np.asarray(e) ** 2, axis=0))
    np.testing.assert_allclose(acc.max_u, np.abs(np.asarray(u)).max(axis=0))
    rms_error, _ = rms(acc)
    np.testing.assert_allclose(rms_error, np.linalg.norm(np.asarray(e), axis=0))
    with pytest.raises(TypeCheckError):
        update(metrics.start(B, e.dtype), e.T, u.T, x_norm, in_window, take, limit.T)  # batch-first errors
    with pytest.raises(TypeCheckError):
        update(metrics.start(B, e.dtype), e, u, x_norm, in_window, jnp.ones(B + 1, bool), limit)
    with pytest.raises(TypeCheckError):
        update(metrics.start(B, e.dtype), e, u[:1], x_norm, in_window, take, limit)  # torques of one joint


def test_delay_rows_stack_whole_states(two_link, single_link):
    layout = checked(delay.layout)
    q, qd, _ = batch(two_link)
    row = layout((q, qd, q, qd), qd, qd)
    assert row.shape == (12, B)
    # One joint's accelerations beside two joints' state: unchecked, a row of 11 that
    # delay.combine would read as one joint's (11 // 6).
    _, qd1, _ = batch(single_link)
    assert delay.layout((q, qd, q, qd), qd, qd1).shape == (11, B)
    with pytest.raises(TypeCheckError):
        layout((q, qd, q, qd), qd, qd1)


def test_objective_costs_are_one_per_member():
    member_costs, cvar = checked(objective.member_costs), checked(objective.cvar)
    obj = objective.Objective()
    rng = np.random.default_rng(3)
    e, u = jnp.asarray(rng.uniform(0.1, 1.0, B)), jnp.asarray(rng.uniform(1.0, 5.0, B))
    ok = jnp.asarray([True, True, False, True, True])
    costs = member_costs(obj, e, u, ok)
    assert costs.shape == (B,) and costs[2] == obj.failure_penalty
    assert cvar(costs, 0.0).shape == ()
    with pytest.raises(TypeCheckError):
        member_costs(obj, e, u, ok[:-1])
    with pytest.raises(TypeCheckError):
        cvar(costs[:, None], 0.0)  # a column of costs: cvar would count one member


# Patched where the engine looks them up: their module, and the modules that imported them by name (IMPORTED_BY).
ENGINE_FUNCTIONS = [
    (plant_module, "matvec"),
    (plant_module, "solve"),
    (metrics, "update"),
    (metrics, "rms"),
    (metrics, "smooth_peak"),
    (delay, "layout"),
    (delay, "reads"),
    (delay, "window"),
    (delay, "combine"),
    (delay, "push_row"),
    (step_module, "phases"),
    (step_module, "status_of"),
]
IMPORTED_BY = {"matvec": [reference_module], "phases": [forward], "status_of": [forward]}


def test_the_engine_calls_them_as_annotated(monkeypatch):
    calls: dict[str, int] = {}

    def counted(fn, name):
        check = checked(fn)

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            calls[name] = calls.get(name, 0) + 1
            return check(*args, **kwargs)

        return wrapper

    for module, name in ENGINE_FUNCTIONS:
        wrapper = counted(getattr(module, name), name)
        for m in [module, *IMPORTED_BY.get(name, [])]:
            monkeypatch.setattr(m, name, wrapper)
    monkeypatch.setattr(Plant, "coriolis", counted(Plant.coriolis, "coriolis"))
    monkeypatch.setattr(Reference, "__call__", counted(Reference.__call__, "reference"))
    # The checks run while JAX traces: programs traced before (this process's, the trace cache's) skip them.
    monkeypatch.setenv("FJTUNE_TRACE_CACHE", "0")
    jax.clear_caches()
    problem = fjtune.load("two_link", "sim.t_end=0.05")
    result = fjtune.simulate(problem, problem.batch(3))
    assert np.all(np.isfinite(result.metrics.rms_error))
    # the record's annotations hold for what simulate returns (a checked subclass: Metrics stays unchecked)
    checked(type("CheckedMetrics", (Metrics,), {}))(**result.metrics.as_dict())
    expected = {name for _, name in ENGINE_FUNCTIONS} | {"coriolis", "reference"}
    assert set(calls) == expected, f"never called: {sorted(expected - set(calls))}"
