"""The backward-difference baseline of Example 4.2 / Figure 6.

Velocities are first differences of the sampled positions, taken every T and held; q1, q2,
qr and F0 enter u in continuous time. With q(-T) = q(0) both differences start at 0, and u at
t = kT already uses the new sample.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from ..model.reference import RefSample
from .base import Nominal


@dataclasses.dataclass(frozen=True)
class DifferenceController:
    """No continuous state (c = ()); discrete state z = (q1 at the last sample, q2 there, v1, v2)."""

    name: ClassVar[str] = "difference"  # a class constant, not a field: every instance is equal (one compiled program)

    def continuous_size(self, n: int) -> int:
        return 0

    def init(self, q1, q2, ref: RefSample, gains, eta0, sample_time):
        zero = jnp.zeros_like(q1)
        return (), (q1, q2, zero, zero)

    def step(self, q1, q2, c, z, ref: RefSample, gains, nom: Nominal):
        k1, k2, k3, k4 = gains[0], gains[1], gains[3], gains[4]
        v1, v2 = z[2], z[3]
        xh2n = v1 - ref.qr_d + k1 * (q1 - ref.qr)
        xb3n = q2 - (ref.F0 - k2 * xh2n) / nom.K0
        x4sn = ref.F0_d / nom.K0 - k3 * xb3n  # (21): the paper prints F0'' here
        xb4n = v2 - x4sn
        u = nom.B0 * v2 - nom.K0 * (q1 - q2) + nom.J0 * (ref.F0_dd / nom.K0 - k4 * xb4n)
        return u, ()

    def sample(self, k, dt, q1, q2, z, sample_time):
        stride = jnp.maximum(jnp.round(sample_time / dt).astype(jnp.int32), 1)
        take = (k % stride) == 0
        T = stride * dt
        q1p, q2p, v1, v2 = z
        return (
            jnp.where(take, q1, q1p),
            jnp.where(take, q2, q2p),
            jnp.where(take, (q1 - q1p) / T, v1),
            jnp.where(take, (q2 - q2p) / T, v2),
        )
