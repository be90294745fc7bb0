"""Delay ring buffer: past states at grid points, read back by cubic Hermite interpolation.

Storing each grid point's state and its (right-sided) time derivative makes the interpolant
C1 and fourth-order accurate, so a delay need not be a multiple of dt and every batch member
may have its own. Before t = 0 the history is the constant initial state.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DelayBuffer:
    x: Float[Array, "L d"]  # state at grid point k, in slot k mod L
    dx: Float[Array, "L d"]  # its time derivative
    x0: Float[Array, " d"]  # the constant history before t = 0


def init(x0: Float[Array, " d"], dx0: Float[Array, " d"], length: int) -> DelayBuffer:
    x = jnp.broadcast_to(x0, (length,) + x0.shape)
    dx = jnp.zeros_like(x).at[0].set(dx0)
    return DelayBuffer(x=x, dx=dx, x0=x0)


def push(buf: DelayBuffer, k: Int[Array, ""], x: Float[Array, " d"], dx: Float[Array, " d"]) -> DelayBuffer:
    """Store grid point k (overwrites grid point k - L)."""
    slot = k % buf.x.shape[0]
    # dynamic_update_slice, not a scatter: XLA updates it in place (a scatter's bounds
    # handling turned into a select over the whole buffer every step).
    put = lambda a, row: lax.dynamic_update_index_in_dim(a, row, slot, 0)
    return dataclasses.replace(buf, x=put(buf.x, x), dx=put(buf.dx, dx))


def read(buf: DelayBuffer, pos: Float[Array, ""], newest: Int[Array, ""], dt: float) -> Float[Array, " d"]:
    """State at time pos * dt, given grid points up to ``newest`` are stored.

    A query past the newest point (a delay shorter than the step) extrapolates the last
    interval's cubic.
    """
    L = buf.x.shape[0]
    k = jnp.minimum(jnp.floor(pos).astype(newest.dtype), newest - 1)
    s = pos - k
    i0, i1 = k % L, (k + 1) % L
    s2, s3 = s * s, s * s * s
    value = (
        (2 * s3 - 3 * s2 + 1) * buf.x[i0]
        + (s3 - 2 * s2 + s) * dt * buf.dx[i0]
        + (3 * s2 - 2 * s3) * buf.x[i1]
        + (s3 - s2) * dt * buf.dx[i1]
    )
    return jnp.where(pos <= 0, buf.x0, value)
