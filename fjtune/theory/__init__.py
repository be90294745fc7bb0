"""Theorem 3.1 made evaluable (docs/theorem.md): bounds, the chain, searches.

For a batch of gain vectors (sweeps)::

    bounds = bounds_from_config(cfg)           # gain-free, once
    out = certify(bounds, gains, constants)     # gains (B, 6), constants (22,) or (B, 22)
    out["certified"], out["min_ratio"], out["mu"]

For one gain vector, every level of the chain: ``evaluate(bounds, k, c)``, a :class:`ChainLevels`
(``.certified``, ``.ratios``, ``.mu``, ...).
"""

from .bounds import (
    NO_H_BOUNDS,
    NOT_EVALUABLE,
    Bounds,
    HBounds,
    bounds_from_config,
    check_h_bounds,
    compute_bounds,
    h_bounds_of,
    theory_unavailable,
)
from .chain import CONDITION_NAMES, CONSTANT_NAMES, ChainLevels, certify, evaluate, k02_interval
from .search import min_gains_joint, search_constants, sequential_gains

__all__ = [
    "NO_H_BOUNDS",
    "NOT_EVALUABLE",
    "Bounds",
    "HBounds",
    "bounds_from_config",
    "check_h_bounds",
    "compute_bounds",
    "h_bounds_of",
    "theory_unavailable",
    "CONDITION_NAMES",
    "CONSTANT_NAMES",
    "ChainLevels",
    "certify",
    "evaluate",
    "k02_interval",
    "min_gains_joint",
    "search_constants",
    "sequential_gains",
]
