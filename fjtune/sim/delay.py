"""Delay ring buffer, batch-last: past states at grid points, read back by cubic Hermite
interpolation.

The buffer holds, for grid point k in slot k mod L, [q1, q1', q2, q2', q1'', q2''] of every
member as columns: ``rows[slot]`` is a (6n, B) block, so a write is one in-place
``dynamic_update_slice`` and a read is a slice, never a per-member gather, whenever the members
of a batch share the read's window. Storing each grid point's state and its derivative makes
the interpolant C1 and fourth-order accurate, so a delay need not be a multiple of dt and every
member may have its own. Before t = 0 the history is the constant initial state.

A step at t = k dt reads each delay at t + dt/2 and t + dt. Since the delay and dt are fixed,
the window's position relative to k and the Hermite weights are the same at every step: they
are computed once per run (:class:`Reads`), and a step only fetches three slots and takes a
fixed linear combination of them. Members whose windows share their offset (equal delays up to
a fraction of dt) read one slice; otherwise the offsets are per member and a read gathers.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int

from . import hermite

WIDTH = 3  # grid points one step's two reads of one delay can touch


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DelayBuffer:
    rows: Float[Array, "L 6n B"]  # [q1, q1', q2, q2', q1'', q2''] of grid point k in slot k mod L


# The stored row of a grid point is [q1, q1', q2, q2', q1'', q2''] (the rest of dx/dt is part of
# the state already): each component's value and slope rows, as (value, slope) row blocks.
COMPONENTS = ((0, 1), (1, 4), (2, 3), (3, 5))  # q1, q1', q2, q2': (value block, slope block)


# "6*n", not "6n": jaxtyping evaluates a dimension that is no name as a Python expression.
def layout(x: tuple, q1dd: Float[Array, " n *batch"], q2dd: Float[Array, " n *batch"]) -> Float[Array, " 6*n *batch"]:
    """The stored row of a grid point from the state x = (q1, q1', q2, q2') and the accelerations."""
    return jnp.concatenate([*x, q1dd, q2dd])


def init(x0: tuple, q1dd, q2dd, length: int) -> DelayBuffer:
    """The constant history (accelerations 0) in every slot, grid point 0 in slot 0."""
    zero = jnp.zeros_like(q1dd)
    history = layout(x0, zero, zero)
    rows = jnp.broadcast_to(history, (length,) + history.shape)
    return DelayBuffer(rows=lax.dynamic_update_index_in_dim(rows, layout(x0, q1dd, q2dd), 0, 0))


def push_row(buf: DelayBuffer, k: Int[Array, ""], row) -> DelayBuffer:
    """Store grid point k's :func:`layout` row (overwrites grid point k - L); k is shared by the
    batch, so this is an in-place dynamic_update_slice."""
    return DelayBuffer(rows=lax.dynamic_update_index_in_dim(buf.rows, row, k % buf.rows.shape[0], 0))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Reads:
    """How one delay is read at t + dt/2 and t + dt, for every step of the run."""

    offset: Int[Array, "*b"]  # the window is grid points k + offset .. k + offset + 2; () when shared
    weights: Float[Array, "2 2 3 B"]  # [half|end, value|slope, window point]: Hermite weights (slopes * dt)
    start: Float[Array, "2 B"]  # a read is the constant history while k <= start (its time <= 0)


def _offset(tau, dt: float | Float[Array, ""]):
    """The first grid point of a delay's window, relative to k (float): at most two before k."""
    return jnp.minimum(jnp.floor(0.5 - tau / dt), -2.0)


def reads(tau: Float[Array, " B"], dt: float | Float[Array, ""], shared_tau: Float[Array, ""] | None = None) -> Reads:
    """The reads of delay ``tau`` (per member) at step ``dt``. ``shared_tau``: when every
    member's window has the same offset (the caller checked), the delay of a member held whole on
    every device; the offset is then its one scalar and a read is a slice. (Member 0's offset
    would be one device's: a collective across devices, see
    :meth:`fjtune.sim.step.Stepper.constants`.)

    Query positions, in grid units, are k + delta (half) and k + delta + 1/2 (end) with
    delta = 1/2 - tau/dt. The window starts at most two points before k (a delay under 1.5 dt
    extrapolates the last stored cubic).
    """
    delta = 0.5 - tau / dt
    offset = _offset(tau, dt)
    rows_w = []
    for pos in (delta, delta + 0.5):
        j = jnp.clip(jnp.floor(pos) - offset, 0.0, 1.0)  # which of the window's two segments
        s = pos - offset - j
        (h00, h10, h01, h11), _ = hermite.basis(s)
        zero = jnp.zeros_like(s)
        first = j == 0
        value = jnp.stack([jnp.where(first, h00, zero), jnp.where(first, h01, h00), jnp.where(first, zero, h01)])
        slope = dt * jnp.stack([jnp.where(first, h10, zero), jnp.where(first, h11, h10), jnp.where(first, zero, h11)])
        rows_w.append(jnp.stack([value, slope]))
    off = offset if shared_tau is None else _offset(shared_tau, dt)
    return Reads(offset=off.astype(jnp.int32), weights=jnp.stack(rows_w), start=jnp.stack([-delta, -delta - 0.5]))


def window(buf: DelayBuffer, r: Reads, k: Int[Array, ""]) -> list:
    """The three stored rows a step at t = k dt reads for one delay: slices when the offset is
    shared, else a gather per slot. Works on any buffer ``(L, ..., B)`` (the tangent buffer of
    the sensitivities has a direction axis in the middle)."""
    L = buf.rows.shape[0]
    if r.offset.ndim == 0:  # one window for the batch: three slices
        return [lax.dynamic_index_in_dim(buf.rows, (k + r.offset + i) % L, 0, keepdims=False) for i in range(WIDTH)]
    shape = (1,) * (buf.rows.ndim - 1) + r.offset.shape
    return [jnp.take_along_axis(buf.rows, ((k + r.offset + i) % L).reshape(shape), axis=0)[0] for i in range(WIDTH)]


def combine(win: list, r: Reads, k: Int[Array, ""], x0: tuple, width: int):
    """(state at t + dt/2 - tau, at t + dt - tau) from a :func:`window`, as component tuples:
    the first ``width`` components (2: (q1, q1'), enough for H1; 4: the whole state); ``x0`` is
    the constant history before t = 0. Linear in (win, x0) for fixed weights."""
    n = win[0].shape[0] // 6
    block = lambda w, b: w[b * n : (b + 1) * n]
    out = []
    for a in range(2):
        wv, ws = r.weights[a, 0], r.weights[a, 1]
        history = k <= r.start[a]
        comps = []
        for c, (vb, sb) in enumerate(COMPONENTS[:width]):
            val = sum(wv[i] * block(win[i], vb) + ws[i] * block(win[i], sb) for i in range(WIDTH))
            comps.append(jnp.where(history, x0[c], val))
        out.append(tuple(comps))
    return out[0], out[1]


def read(buf: DelayBuffer, r: Reads, k: Int[Array, ""], x0: tuple, width: int):
    """:func:`combine` of :func:`window`: one delay's two reads at step k."""
    return combine(window(buf, r, k), r, k, x0, width)
