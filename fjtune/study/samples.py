"""The parameters of any subset of a sweep's samples, built from their ids alone.

A chunk's batch is the experiment's member broadcast to the chunk, with the swept keys set from
the grid and, with Monte-Carlo on, draw ``seed_of(id)`` of :func:`montecarlo.draw` (keyed by
``(cfg.seed, draw index)``: every grid point sees the same random plants, so differences between
points are the axes' doing, not the dice's). Nothing depends on the chunking or the order.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Int

from ..config import Config
from ..sim.problem import SimParams, broadcast
from .axes import set_axes
from .config import MonteCarloConfig
from .grid import Grid
from .montecarlo import draw


def sample_params(base: SimParams, grid: Grid, mc: MonteCarloConfig, seed: int,
                  ids: Int[np.ndarray, " B"]) -> SimParams:
    """The batch of samples ``ids``."""
    at = grid.points[grid.point_of(ids)]
    dtype = base.gains.dtype
    params = set_axes(broadcast(base, len(ids)),
                      {k: jnp.asarray(at[:, a], dtype) for a, k in enumerate(grid.keys)})
    if grid.seeds:
        params = draw(params, mc, seed, grid.seed_of(ids))
    return params


def tau_bound(cfg: Config, grid: Grid) -> float:
    """The longest delay any sample has (sizes the delay buffer for the whole sweep)."""
    longest = []
    for key, base, drawn in (("plant.tau1", cfg.plant.tau1, cfg.montecarlo.tau1),
                             ("plant.tau2", cfg.plant.tau2, cfg.montecarlo.tau2)):
        if grid.seeds and drawn is not None:
            longest.append(max(drawn))
        elif key in grid.keys:
            longest.append(np.max(grid.values[grid.keys.index(key)]))
        else:
            longest.append(base)
    return float(max(longest))
