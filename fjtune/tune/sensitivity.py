"""Each training member's smooth measures and their derivatives w.r.t. the free log-gains.

Two propagations (:data:`GRADIENTS`): ``sensitivity``, the hand-structured forward
sensitivities of :mod:`fjtune.sim.tangent` (the tangent buffer written in place, the primal
shared by the m directions), and ``jacfwd``, ``jax.jacfwd`` through the plain forward run of
:func:`fjtune.sim.forward.run` (the same numbers, JAX batching the tangents). Both are checked
against central differences in the tests.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..control import Controller
from ..errors import FjtuneError
from ..model.robots import Robot
from ..runtime import Keyed, release_programs_if_crowded
from ..sim import compiler, forward, shard, tangent
from ..sim.engine import Engine, _reference_rows
from ..sim.params import SimParams, SimSettings
from ..sim.status import Status


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Each member's smooth measures and their derivatives w.r.t. the free log-gains."""

    rms_error: Float[Array, " B"]
    rms_torque: Float[Array, " B"]
    smooth_peak: Float[Array, " B"]  # p-norm of |u| over the run: the peak torque's smooth stand-in
    peak_torque: Float[Array, " B"]  # the true peak (not differentiated)
    ok: Bool[Array, " B"]
    d_rms_error: Float[Array, "B m"]
    d_rms_torque: Float[Array, "B m"]
    d_smooth_peak: Float[Array, "B m"]


@functools.cache
def log_gains_setter(free: tuple[int, ...]) -> Callable:
    """``param_fn(p, theta)``: batch-last params with the gains ``free`` set to exp(theta).

    One function per ``free`` (cached): it is a static argument of the compiled sensitivities,
    and a new closure per call made every evaluation trace, lower and fetch its program again
    (docs/performance.md, "One gain setter per set of free gains")."""

    def set_gains(p: SimParams, theta):
        # Row by row, not g.at[free].set(...): that is a scatter, which XLA:CPU's classic
        # emitter turns into a loop of its own inside every step of the sensitivities.
        g, e = p.gains, jnp.exp(theta)
        rows = [jnp.broadcast_to(e[free.index(i)], g.shape[1:]) if i in free else g[i] for i in range(g.shape[0])]
        return p.replace(gains=jnp.stack(rows))

    return Keyed(set_gains, f"log_gains_setter{free!r}")  # the trace cache knows it by its free gains


def _sensitivity(out: dict) -> Sensitivity:
    return Sensitivity(
        rms_error=out["rms_error"],
        rms_torque=out["rms_torque"],
        smooth_peak=out["smooth_peak"],
        peak_torque=out["peak_torque"],
        ok=Status.is_ok(out["status"]),
        d_rms_error=out["d_rms_error"],
        d_rms_torque=out["d_rms_torque"],
        d_smooth_peak=out["d_smooth_peak"],
    )


_tangent_run = compiler.program(
    "sensitivities", tangent.run, static_argnames=tangent.STATIC, what="the step with its sensitivities"
)


def _by_tangents(stepper, params, rows, idx, theta, shared, free):
    # Always the full compile: at LLVM's level 1 the derivatives round differently (1e-16
    # relative; the forward run does not), and a training batch must give the same numbers
    # whatever the size of its chunks.
    return _sensitivity(
        _tangent_run(stepper, params, rows, idx, theta, shared_delays=shared, param_fn=log_gains_setter(free))
    )


@partial(compiler.top_level, static_argnums=(5, 6))
def _by_jacfwd(stepper, params, rows, idx, theta, shared, free):
    set_gains = log_gains_setter(free)
    to_last = lambda a: jnp.moveaxis(a, 0, -1)

    def measures(th):
        g = set_gains(jax.tree.map(to_last, params), th).gains
        m = forward.run(stepper, params.replace(gains=jnp.moveaxis(g, -1, 0)), rows, idx, shared_delays=shared)[0]
        vals = tuple(m[k] for k in tangent.MEASURES)
        return vals, (vals, m["peak_torque"], m["status"])

    d, ((e, u, p), peak, status) = jax.jacfwd(measures, has_aux=True)(theta)
    return Sensitivity(
        rms_error=e,
        rms_torque=u,
        smooth_peak=p,
        peak_torque=peak,
        ok=Status.is_ok(status),
        d_rms_error=d[0],
        d_rms_torque=d[1],
        d_smooth_peak=d[2],
    )


GRADIENTS = {"sensitivity": _by_tangents, "jacfwd": _by_jacfwd}


def batch_function(gradient: str):
    """The (measures, Jacobians) function of a chunk for ``gradient``; FjtuneError if unknown."""
    if gradient not in GRADIENTS:
        raise FjtuneError("tune.gradient", gradient, f"must be one of {', '.join(GRADIENTS)}")
    return GRADIENTS[gradient]


def sensitivity_fn(
    robot: Robot,
    controller: Controller,
    settings: SimSettings,
    params: SimParams,
    free: tuple[int, ...],
    chunk_size: int,
    *,
    gradient: str = "sensitivity",
    dt: float | None = None,
) -> Callable[[Float[Array, " m"]], Sensitivity]:
    """theta -> :class:`Sensitivity` of every member of ``params`` at gains ``theta``, at step
    ``dt`` (default ``settings.dt``, which the steps sharing a program are counted from:
    :meth:`~fjtune.sim.engine.Engine.program_settings`).

    ``params.gains`` supply the frozen gains. The batch is cut into chunks of at most
    ``chunk_size`` as :func:`fjtune.simulate` cuts it (split over the devices), once, with their
    reference rows, since only theta changes from one call to the next; chunks whose members
    share their delays read the buffer by slices.
    """
    batch = batch_function(gradient)
    engine = Engine(robot, controller, settings, chunk_size=chunk_size)
    # Strong float64 leaves (as simulate makes them): weak-typed scalars from the config would
    # otherwise give the same batch a second compiled program.
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
    # The forward run's chunks (ordered by delay windows, at most a tile per CPU device: wider
    # chunks of sensitivities ran slower, docs/performance.md, "The sensitivities' chunks").
    dt = settings.dt if dt is None else dt
    order, parts = engine._chunks(params, engine.at(dt), False, at_least=shard.MIN_PER_DEVICE)
    stepper = engine.launch_stepper(dt, parts[0][1], jax.device_count())
    inverse = np.argsort(order)
    chunks = []
    for m, c, shared in parts:
        rows, idx = _reference_rows(c)
        placed, rows = shard.place(c, rows)
        chunks.append((m, placed, rows, None if idx is None else shard.place(idx)[0], shared))

    def evaluate(theta) -> Sensitivity:
        release_programs_if_crowded()
        theta = jnp.asarray(theta, jnp.float64)
        parts = [
            jax.tree.map(lambda a: np.asarray(a)[:m], shard.fetch(batch(stepper, c, rows, idx, theta, shared, free)))  # noqa: B023 called within the iteration
            for m, c, rows, idx, shared in chunks
        ]
        return jax.tree.map(lambda *a: np.concatenate(a)[inverse], *parts)

    return evaluate
