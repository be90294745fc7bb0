"""Theorem 3.1 beside a sweep's measurements: ``certified``, ``min_ratio`` and ``mu`` per gain vector.

The theorem's gain-free bounds are computed once from the config (:func:`bounds_from_config`),
then :func:`fjtune.theory.certify` runs vectorised over the grid's gain vectors with the
configured free constants (``check.constants``) and delta mode (``check.delta_mode``).

The bounds are those of the configured plant (its delays, or ``check.tau_bar``, and its
uncertainty scales): axes that change the plant and the Monte-Carlo draws are not reflected,
only the gains are. A robot whose spec gives no ``h_bounds`` gets the columns empty (NaN; the
sweep's record says why: :data:`fjtune.theory.NOT_EVALUABLE`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..config import Config, robot_of
from ..theory import Bounds, bounds_from_config, certify, theory_unavailable
from ..theory.certificate import constants_of

THEORY_COLUMNS = ("certified", "min_ratio", "mu")


def theory_columns(cfg: Config, gains: Float[np.ndarray, "P 6"], bounds: Bounds | None = None) -> dict[str, np.ndarray]:
    """``certified`` (bool), ``min_ratio`` and ``mu`` (NaN where not certified), each (P,); all
    three NaN when the theorem cannot be evaluated on the robot.

    ``bounds``: :func:`bounds_from_config` of ``cfg``, when the caller already has it (computing
    it is most of the cost, and it does not depend on the gains or the delta mode).
    """
    if bounds is None and theory_unavailable(robot_of(cfg)) is None:
        bounds = bounds_from_config(cfg)
    if bounds is None or bounds.hb is None:  # skipped: the bounds cost most of a small sweep
        return {k: np.full(len(gains), np.nan) for k in THEORY_COLUMNS}
    out = certify(
        bounds,
        jnp.asarray(gains, float),
        constants_of(cfg),
        delta_mode=cfg.check.delta_mode,
        verbatim=cfg.check.verbatim,
    )
    return {k: np.asarray(out[k]) for k in THEORY_COLUMNS}


def with_theory(cfg: Config, gains: Float[np.ndarray, "P 6"], rows: list[dict]) -> list[dict]:
    """Per-point summary rows with the three theory columns appended (``gains`` row-aligned;
    empty cells where the theorem cannot be evaluated on the robot)."""
    cols = theory_columns(cfg, gains)
    if np.isnan(np.asarray(cols["certified"], float)).all():
        return [r | dict.fromkeys(THEORY_COLUMNS) for r in rows]
    return [
        r
        | {
            "certified": bool(cols["certified"][p]),
            "min_ratio": float(cols["min_ratio"][p]),
            "mu": float(cols["mu"][p]),
        }
        for p, r in enumerate(rows)
    ]
