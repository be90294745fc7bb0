"""The cubic Hermite basis on [0, 1], and the root of a cubic Hermite segment.

One copy for both users: the delay buffer interpolates the stored history with it, and the
switch placement finds where a velocity changes sign inside a step with it.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def basis(s):
    """(h00, h10, h01, h11) at s, and their derivatives: p(s) = h00 p0 + h10 m0 + h01 p1 + h11 m1
    for values p0, p1 and slopes m0, m1 (per unit of s) at the ends."""
    s2, s3 = s * s, s * s * s
    value = (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, 3 * s2 - 2 * s3, s3 - s2)
    slope = (6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 6 * s - 6 * s2, 3 * s2 - 2 * s)
    return value, slope


@partial(jax.custom_jvp, nondiff_argnums=(4,))
def root(v0, d0, v1, d1, iters: int = 3):
    """s in [0, 1] where the cubic Hermite through (v0, d0) and (v1, d1) vanishes (Newton from
    the secant's root; ``d0``, ``d1`` are slopes per unit of s)."""
    s = jnp.clip(v0 / jnp.where(v0 == v1, 1.0, v0 - v1), 0.0, 1.0)
    for _ in range(iters):
        (b0, b1, b2, b3), (c0, c1, c2, c3) = basis(s)
        val = b0 * v0 + b1 * d0 + b2 * v1 + b3 * d1
        der = c0 * v0 + c1 * d0 + c2 * v1 + c3 * d1
        s = jnp.clip(s - val / jnp.where(der == 0, 1.0, der), 0.0, 1.0)
    return s


@root.defjvp
def _root_jvp(iters, primals, tangents):
    # The implicit function theorem at the root (zero where it is clipped to an end): a small
    # expression, where differentiating through the Newton iterations gives the sensitivity
    # scan a tangent graph that costs more than the rest of its step.
    s = root(*primals, iters)
    (b0, b1, b2, b3), (c0, c1, c2, c3) = basis(s)
    v0, d0, v1, d1 = primals
    der = c0 * v0 + c1 * d0 + c2 * v1 + c3 * d1
    tv0, td0, tv1, td1 = tangents
    ds = -(b0 * tv0 + b1 * td0 + b2 * tv1 + b3 * td1) / jnp.where(der == 0, 1.0, der)
    return s, jnp.where((s > 0) & (s < 1) & (der != 0), ds, 0.0)
