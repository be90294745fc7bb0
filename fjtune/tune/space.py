"""The search space: the free gains in log space, inside a box.

Log space makes every gain positive by construction and gives the optimiser steps that are
relative (a step of 0.05 changes a gain by about 5 %) whatever the gain's magnitude. Frozen
gains are not parameters at all: the optimiser, the tangents and the box see only the free ones.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float

from ..errors import FjtuneError
from ..sim.params import GAIN_NAMES


@dataclasses.dataclass(frozen=True)
class Space:
    start: Float[np.ndarray, "6"]  # gains at the start (frozen ones keep these)
    lower: Float[np.ndarray, "6"]
    upper: Float[np.ndarray, "6"]
    free: tuple[int, ...]  # indices into GAIN_NAMES of the tuned gains

    @property
    def theta0(self) -> Float[np.ndarray, " m"]:
        return np.log(self.start[list(self.free)])

    @property
    def log_box(self) -> tuple[Float[np.ndarray, " m"], Float[np.ndarray, " m"]]:
        idx = list(self.free)
        return np.log(self.lower[idx]), np.log(self.upper[idx])

    def point(self, given: dict, key: str = "tune.at") -> Float[np.ndarray, "6"]:
        """The six gains named in ``given`` (a gain left out or None: its start), each finite,
        > 0 and inside the box, a frozen one at its start; FjtuneError naming ``key.GAIN`` of
        the first bad one. Values past a bound by rounding (a log-uniform draw of exp(log(bound)))
        are clipped onto it."""
        out = self.start.copy()
        for i, g in enumerate(GAIN_NAMES):
            v = given.get(g)
            if v is None:
                continue
            name = f"{key}.{g}"
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise FjtuneError(name, v, "must be a finite number > 0 (or null: the start's)")
            if i not in self.free:
                if not math.isclose(v, self.start[i], rel_tol=1e-12):
                    raise FjtuneError(name, v, f"frozen (tune.freeze) at its start {self.start[i]:.17g}")
                continue
            lo, hi = self.lower[i], self.upper[i]
            if not lo * (1 - 1e-12) <= v <= hi * (1 + 1e-12):
                raise FjtuneError(
                    name,
                    v,
                    f"must lie in the tuner's box [{lo:.6g}, {hi:.6g}] "
                    "(tune.lower/upper, or tune.lower_factor/upper_factor x the start)",
                )
            out[i] = min(max(float(v), lo), hi)
        return out

    def gains(self, theta: Float[ArrayLike, " m"]) -> Float[Array, "6"]:
        """All six gains for the free log-gains ``theta`` (traceable)."""
        return with_log_gains(jnp.asarray(self.start), self.free, theta)


def with_log_gains(
    gains: Float[Array, "*B 6"], free: tuple[int, ...], theta: Float[ArrayLike, " m"]
) -> Float[Array, "*B 6"]:
    """``gains`` (one row or a batch) with the gains ``free`` set to exp(theta) (traceable)."""
    return gains.at[..., jnp.asarray(free, int)].set(jnp.exp(theta))
