"""Chang & Wu's observer-based position-feedback controller, eqs. (12), (13), (15), (21),
(23), (24), (27), with Theorem 3.1's initialisation through eta10, eta20."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from ..model.reference import RefSample
from .base import Nominal


@dataclasses.dataclass(frozen=True)
class ObserverController:
    """Continuous state c = (eta1, eta2); no discrete state."""

    name: ClassVar[str] = "observer"  # a class constant, not a field: every instance is equal (one compiled program)

    def continuous_size(self, n: int) -> int:
        return 2 * n

    def init(self, q1, q2, ref: RefSample, gains, eta0, sample_time):
        n = q1.shape[0]
        k01, k02 = gains[2], gains[5]
        eta1 = -k01 * (q1 - ref.qr) + eta0[:n]  # so that xh2(0) = eta10
        eta2 = -k02 * q2 + eta0[n:]  # so that xh4(0) = eta20
        return (eta1, eta2), ()

    def step(self, q1, q2, c, z, ref: RefSample, gains, nom: Nominal):
        k1, k2, k01, k3, k4, k02 = (gains[i] for i in range(6))
        eta1, eta2 = c
        xb1 = q1 - ref.qr  # tracking error
        eta1_d = (k1 * k01 - k01**2) * xb1 - k01 * eta1  # (12)
        xh2 = eta1 + k01 * xb1  # (13) estimate of xb2 = q1' - qr' + k1 xb1
        x3s = (ref.F0 - k2 * xh2) / nom.K0  # (15) virtual actuator position
        xb3 = q2 - x3s
        xh4 = eta2 + k02 * q2  # (24) estimate of q2'
        x4s = ref.F0_d / nom.K0 - k3 * xb3  # (21)
        xb4 = xh4 - x4s
        ff = ref.F0_dd / nom.K0 - k4 * xb4
        eta2_d = -k02 * (eta2 + k02 * q2) + ff  # (23)
        u = nom.B0 * xh4 - nom.K0 * (q1 - q2) + nom.J0 * ff  # (27)
        return u, (eta1_d, eta2_d)

    def sample(self, k, dt, q1, q2, z, sample_time):
        return z
