"""Points of a robot's workspace for sups over the configuration q (the bounds of ``check``,
the Monte-Carlo box's validity check).

The workspace is the spec's joint ranges (:attr:`Robot.workspace`; the whole circle by
default). A product grid of ``points`` per joint covers it while that grid has at most
:data:`GRID_LIMIT` points; beyond (a 7-joint arm) uniform samples stand in for it, and
:func:`local_min` then descends from the worst samples, so that the extreme found is a local
one rather than a sample's. Which of the two was done is :class:`QPoints`' ``method``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

GRID_LIMIT = 20_000  # most points a full grid may have (17^3 = 4913 fits, 17^7 does not)
SAMPLES = 4096  # uniform samples of a workspace too large for its grid
LOCAL_STARTS = 8  # worst samples each local search starts from
LOCAL_STEPS = 60  # steps of each local search


@dataclasses.dataclass(frozen=True)
class QPoints:
    """Points over which a sup in q is taken, and how they were chosen."""

    points: np.ndarray  # (Q, n)
    method: str  # "grid" or "sampled"
    per_joint: int | None  # grid points per joint (grid only)
    ranges: np.ndarray  # (n, 2): the workspace

    def record(self) -> dict:
        """What a record says about these points."""
        return {
            "method": self.method,
            "points": int(len(self.points)),
            "per_joint": self.per_joint,
            "workspace": self.ranges.tolist(),
            "local_search": None
            if self.method == "grid"
            else {"starts": LOCAL_STARTS, "steps": LOCAL_STEPS, "samples": SAMPLES},
        }


def ranges_of(workspace, n: int) -> np.ndarray:
    """(n, 2) joint ranges: ``workspace`` (a robot's), or [-pi, pi] per joint when None."""
    return np.asarray(workspace if workspace is not None else ((-math.pi, math.pi),) * n, float).reshape(n, 2)


def grid(ranges: np.ndarray, points: int) -> np.ndarray:
    """Product grid of ``points`` per joint over ``ranges`` (an odd count on [-pi, pi] holds 0 and +-pi)."""
    axes = [np.linspace(lo, hi, points) for lo, hi in ranges]
    return np.array(list(itertools.product(*axes)), float).reshape(-1, len(ranges))


def q_points(
    workspace, n: int, points: int, *, limit: int | None = None, samples: int = SAMPLES, seed: int = 0
) -> QPoints:
    """The grid of ``points`` per joint when it has at most ``limit`` (:data:`GRID_LIMIT`) points, else ``samples``
    uniform draws (seeded: the same points each call) and the workspace's centre."""
    r = ranges_of(workspace, n)
    if points**n <= (GRID_LIMIT if limit is None else limit):
        return QPoints(grid(r, points), "grid", points, r)
    u = np.random.default_rng(seed).uniform(size=(samples, n))
    return QPoints(r[:, 0] + np.vstack([np.full(n, 0.5), u]) * (r[:, 1] - r[:, 0]), "sampled", None, r)


def local_min(
    f: Callable, starts: np.ndarray, ranges: np.ndarray, aux=None, steps: int = LOCAL_STEPS
) -> tuple[np.ndarray, np.ndarray]:
    """Projected descent of the scalar ``f(q, a)`` from each of ``starts`` (S, n) inside
    ``ranges``, ``a`` the start's row of ``aux`` (a pytree of (S, ...) arrays; None: no a): a gradient step scaled to
    the largest joint's, that grows on success and halves on failure (so never worse than the
    start). Returns (the end points (S, n), f there (S,))."""
    lo, hi = jnp.asarray(ranges[:, 0]), jnp.asarray(ranges[:, 1])
    aux = jnp.zeros(len(starts)) if aux is None else aux
    grad = jax.grad(f)

    def descend(q0, a):
        def body(_, c):
            q, fq, h = c
            g = grad(q, a)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            qn = jnp.clip(q - h * g / (jnp.max(jnp.abs(g)) + 1e-300), lo, hi)
            fn = f(qn, a)
            ok = fn < fq
            return jnp.where(ok, qn, q), jnp.where(ok, fn, fq), jnp.where(ok, 1.5 * h, 0.5 * h)

        return jax.lax.fori_loop(0, steps, body, (q0, f(q0, a), 0.05 * jnp.max(hi - lo)))[:2]

    q, fq = jax.jit(jax.vmap(descend))(jnp.asarray(starts, float), aux)
    return np.asarray(q), np.asarray(fq)
