"""``python -m fjtune worst``: the worst case over the uncertainty set, searched, beside the
Monte-Carlo maximum of the same compute budget.

Maximises ``worst.measure`` (the ultimate bound, the RMS error or the peak torque) over the
box of the ``montecarlo.*`` ranges by projected gradient ascent from the worst draws of a first
batch (:func:`fjtune.worst.worst_case`). Writes ``worst.json`` (the worst plant: every number of
it, its measures from a run with the configured step control and verification, the overrides
that replay it with ``simulate``; the Monte-Carlo maxima; the search's trace and compute) and
``worst_progress.png``.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from pathlib import Path

import jax
import numpy as np

from ..config import Config, problem_from
from ..config.compose import overrides_of
from ..errors import FjtuneError
from ..io import save_figure, write_json
from ..provenance import versions
from ..report.worst_figures import search_progress
from ..sim.params import GAIN_NAMES
from ..study.timing import measured
from ..worst.from_config import replay_overrides, worst_case_of
from ..worst.from_config import validate as validate_search


def validate(cfg: Config) -> None:
    """worst.* and the box (its ranges, the model's validity over it), before anything is written."""
    if cfg.montecarlo.draw is not None:
        raise FjtuneError(
            "montecarlo.draw",
            cfg.montecarlo.draw,
            "replays one draw with the simulate verb; the worst case searches the whole box of the montecarlo.* ranges",
        )
    validate_search(cfg, problem_from(cfg))


def plant_record(params) -> dict:
    """Every number of one member's plant, gains and initial state (lists)."""
    pl = params.plant
    out = {k: np.asarray(getattr(pl, k)).tolist() for k in ("pert_amp", "pert_freq", "pert_phase", "dist_coef", "tau")}
    out["x0"] = np.asarray(params.x0).tolist()
    out["gains"] = dict(zip(GAIN_NAMES, map(float, np.asarray(params.gains))))
    return out


# What a replay of a worst case leaves out of the run's config: its plant is given number by number.
WORST_SKIP = ("worst.", "sweep.", "tune.", "montecarlo.", "hydra", "experiment", "name", "seed")


def _ratio(found: float, reference: float) -> float:
    """found / reference (the worst case over the Monte-Carlo maximum): inf where only the search
    found a failure, 0 where only Monte-Carlo did, nan where both did or nothing is defined."""
    f, r = float(found), float(reference)
    if math.isnan(f) or math.isnan(r) or r == 0 or (math.isinf(f) and math.isinf(r)):
        return float("nan")
    return f / r


def record_of(cfg: Config, wc, timings: dict | None = None) -> dict:
    """worst.json's content."""
    overrides = replay_overrides(cfg, wc.params)
    overrides = overrides_of(cfg, skip=WORST_SKIP, replaced=overrides) + overrides
    mc = {k: {kk: vv for kk, vv in v.items() if kk != "running_max"} for k, v in wc.montecarlo.items()}
    value = wc.metrics[wc.measure] if wc.metrics["status"] == "ok" else float("inf")
    reference = mc.get("budget", mc["first_batch"])
    return {
        "experiment": cfg.name,
        "measure": wc.measure,
        "worst": {
            "measures": wc.metrics,
            "source": wc.source,
            "coordinates": wc.coordinates,
            "numbers": wc.numbers,
            "plant": plant_record(wc.params),
            "replay": {
                "overrides": overrides,
                "command": " ".join(
                    ["python -m fjtune simulate", f"+experiment={cfg.name}", *map(shlex.quote, overrides)]
                ),
            },
        },
        "montecarlo": mc,
        "ratio": _ratio(value, reference["max"]),
        "compute": wc.compute,
        "seconds": wc.seconds,
        "timings": timings or {},
        "ascent": None
        if wc.ascent is None
        else {"iterations": 1 + max((r["iteration"] for r in wc.ascent.trace), default=-1), "trace": wc.ascent.trace},
        "box": {"size": len(wc.coordinates), "names": list(wc.coordinates)},
        "config": dataclasses.asdict(cfg.worst),
        "seed": cfg.seed,
        "devices": jax.device_count(),
        "versions": versions(),
    }


def main(cfg: Config, outdir: Path) -> dict:
    validate(cfg)
    problem = problem_from(cfg)
    timings: dict = {}
    with measured(timings, "total_s", "compile_s"):
        wc = worst_case_of(cfg, problem, progress=cfg.sim.progress)
    record = record_of(cfg, wc, timings)
    write_json(outdir / "worst.json", record)
    spent = sum(wc.compute[k] for k in ("first_batch", "ascent", "final"))
    mc = wc.montecarlo.get("budget")
    save_figure(
        search_progress(
            wc.ascent.trace if wc.ascent else [],
            cfg.worst.first_batch,
            wc.montecarlo["first_batch"]["max"],
            record["worst"]["measures"][wc.measure] if wc.metrics["status"] == "ok" else float("inf"),
            spent,
            None if mc is None else mc["running_max"],
            wc.measure,
            f"{cfg.name}: worst {wc.measure} searched vs Monte-Carlo ({cfg.worst.budget} runs)",
        ),
        outdir / "worst_progress.png",
        dpi=110,
    )
    ref = record["montecarlo"].get("budget", record["montecarlo"]["first_batch"])
    m = wc.metrics
    print(
        f"{cfg.name}: worst {wc.measure} {m[wc.measure]:.5g} ({m['status']}, {wc.source}) against the Monte-Carlo "
        f"maximum {ref['max']:.5g} of {ref['draws']} draws (ratio {record['ratio']:.3g}); compute {spent} of "
        f"{cfg.worst.budget} member runs; {timings['total_s']:.1f} s -> {outdir}"
    )
    return record
