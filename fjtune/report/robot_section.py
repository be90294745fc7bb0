"""The report's section per shipped robot beyond the paper's: at the gains its experiment records
(tuned for it), the paper's panels, a Monte-Carlo histogram with the failure rate's confidence
interval, the measured bound along a common gain scale beside the closed loop's spectral
abscissa at each factor, and what ``check`` says (Theorem 3.1's verdict, the linearisation).

The robots' own experiments, the same sweeps as the examples' (:func:`.studies.sweep`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import gains_of, load_config, problem_from
from ..io import save_figure, write_text
from ..sim.params import GAIN_NAMES, with_each_gains
from ..sim.status import Status
from ..study.tables import bands, csv_text, point_rows
from ..theory.certificate import certificate
from ..theory.linear import linearise
from . import sweep_figures, theory_figures
from .panels import paper_panels
from .studies import Sizes, case_runs, sweep

# The shipped robots the report covers, by experiment; the 7-joint arm is left out, for the reason
# the README gives (LEFT_OUT).
ROBOTS = ("quanser_flexible_joint", "planar_3link")
LEFT_OUT = {
    "panda": "its 7-joint closed loop compiles for about 150 s per program (each step size of a "
    "sweep is one) and its gains are the paper's, not tuned for it; `simulate`, `check` and "
    "`sweep` run on it as on any robot (docs/robots.md)",
}
CONFIDENCE = 0.95  # the histogram's failure-rate interval


def robot_studies(name: str, sizes: Sizes, overrides: tuple[str, ...], store: Path, tally: dict) -> dict:
    """One robot's runs: its panels' trajectory, the gain-scale and Monte-Carlo sweeps, its check
    and the linearised closed loop at each gain factor."""
    lo, hi, points = sizes.robot_scale
    factors = np.geomspace(lo, hi, points)
    cfg = load_config(name, *overrides)
    problem = problem_from(cfg)
    raw = np.array([float(getattr(cfg.gains, g)) for g in GAIN_NAMES])  # what gains.scale multiplies
    members = with_each_gains(problem.batch(1), [*(raw * float(s) for s in factors), gains_of(cfg)])
    lin = linearise(problem.robot, members, controller=problem.controller, settings=problem.settings)
    check = certificate(cfg)
    check["linearisation"] = lin.member(points)  # as check.json has it
    return {
        "run": case_runs((name,), overrides)[name],
        "scale": sweep(
            name,
            "report_robot_scale",
            {"gains.scale": factors},
            sizes.robot_scale_seeds,
            sizes,
            overrides,
            store,
            tally,
        ),
        "montecarlo": sweep(name, "report_robot_montecarlo", {}, sizes.robot_seeds, sizes, overrides, store, tally),
        "check": check,
        "abscissa": np.asarray(lin.abscissa[:points], float),
        "gains": {k: float(v) for k, v in zip(GAIN_NAMES, np.asarray(problem.params.gains))},
        "source": problem.robot.source,
        "n": problem.robot.n,
    }


def robot_report(name: str, studies: dict, figdir: Path, tabdir: Path, dpi: int) -> dict[str, Any]:
    """The robot's figures and table; returns the numbers the README states."""
    controller, tr, measures = studies["run"]
    save_figure(
        paper_panels(tr["t"], tr, f"{name}: {controller} controller at its gains"),
        figdir / f"robot_{name}_panels.png",
        dpi=dpi,
    )
    title = lambda what: f"{name}: {what}"

    cfg, grid, results = studies["scale"]
    band = bands(grid.sample_points[:, 0], results["ultimate_bound"], results["status"], CONFIDENCE)
    fig = theory_figures.bound_and_theory(
        band,
        {},  # the shipped robots give no A6 functions: Theorem 3.1 is not evaluable on them
        "gains.scale",
        title(f"ultimate bound vs gains.scale ({grid.per_point} plants per point)"),
        confidence=CONFIDENCE,
        abscissa=studies["abscissa"],
    )
    save_figure(fig, figdir / f"robot_{name}_bound_vs_scale.png", dpi=dpi)
    write_text(
        tabdir / f"robot_{name}_scale.csv",
        csv_text([r | {"spectral_abscissa": float(a)} for r, a in zip(point_rows(grid, results), studies["abscissa"])]),
    )

    cfg, grid, results = studies["montecarlo"]
    good = Status.is_ok(results["status"])
    mc = bands(np.zeros(grid.n_samples), results["ultimate_bound"], results["status"], CONFIDENCE)  # one point
    failed, resolved = int(mc["failures"][0]), int(mc["count"][0] - mc["unresolved"][0])
    lo, hi = float(mc["failure_lo"][0]), float(mc["failure_hi"][0])
    statement = (
        f"failure probability {lo:.2g} to {hi:.2g} ({CONFIDENCE:.0%} Clopper-Pearson: {failed} of {resolved} failed)"
    )
    fig = sweep_figures.sample_histograms(results, title(f"{grid.n_samples} random plants at its gains\n{statement}"))
    save_figure(fig, figdir / f"robot_{name}_histograms.png", dpi=dpi)
    ub = results["ultimate_bound"][good]
    check = studies["check"]
    return {
        "source": studies["source"],
        "n": studies["n"],
        "gains": studies["gains"],
        "status": measures["status"],
        "ultimate_bound": measures["ultimate_bound"],
        "scale": {
            "x": band["x"],
            "median": band["median"],
            "failures": band["failures"],
            "count": band["count"],
            "unresolved": band["unresolved"],
            "abscissa": studies["abscissa"],
        },
        "montecarlo": {
            "samples": grid.n_samples,
            "failed": failed,
            "unresolved": int(mc["unresolved"][0]),
            "failure_lo": lo,
            "failure_hi": hi,
            "confidence": CONFIDENCE,
            "ub_median": float(np.median(ub)) if ub.size else None,
            "ub_p95": float(np.percentile(ub, 95)) if ub.size else None,
        },
        "theorem31": check["theorem31"]
        if check.get("certified") is None
        else ("certified" if check["certified"] else "not certified"),
        "linearisation": check["linearisation"],
    }
