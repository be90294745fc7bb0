"""Forward sensitivities of the closed loop w.r.t. the free log-gains, propagated in the scan.

DiffTune's forward sensitivity propagation: alongside the primal carry (state, observer, delay
ring buffer, metrics accumulator) each step carries its m tangents d carry / d theta_j, one per
free log-gain. A step is ``jax.jvp`` of :meth:`ClosedLoop.step` w.r.t. (carry, theta), vmapped
over the m tangent directions only: the primal is unbatched, so it is computed once, and the
m tangent buffers are written in place in the same step as the primal one. At the end the
accumulator's smooth sums (sum of |e|^2 over the settle window, sum of |u|^2) and their tangents
give each member's RMS error and RMS torque with their gradients; the ultimate bound and the
peak torque are maxima and are not differentiated.

Memory is (1 + m) times the forward run's carry and does not grow with the horizon (reverse
mode would have to keep, or recompute, every step's residuals, ring buffer reads included).
Integer leaves of the carry (step index, status) and the leaves whose derivative is zero (the
held switching signs and the like, :data:`_NO_TANGENT`) have no tangent and ride along as aux data.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float

from ..errors import FjtuneError
from ..sim import metrics, shard
from ..sim.integrate import TIME_CHUNK, ClosedLoop, Signatures, run_one, time_signatures
from ..sim.problem import SimParams, batch_size, padded_chunks
from .space import with_log_gains

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Each member's smooth measures and their derivatives w.r.t. the free log-gains."""

    rms_error: Float[Array, " B"]
    rms_torque: Float[Array, " B"]
    ok: Bool[Array, " B"]
    d_rms_error: Float[Array, "B m"]
    d_rms_torque: Float[Array, "B m"]


# Carry fields whose derivative w.r.t. the gains is zero (the held switching signs, the square
# wave's next switch, sample counts) or not wanted (the maxima): no tangent is carried for them,
# which spares the tangents of every friction term.
_NO_TANGENT = frozenset({"modes", "next_switch", "count", "count_u", "max_e", "max_u"})


def _has_tangent(path, a) -> bool:
    return jnp.issubdtype(a.dtype, jnp.inexact) and not _NO_TANGENT & {getattr(k, "name", None) for k in path}


def _split(tree) -> tuple[list, list]:
    """(leaves with a tangent, other leaves): what is differentiated and what rides along."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [a for k, a in leaves if _has_tangent(k, a)], [a for k, a in leaves if not _has_tangent(k, a)]


def _join(like, reals: list, others: list):
    """The tree of ``like`` rebuilt from :func:`_split`'s two lists."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    r, o = iter(reals), iter(others)
    return jax.tree.unflatten(treedef, [next(r) if _has_tangent(k, a) else next(o) for k, a in leaves])


def member(loop: ClosedLoop, free: tuple[int, ...], theta: Float[Array, " m"], p: SimParams,
           sigs: Signatures, idx) -> tuple:
    """One member: ((rms_error, rms_torque, ok), (d rms_error, d rms_torque) each (m,))."""
    s = loop.settings
    with_theta = lambda th: p.replace(gains=with_log_gains(p.gains, free, th))
    basis = jnp.eye(len(free), dtype=theta.dtype)
    # The m tangent directions are vmapped with the primal left unbatched (out_axes None):
    # one primal evaluation per step, m tangent evaluations fused with it.
    push = lambda f, primals: jax.vmap(
        lambda t, v: jax.jvp(f, primals, (t, v), has_aux=True), out_axes=(None, 0, None))

    # t = 0: eta(0), u(0) and the buffer's first derivative already depend on the gains.
    init = lambda th: _split(loop.init(with_theta(th)))
    reals, treals, others = jax.vmap(lambda v: jax.jvp(init, (theta,), (v,), has_aux=True),
                                     out_axes=(None, 0, None))(basis)
    like = jax.eval_shape(loop.init, p)  # the carry's structure and dtypes

    def step(state, samples):
        reals, others, treals = state

        def f(r, th):
            return _split(loop.step(_join(like, r, others), with_theta(th), *samples))

        reals, treals, others = push(f, (reals, theta))(treals, basis)
        return (reals, others, treals), None

    def advance(state, length: int):
        k = _join(like, *state[:2]).k
        return lax.scan(step, state, loop.member_samples(loop.time_table(sigs, k, length), idx))[0]

    state = (reals, others, treals)
    length = _chunk_length(s.n_steps)
    n_chunks, rest = divmod(s.n_steps, length)
    if n_chunks:
        state = lax.scan(lambda st, _: (advance(st, length), None), state, None, length=n_chunks)[0]
    if rest:
        state = advance(state, rest)
    reals, others, treals = state
    carry = _join(like, reals, others)
    zeros = [jnp.zeros_like(a) for a in others]  # the tangents of what has none
    tacc = jax.vmap(lambda t: _join(like, t, zeros).acc)(treals)
    (e, u), (de, du) = jax.vmap(lambda ta: jax.jvp(metrics.rms, (carry.acc,), (ta,)),
                                out_axes=(None, 0))(tacc)
    return (e, u, carry.status == metrics.OK), (de, du)


