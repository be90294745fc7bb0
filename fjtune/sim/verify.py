"""Verdicts verified by refinement: a verdict is a claim about the controller, never about the
integrator.

Every member that failed (diverged or non-finite), every member whose step margin is thin, and
a random sample of the rest are re-run at the step divided by ``refine_factor``, then again if
the two runs disagree, up to ``refine_levels`` times. Two consecutive steps agree when

- both are ok and their ultimate bounds differ by at most ``rtol`` (relative), or
- both failed and both steps were inside RK4's stability region (margin >= 1): a "diverged"
  is reported only when it diverges at two steps that the integrator is stable at.

The member then takes the verdict and the numbers of the finer of the two, and records that
step (``dt``). A member no pair of steps agrees on is ``unresolved``. The sample is drawn per
member from a hash of its parameters, so it does not depend on the batch's order or chunking;
the largest relative change of the ultimate bound seen among the re-run members
(``bound_change``) is the study's error bar on its numerics.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import jax
import numpy as np

from .params import SimParams, batch_size
from .status import Status


def sample_mask(params: SimParams, fraction: float) -> np.ndarray:
    """True for about ``fraction`` of the members, chosen by a hash of each member's numbers."""
    B = batch_size(params)
    if fraction <= 0:
        return np.zeros(B, bool)
    if fraction >= 1:
        return np.ones(B, bool)
    rows = np.concatenate([np.asarray(a, np.float64).reshape(B, -1) for a in jax.tree.leaves(params)], axis=1)
    u = np.array(
        [int.from_bytes(hashlib.blake2b(r.tobytes(), digest_size=8).digest(), "little") / 2.0**64 for r in rows]
    )
    return u < fraction


def agree(coarse: dict, fine: dict, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """(do the two runs agree, relative change of the ultimate bound where both are ok)."""
    ok_a, ok_b = Status.is_ok(coarse["status"]), Status.is_ok(fine["status"])
    with np.errstate(divide="ignore", invalid="ignore"):
        change = np.where(
            ok_a & ok_b,
            np.abs(coarse["ultimate_bound"] - fine["ultimate_bound"]) / np.abs(fine["ultimate_bound"]),
            np.nan,
        )
    both_ok = ok_a & ok_b & (change <= rtol)
    inside = (coarse["step_margin"] >= 1) & (fine["step_margin"] >= 1)
    both_failed = Status.is_failure(coarse["status"]) & Status.is_failure(fine["status"]) & inside
    return both_ok | both_failed, change


def refine(run: Callable[[np.ndarray, np.ndarray], dict], params: SimParams, metrics: dict, control) -> dict:
    """``metrics`` with the verdicts of the members that need it checked by refinement.

    ``run(indices, dts)`` simulates the members ``indices`` of ``params`` at steps ``dts`` and
    returns their metrics; ``control``: a :class:`~fjtune.sim.simulate.StepControl`.
    """
    out = {k: np.array(v, copy=True) for k, v in metrics.items()}
    B = len(out["status"])
    out["verified"] = np.zeros(B, bool)
    out["bound_change"] = np.full(B, np.nan)
    need = (
        Status.is_failure(out["status"])
        | (out["step_margin"] < control.thin_margin)
        | sample_mask(params, control.sample_fraction)
    )
    pending = np.flatnonzero(need)
    coarse = {k: v[pending] for k, v in out.items()}
    for _ in range(control.refine_levels):
        if not len(pending):
            break
        fine = run(pending, coarse["dt"] / control.refine_factor)
        same, change = agree(coarse, fine, control.rtol)
        for k, v in fine.items():
            out[k][pending] = v
        out["verified"][pending] = True
        out["bound_change"][pending] = np.where(np.isfinite(change), change, out["bound_change"][pending])
        pending, coarse = pending[~same], {k: v[~same] for k, v in fine.items()}
    out["status"][pending] = Status.UNRESOLVED
    return out
