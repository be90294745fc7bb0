"""The parameters of any subset of a sweep's samples, built from their ids alone.

A chunk's batch is the experiment's member broadcast to the chunk, with the swept keys set from
the grid and, with Monte-Carlo on, draw ``seed_of(id)`` of :func:`fjtune.sim.montecarlo.draw` (keyed by
``(cfg.seed, draw index)``: every grid point sees the same random plants, so differences between
points are the axes' doing, not the dice's). Nothing depends on the chunking or the order.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Int

from ..config import Config, delay_bounds
from ..sim.montecarlo import Ranges, draw
from ..sim.params import SimParams, broadcast
from .axes import SINGLE_GAINS, set_axes
from .grid import Grid


def sample_params(
    base: SimParams, grid: Grid, mc: Ranges, seed: int, ids: Int[np.ndarray, " B"], gain_scale: float = 1.0
) -> SimParams:
    """The batch of samples ``ids``; ``gain_scale`` (the config's ``gains.scale``, already in
    ``base``'s gains) multiplies the values of single-gain axes, which set config keys."""
    at = grid.points[grid.point_of(ids)]
    dtype = base.gains.dtype
    scaled = lambda k, v: v * gain_scale if k in SINGLE_GAINS else v
    params = set_axes(
        broadcast(base, len(ids)), {k: jnp.asarray(scaled(k, at[:, a]), dtype) for a, k in enumerate(grid.keys)}
    )
    if grid.seeds:
        params = draw(params, mc, seed, grid.seed_of(ids))
    return params


def tau_bound(cfg: Config, grid: Grid) -> float:
    """The longest delay any sample has (sizes the delay buffer for the whole sweep): a drawn
    delay's range, else a swept delay's axis, else the configured delay."""
    longest = []
    for key, bound, drawn in zip(
        ("plant.tau1", "plant.tau2"),
        delay_bounds(cfg, drawn=bool(grid.seeds)),
        (cfg.montecarlo.tau1, cfg.montecarlo.tau2),
    ):
        swept = key in grid.keys and not (grid.seeds and drawn is not None)
        longest.append(np.max(grid.values[grid.keys.index(key)]) if swept else bound)
    return float(max(longest))