def _chunk_length(n_steps: int) -> int:
    """Steps per chunk: a divisor of n_steps near TIME_CHUNK where there is one.

    A remainder chunk is a second copy of the jvp'd step in the program, and compiling that
    step is most of the compile time (1000 or 20000 steps: chunks of 125, no remainder).
    """
    for length in range(TIME_CHUNK, TIME_CHUNK // 2, -1):
        if n_steps % length == 0:
            return length
    return TIME_CHUNK


@partial(jax.jit, static_argnums=(0, 1))
def _batch(loop: ClosedLoop, free: tuple[int, ...], theta, params: SimParams, sigs: Signatures, idx):
    (e, u, ok), (de, du) = jax.vmap(lambda p, i: member(loop, free, theta, p, sigs, i),
                                    in_axes=(0, 0))(params, idx)
    return Sensitivity(rms_error=e, rms_torque=u, ok=ok, d_rms_error=de, d_rms_torque=du)


@partial(jax.jit, static_argnums=(0, 1))
def _batch_jacfwd(loop: ClosedLoop, free: tuple[int, ...], theta, params: SimParams, sigs: Signatures, idx):
    """:func:`_batch` by ``jax.jacfwd`` through the forward scan of :func:`run_one`: the same
    numbers (the tangents are carried through the same scan), with JAX batching the tangents."""
    def measures(th):
        p = params.replace(gains=with_log_gains(params.gains, free, th))
        m, _ = jax.vmap(lambda q, i: run_one(loop, q, sigs, i, False))(p, idx)
        e, u = m["rms_error"], m["rms_torque"]
        return (e, u), (e, u, m["status"] == metrics.OK)

    (de, du), (e, u, ok) = jax.jacfwd(measures, has_aux=True)(theta)
    return Sensitivity(rms_error=e, rms_torque=u, ok=ok, d_rms_error=de, d_rms_torque=du)


GRADIENTS = {"sensitivity": _batch, "jacfwd": _batch_jacfwd}


def batch_function(gradient: str):
    """The jitted (measures, Jacobians) function of a chunk for ``gradient``; FjtuneError if unknown."""
    if gradient not in GRADIENTS:
        raise FjtuneError("tune.gradient", gradient, f"must be one of {', '.join(GRADIENTS)}")
    return GRADIENTS[gradient]


def sensitivity_fn(loop: ClosedLoop, params: SimParams, free: tuple[int, ...], chunk_size: int, *,
                   gradient: str = "sensitivity") -> Callable[[Float[Array, " m"]], Sensitivity]:
    """theta -> :class:`Sensitivity` of every member of ``params`` at gains ``theta``.

    ``gradient`` picks the propagation (:data:`GRADIENTS`): the hand-written forward
    sensitivities of :func:`member` or ``jax.jacfwd`` of the forward run. ``params.gains``
    supply the frozen gains. The batch is cut into chunks of ``chunk_size`` (split over the
    devices as in :func:`fjtune.simulate`) once, with their time signatures, since only theta
    changes from one call to the next.
    """
    batch = batch_function(gradient)
    # Strong float64 leaves (as simulate makes them): weak-typed scalars from the config would
    # otherwise give the same batch a second compiled program.
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
    size = shard.round_to_devices(min(chunk_size, batch_size(params)))
    chunks = [(m, *shard.place(c, *time_signatures(c))) for m, c in padded_chunks(params, size)]

    def evaluate(theta) -> Sensitivity:
        theta = jnp.asarray(theta, jnp.float64)
        parts = [jax.tree.map(lambda a: a[:m], shard.fetch(batch(loop, free, theta, c, sigs, idx)))
                 for m, c, sigs, idx in chunks]
        return jax.tree.map(lambda *a: np.concatenate(a), *parts)

    return evaluate
