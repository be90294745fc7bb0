"""Delay ring buffer: past states at grid points, read back by cubic Hermite interpolation.

Storing each grid point's state and its (right-sided) time derivative makes the interpolant
C1 and fourth-order accurate, so a delay need not be a multiple of dt and every batch member
may have its own. Before t = 0 the history is the constant initial state.

A step reads each delay at t + dt/2 and t + dt: both fall in three consecutive grid points,
fetched with one gather (per-member gathers dominate the step on CPU otherwise).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Float, Int

WIDTH = 3  # grid points one step's reads of one delay can touch (the selects below assume 3)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DelayBuffer:
    rows: Float[Array, "L 2d"]  # [x, dx/dt] at grid point k, in slot k mod L
    x0: Float[Array, " d"]  # the constant history before t = 0


def init(x0: Float[Array, " d"], dx0: Float[Array, " d"], length: int) -> DelayBuffer:
    rows = jnp.broadcast_to(jnp.concatenate([x0, jnp.zeros_like(x0)]), (length, 2 * x0.shape[0]))
    return DelayBuffer(rows=rows.at[0].set(jnp.concatenate([x0, dx0])), x0=x0)


def push(buf: DelayBuffer, k: Int[Array, ""], x: Float[Array, " d"], dx: Float[Array, " d"]) -> DelayBuffer:
    """Store grid point k (overwrites grid point k - L)."""
    slot = k % buf.rows.shape[0]
    # dynamic_update_slice, not a scatter: XLA updates it in place.
    rows = lax.dynamic_update_index_in_dim(buf.rows, jnp.concatenate([x, dx]), slot, 0)
    return dataclasses.replace(buf, rows=rows)


def read_step(buf: DelayBuffer, pos: Float[Array, ""], newest: Int[Array, ""], dt: float):
    """States at times pos * dt and (pos + 1/2) * dt, grid points up to ``newest`` stored.

    Queries past the newest point (a delay under 1.5 dt) extrapolate the last stored cubic.
    """
    L, d = buf.rows.shape[0], buf.x0.shape[0]
    k0 = jnp.minimum(jnp.floor(pos).astype(newest.dtype), newest - (WIDTH - 1))
    win = buf.rows[(k0 + jnp.arange(WIDTH, dtype=k0.dtype)) % L]  # one gather: (WIDTH, 2d)

    def at(p):
        j = jnp.clip(jnp.floor(p).astype(k0.dtype) - k0, 0, WIDTH - 2)
        s = p - (k0 + j)
        a = jnp.where(j == 0, win[0], win[1])  # static slices and a select, not a gather
        b = jnp.where(j == 0, win[1], win[2])
        s2, s3 = s * s, s * s * s
        value = ((2 * s3 - 3 * s2 + 1) * a[:d] + (s3 - 2 * s2 + s) * dt * a[d:]
                 + (3 * s2 - 2 * s3) * b[:d] + (s3 - s2) * dt * b[d:])
        return jnp.where(p <= 0, buf.x0, value)

    return at(pos), at(pos + 0.5)
