"""What a set of Monte-Carlo samples guarantees: the confidence columns beside each estimate.

A sweep's failure rate, p95 and maximum are estimates from N random plants. Beside each grid
point's estimates (``summary.csv``) and the whole sweep's (``sweep.json``) this puts statements
that hold with the confidence ``sweep.confidence`` whatever the distribution of the plants
(:mod:`.confidence`):

* ``failure_lo``, ``failure_hi``: the exact two-sided Clopper-Pearson interval on the
  probability that a draw fails physically (diverged or non-finite, verified by refinement
  where verification ran), with ``n_resolved`` = count - unresolved draws. Unresolved draws
  (the refinement could not settle their verdict) are left out of both the failures and n: the
  interval is about a draw whose verdict the numerics can settle; their count stands beside it
  (``unresolved``), and ``failure_hi_all`` is the upper end with every unresolved draw counted
  as a failure (the pessimistic reading, equal to ``failure_hi`` when there are none).
* ``<measure>_p95_upper`` for the ultimate bound, the RMS error and the peak torque: the
  order statistic X_(r) that bounds the p95 from above ("p95 <= X with 95 % confidence"),
  ``<measure>_p95_rank`` its rank r among the ok draws (n_ok + 1, with the bound +inf, when
  there are too few draws: fewer than 59 at 95 %). The statement is about the measure of the
  draws that stay bounded (failures are accounted for by the interval above).
* the plan (``sweep.plan=[eps, delta]``, :func:`plan_of`): the draws N that certify
  "failure probability <= eps with confidence 1 - delta" when none fails.
* ``decision``: ``below`` when the failure probability is certified <= ``sweep.failure_level``,
  ``above`` when certified > it, else ``undecided`` (:func:`point_decisions`); with sequential
  stopping this is the decision that stopped the point.

The statements are per point (each at the stated confidence); for all points at once use
:func:`fjtune.study.confidence.bonferroni`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from jaxtyping import Int
from numpy.typing import ArrayLike

from ..config.schema import SweepConfig
from ..errors import FjtuneError
from ..sim.status import Status
from .confidence import (
    Decision,
    _level,
    clopper_pearson,
    decide,
    failure_upper_bound,
    quantile_upper_bound,
    quantile_upper_rank,
    samples_needed,
)

BOUNDED_MEASURES = ("ultimate_bound", "rms_error", "peak_torque")  # the p95 bound of each
P95 = 0.95


def check(sweep: SweepConfig) -> None:
    """``sweep.confidence`` and ``sweep.failure_level`` in (0, 1); one-line FjtuneError."""
    _level(sweep.confidence, "sweep.confidence")
    _level(sweep.failure_level, "sweep.failure_level")


def point_decisions(
    failures: Int[ArrayLike, "*P"],
    unresolved: Int[ArrayLike, "*P"],
    n: Int[ArrayLike, "*P"],
    level: float,
    confidence: float,
    looks: int = 1,
) -> Int[np.ndarray, "*P"]:
    """:class:`Decision` per point from its counts so far (``n`` draws, of them ``failures``
    physical failures and ``unresolved`` unsettled verdicts), by :func:`decide` with the
    Bonferroni correction over ``looks`` planned looks.

    A decision must hold whichever way the unresolved draws would go: BELOW is taken with
    every unresolved draw counted as a failure, ABOVE with every one counted as bounded (n is
    the number of draws made, fixed by the schedule, never by the outcomes)."""
    k, u, m = (np.asarray(a, np.int64) for a in (failures, unresolved, n))
    below = decide(k + u, m, level, confidence, looks) == Decision.BELOW
    above = decide(k, m, level, confidence, looks) == Decision.ABOVE
    return np.where(below, Decision.BELOW, np.where(above, Decision.ABOVE, Decision.UNDECIDED)).astype(np.int8)


def counts_decision(failed: int, unresolved: int, draws: int, level: float, confidence: float) -> dict[str, Any]:
    """One point's counts decided as a record states them: :func:`point_decisions`' decision
    (``decision``, and ``met`` when decided below ``level``) and the failure probability's upper
    bound at ``confidence`` with every unresolved draw counted as a failure (``failure_hi``)."""
    decision = Decision(int(point_decisions(failed, unresolved, draws, level, confidence)))
    return {
        "failure_hi": float(failure_upper_bound(failed + unresolved, draws, confidence)),
        "failure_level": level,
        "confidence": confidence,
        "decision": decision.label,
        "met": decision == Decision.BELOW,
    }


def statements(metrics: dict, confidence: float, level: float, looks: int = 1) -> dict:
    """The confidence columns (module docstring) of one set of samples: ``metrics`` holds each
    sample's ``status`` and the :data:`BOUNDED_MEASURES` (inf where the sample failed)."""
    status = np.asarray(metrics["status"])
    failures = int(Status.is_failure(status).sum())
    unresolved = int((status == Status.UNRESOLVED).sum())
    n = int(status.size) - unresolved
    lo, hi = clopper_pearson(failures, n, confidence)
    lo_all, hi_all = clopper_pearson(failures + unresolved, n + unresolved, confidence)
    out: dict[str, Any] = {
        "n_resolved": n,
        "failure_lo": float(lo),
        "failure_hi": float(hi),
        "failure_hi_all": float(hi_all),
    }
    ok = Status.is_ok(status)
    for name in BOUNDED_MEASURES:
        if name not in metrics:
            continue
        values = np.where(ok, np.asarray(metrics[name], float), np.nan)
        out[f"{name}_p95_upper"] = float(quantile_upper_bound(values, P95, confidence))
        out[f"{name}_p95_rank"] = int(quantile_upper_rank(int(ok.sum()), P95, confidence))
    decision = point_decisions(failures, unresolved, int(status.size), level, confidence, looks)
    out["decision"] = Decision(int(decision)).label
    return out


def not_significant(failure_hi: np.ndarray, level: float) -> np.ndarray:
    """Where "all bounded" is not yet significant: the Clopper-Pearson upper end of the failure
    probability is above ``level`` (the figures mark these points)."""
    return np.asarray(failure_hi, float) > level


def planned_draws(eps: float, delta: float) -> int:
    """ceil(ln delta / ln(1 - eps)): the draws that certify "failure probability <= eps with
    confidence 1 - delta" when none fails (:func:`fjtune.study.confidence.samples_needed`)."""
    return int(samples_needed(eps, delta))


def plan_of(sweep: SweepConfig) -> dict | None:
    """The plan of ``sweep.plan=[eps, delta]`` (None without one): eps, delta and the draws N;
    FjtuneError for a plan that is not two numbers in (0, 1), or ``sweep.use_plan`` without one."""
    if sweep.plan is None:
        if sweep.use_plan:
            raise FjtuneError("sweep.use_plan", True, "needs sweep.plan=[eps,delta] (the plan whose N it draws)")
        return None
    plan = list(sweep.plan)
    if len(plan) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in plan):
        raise FjtuneError("sweep.plan", plan, "must be [eps, delta]: two numbers in (0, 1)")
    eps, delta = float(plan[0]), float(plan[1])
    return {"eps": eps, "delta": delta, "draws": planned_draws(eps, delta), "used": bool(sweep.use_plan)}
