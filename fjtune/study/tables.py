"""The sweep's tables: one row per sample, one per grid point, and per-axis bands for figures.

Statistics are over the members that finished (status ok); failures are counted beside them,
never averaged in (their measures are inf). Beside every estimate stands what it guarantees at
``sweep.confidence`` (:mod:`.statements`).
"""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np
from jaxtyping import Float, Int

from ..sim.metrics import METRIC_NAMES, summarize
from ..sim.montecarlo import DRAWN
from ..sim.params import GAIN_NAMES
from ..sim.status import Status
from .confidence import clopper_pearson
from .grid import Grid
from .statements import statements


def csv_text(rows: list[dict]) -> str:
    """CSV with every row's keys as header (in order of first appearance; a row without a key
    leaves its cell empty); floats in full precision (repr round-trips)."""
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=list(dict.fromkeys(k for r in rows for k in r)), restval="", lineterminator="\n")
    w.writeheader()
    w.writerows({k: repr(v) if isinstance(v, float) else v for k, v in r.items()} for r in rows)
    return out.getvalue()


DRAWN_COLUMNS = (*DRAWN, "init_offset")
NUMERICS = (
    "saturated_fraction",
    "peak_state",
    "dt",
    "step_margin",
    "verified",
    "bound_change",
    "ambiguous_start",
)  # (N, k) results, one column NAME_j each with Monte-Carlo on
FLAGS = ("verified", "ambiguous_start")  # the numerics that are yes or no (true/false in the tables)


def sample_rows(grid: Grid, results: dict) -> list[dict]:
    """samples.csv: the gains and delays simulated, the other swept values, the draw (``seed``:
    replay it with ``simulate montecarlo.draw=SEED``) and, with Monte-Carlo on, every number it
    drew (``pert_amp_3``: the amplitude of theta's 4th perturbation simulated, ...), the measures.

    ``results``: per-sample ``gains`` (N, 6), ``tau`` (N, 2), the :data:`DRAWN_COLUMNS` arrays
    of :func:`fjtune.sim.montecarlo.drawn_numbers` (N, k) and the engine's metrics.
    """
    ids = sample_ids(results)
    at = grid.points[grid.point_of(ids)]
    others = [
        (a, k) for a, k in enumerate(grid.keys) if not k.startswith("gains.k") and k not in ("plant.tau1", "plant.tau2")
    ]
    seeds = grid.seed_of(ids)
    drawn = [
        (f"{name}_{j}", results[name][:, j])
        for name in DRAWN_COLUMNS
        if grid.seeds
        for j in range(results[name].shape[1])
    ]
    labels = Status.labels(results["status"])
    numerics = [(k, bool if k in FLAGS else float) for k in NUMERICS if k in results]
    rows = []
    for i, sample in enumerate(ids):
        r: dict[str, Any] = {"sample": int(sample), "point": int(grid.point_of(sample))}
        r |= {g: float(results["gains"][i, j]) for j, g in enumerate(GAIN_NAMES)}
        r |= {"tau1": float(results["tau"][i, 0]), "tau2": float(results["tau"][i, 1])}
        r |= {k: float(at[i, a]) for a, k in others}
        r["seed"] = int(seeds[i])
        r |= {column: float(v[i]) for column, v in drawn}
        r |= {m: float(results[m][i]) for m in METRIC_NAMES}
        r["status"] = labels[i]
        r["t_final"] = float(results["t_final"][i])  # when a failed run stopped
        # the numerics behind the verdict: the step that decided it, its margin inside RK4's
        # stability region (< 1: outside), whether it was re-run, the bound's change under refinement
        r |= {k: kind(results[k][i]) for k, kind in numerics}
        rows.append(r)
    return rows


def sample_ids(results: dict) -> Int[np.ndarray, " N"]:
    """The sweep's sample id of each row of ``results``: all of them in order, or the subset a
    sequential sweep computed (its ``sample`` array)."""
    return np.asarray(results["sample"]) if "sample" in results else np.arange(len(results["status"]))


def gains_per_point(grid: Grid, results: dict) -> np.ndarray:
    """Each grid point's gains, from its first sample computed (the draws perturb the plant,
    never the gains; a sequential sweep computes every point's first look)."""
    first = np.unique(grid.point_of(sample_ids(results)), return_index=True)[1]
    return np.asarray(results["gains"])[first]


def point_rows(grid: Grid, results: dict, confidence: float = 0.95, level: float = 0.05, looks: int = 1) -> list[dict]:
    """summary.csv: each grid point's axis values, :func:`summarize` of its samples (``count``:
    the draws it used) and the confidence statements beside them (:func:`statements`: the
    Clopper-Pearson interval on the failure probability, the p95 upper bounds, the decision
    against ``level``, Bonferroni-corrected over ``looks`` planned looks)."""
    points = grid.points
    keys = [m for m in (*METRIC_NAMES, "status", *NUMERICS) if m in results]
    of = grid.point_of(sample_ids(results))
    rows = []
    for p in range(grid.n_points):
        mine = {m: results[m][of == p] for m in keys}
        rows.append(
            {
                "point": p,
                **{k: float(points[p, a]) for a, k in enumerate(grid.keys)},
                **summarize(mine),
                **statements(mine, confidence, level, looks),
            }
        )
    return rows


def bands(
    values: Float[np.ndarray, " N"],
    measure: Float[np.ndarray, " N"],
    status: Int[np.ndarray, " N"],
    confidence: float = 0.95,
) -> dict[str, np.ndarray]:
    """Per distinct value of one axis (pooling the other axes and the draws): median, p5, p95
    and max of ``measure`` over the ok samples, the counts of physical failures (diverged or
    non-finite, verified where verification ran), of unresolved samples and of all samples,
    and the Clopper-Pearson interval (``failure_lo``, ``failure_hi``) on the failure
    probability at ``confidence``, over the resolved samples (as :func:`statements`)."""
    xs = np.unique(values)
    out = {k: np.full(len(xs), np.nan) for k in ("median", "p5", "p95", "max")}
    out |= {
        "x": xs,
        "failures": np.zeros(len(xs), int),
        "unresolved": np.zeros(len(xs), int),
        "count": np.zeros(len(xs), int),
    }
    for j, x in enumerate(xs):
        here = values == x
        ok = measure[here & Status.is_ok(status)]
        out["count"][j] = here.sum()
        out["failures"][j] = (here & Status.is_failure(status)).sum()
        out["unresolved"][j] = (here & (status == Status.UNRESOLVED)).sum()
        if ok.size:
            out["median"][j], out["max"][j] = np.median(ok), ok.max()
            out["p5"][j], out["p95"][j] = np.percentile(ok, [5, 95])
    out["failure_lo"], out["failure_hi"] = (
        np.asarray(a, float) for a in clopper_pearson(out["failures"], out["count"] - out["unresolved"], confidence)
    )
    return out
