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
Integer leaves of the carry (step index, status) have no tangent and ride along as aux data.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float

from ..sim import metrics
from ..sim.integrate import ClosedLoop, time_signatures
from ..sim.problem import SimParams, batch_size

_TIME_CHUNK = 128  # at most this many steps' time samples are computed together


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Each member's smooth measures and their derivatives w.r.t. the free log-gains."""

    rms_error: Float[Array, " B"]
    rms_torque: Float[Array, " B"]
    ok: Bool[Array, " B"]
    d_rms_error: Float[Array, "B m"]
    d_rms_torque: Float[Array, "B m"]


def _real(a) -> bool:
    return jnp.issubdtype(a.dtype, jnp.inexact)


def _split(tree) -> tuple[list, list]:
    """(real leaves, other leaves): what has a tangent and what rides along."""
    leaves = jax.tree.leaves(tree)
    return [a for a in leaves if _real(a)], [a for a in leaves if not _real(a)]


def _join(like, reals: list, others: list):
    """The tree of ``like`` rebuilt from :func:`_split`'s two lists."""
    leaves, treedef = jax.tree.flatten(like)
    r, o = iter(reals), iter(others)
    return jax.tree.unflatten(treedef, [next(r) if _real(a) else next(o) for a in leaves])


def _smooth_measures(acc: metrics.Accumulator) -> tuple[Array, Array]:
    return jnp.sqrt(acc.sum_e2 / jnp.maximum(acc.count, 1)), jnp.sqrt(acc.sum_u2 / jnp.maximum(acc.count_u, 1))


def member(loop: ClosedLoop, free: tuple[int, ...], theta: Float[Array, " m"], p: SimParams,
           sigs: SimParams, idx) -> tuple:
    """One member: ((rms_error, rms_torque, ok), (d rms_error, d rms_torque) each (m,))."""
    s = loop.settings
    free_idx = jnp.asarray(free, int)
    with_theta = lambda th: p.replace(gains=p.gains.at[free_idx].set(jnp.exp(th)))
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
        table = jax.vmap(lambda q: loop.time_samples(q, k, length), out_axes=1)(sigs)
        return lax.scan(step, state, jax.tree.map(lambda a: a[:, idx], table))[0]

    state = (reals, others, treals)
    length = _chunk_length(s.n_steps)
    n_chunks, rest = divmod(s.n_steps, length)
    if n_chunks:
        state = lax.scan(lambda st, _: (advance(st, length), None), state, None, length=n_chunks)[0]
    if rest:
        state = advance(state, rest)
    reals, others, treals = state
    carry = _join(like, reals, others)
    tacc = jax.vmap(lambda t: _join(like, t, others).acc)(treals)
    (e, u), (de, du) = jax.vmap(lambda ta: jax.jvp(_smooth_measures, (carry.acc,), (ta,)),
                                out_axes=(None, 0))(tacc)
    return (e, u, carry.status == metrics.OK), (de, du)


def _chunk_length(n_steps: int) -> int:
    """Steps per chunk: a divisor of n_steps near _TIME_CHUNK where there is one.

    A remainder chunk is a second copy of the jvp'd step in the program, and compiling that
    step is most of the compile time (1000 or 20000 steps: chunks of 125, no remainder).
    """
    for length in range(_TIME_CHUNK, _TIME_CHUNK // 2, -1):
        if n_steps % length == 0:
            return length
    return _TIME_CHUNK


@partial(jax.jit, static_argnums=(0, 1))
def _batch(loop: ClosedLoop, free: tuple[int, ...], theta, params: SimParams, sigs: SimParams, idx):
    (e, u, ok), (de, du) = jax.vmap(lambda p, i: member(loop, free, theta, p, sigs, i),
                                    in_axes=(0, 0))(params, idx)
    return Sensitivity(rms_error=e, rms_torque=u, ok=ok, d_rms_error=de, d_rms_torque=du)


def sensitivity_fn(loop: ClosedLoop, params: SimParams, free: tuple[int, ...],
                   chunk_size: int) -> Callable[[Float[Array, " m"]], Sensitivity]:
    """theta -> :class:`Sensitivity` of every member of ``params`` at gains ``theta``.

    ``params.gains`` supply the frozen gains. The batch is cut into chunks of ``chunk_size``
    once (the last padded, so one program serves all) with their time signatures, since only
    theta changes from one call to the next.
    """
    # Strong float64 leaves (as simulate makes them): weak-typed scalars from the config would
    # otherwise give the same batch a second compiled program.
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
    B = batch_size(params)
    size = min(chunk_size, B)
    chunks = []
    for i in range(0, B, size):
        c = jax.tree.map(lambda a: a[i : i + size], params)
        m = batch_size(c)
        if m < size:
            c = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], size - m, 0)]), c)
        chunks.append((m, c, *time_signatures(c)))

    def evaluate(theta) -> Sensitivity:
        theta = jnp.asarray(theta, jnp.float64)
        parts = [jax.tree.map(lambda a: a[:m], _batch(loop, free, theta, c, sigs, idx))
                 for m, c, sigs, idx in chunks]
        return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)

    return evaluate
