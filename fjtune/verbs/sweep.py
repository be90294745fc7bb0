"""``python -m fjtune sweep``: every sample of a grid x Monte-Carlo sweep, its tables, record and figures.

The samples are computed chunk by chunk by :mod:`fjtune.study.sweep` (resumable from its
store); this writes ``samples.csv`` (every number simulated and drawn, the measures),
``summary.csv`` (per grid point, with Theorem 3.1's columns), ``sweep.json`` (config, versions,
chunks, timings) and the figures into the run directory.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from ..config import Config
from ..errors import FjtuneError
from ..io import check_writable, save_figure, write_json, write_text
from ..report import sweep_figures
from ..sim.metrics import summarize
from ..sim.status import Status
from ..study.grid import Grid
from ..study import sequential
from ..study.statements import plan_of, statements
from ..study.sweep import compute, plan, prepare
from ..study.tables import bands, csv_text, point_rows, sample_ids, sample_rows
from ..study.theory_columns import with_theory
from ..study.timing import measured


def validate(cfg: Config) -> None:
    """The grid and its values, the plan and the stopping rule, and a writable store (before
    any directory exists)."""
    sequential.looks_from(cfg, plan(cfg))
    if cfg.montecarlo.draw is not None:
        raise FjtuneError("montecarlo.draw", cfg.montecarlo.draw,
                          "replays one draw with the simulate verb; a sweep draws sweep.seeds per grid point")
    check_writable(cfg.sweep.store, "sweep.store")


def main(cfg: Config, outdir: Path) -> dict:
    if cfg.sweep.distributed:
        jax.distributed.initialize()  # before any computation; SLURM's variables say who is who
    primary = jax.process_index() == 0  # the one process that writes
    timings: dict = {}
    with measured(timings, "total_s", "compile_s"):
        job = prepare(cfg)
        grid = job.grid
        if primary:
            job.store.describe({"hash": job.hash, "chunk_size": job.chunk_size, "samples": grid.n_samples,
                                "versions": job.versions, "config": dataclasses.asdict(cfg)})
        planned, looks = announce(cfg, grid)
        if looks is None:
            results, computed, reused = compute(cfg, job, timings, primary)
        else:
            results, computed, reused = sequential.compute(cfg, job, looks, timings, primary)
        rows = point_rows(grid, results, cfg.sweep.confidence, cfg.sweep.failure_level, looks.looks if looks else 1)
        if primary:
            with measured(timings, "write_s"):
                per_point = with_theory(cfg, gains_per_point(grid, results), rows)
                write_text(outdir / "samples.csv", csv_text(sample_rows(grid, results)))
                write_text(outdir / "summary.csv", csv_text(per_point))
            if cfg.sweep.figures:
                with measured(timings, "figures_s"):
                    save_figures(grid, results, per_point, outdir, f"{cfg.name}: sweep {cfg.sweep.name}",
                                 cfg.sweep.confidence, cfg.sweep.failure_level)
    timings["engine_run_s"] = timings.get("engine_s", 0.0) - timings.get("engine_compile_s", 0.0)
    record = {
        "experiment": cfg.name, "sweep": cfg.sweep.name, "hash": job.hash, "store": str(job.store.root.resolve()),
        "samples": grid.n_samples, "grid_points": grid.n_points, "seeds": grid.seeds,
        "axes": [{"key": k, "values": v} for k, v in zip(grid.keys, grid.values)],
        "chunks": {"size": job.chunk_size, "count": len(computed) + len(reused), "computed": computed,
                   "reused": reused},
        "devices": jax.device_count(), "backend": jax.default_backend(),
        "jax_cache_dir": jax.config.jax_compilation_cache_dir,
        "summary": summarize(results) | statements(results, cfg.sweep.confidence, cfg.sweep.failure_level),
        "confidence": cfg.sweep.confidence, "failure_level": cfg.sweep.failure_level, "plan": planned,
        "stopping": stopping_record(looks, rows, grid),
        "timings": timings, "versions": job.versions, "config": dataclasses.asdict(cfg),
    }
    if primary:
        write_json(outdir / "sweep.json", record)
    s = record["summary"]
    print(f"{cfg.name}: {grid.n_samples} samples ({grid.n_points} points x {grid.per_point}), "
          f"{len(computed)} chunks computed, {len(reused)} reused; failures {s['failures']}; "
          f"ultimate bound median {s['ultimate_bound_median']:.4g} max {s['ultimate_bound_max']:.4g}; "
          f"{timings['total_s']:.1f} s (engine {timings.get('engine_s', 0.0):.1f} s, of which compile "
          f"{timings.get('engine_compile_s', 0.0):.1f} s) -> {outdir}")
    if record["stopping"]:
        st = record["stopping"]
        print(f"sequential: {st['draws']} of {st['fixed_draws']} draws ({100 * st['fraction']:.0f} %); decisions "
              + ", ".join(f"{k} {v}" for k, v in st["decisions"].items()))
    return record


def announce(cfg: Config, grid: Grid):
    """(the plan's record, the stopping schedule), the plan printed before the run."""
    planned = plan_of(cfg.sweep)
    if planned:
        use = "drawn per point (sweep.use_plan)" if planned["used"] else "set sweep.use_plan=true to draw them"
        print(f"plan: {planned['draws']} draws with no failure certify failure probability <= {planned['eps']:g} "
              f"with confidence {1 - planned['delta']:g}; {use}", flush=True)
    looks = sequential.looks_from(cfg, grid)
    if looks:
        print(f"sequential: up to {grid.seeds} draws per point in {looks.looks} looks of {looks.per_look}, a point "
              f"stops once its failure probability is decided against {looks.level:g} at {looks.confidence:g}",
              flush=True)
    return planned, looks


def gains_per_point(grid: Grid, results: dict) -> np.ndarray:
    """Each grid point's gains (the draws perturb the plant, never the gains)."""
    ids = sample_ids(results)
    first = np.unique(grid.point_of(ids), return_index=True)[1]
    return np.asarray(results["gains"])[first]


def stopping_record(looks, rows: list[dict], grid: Grid) -> dict | None:
    """What sequential stopping saved: draws made against the fixed design's, decisions."""
    if looks is None:
        return None
    draws = sum(r["count"] for r in rows)
    return {"looks": looks.looks, "per_look": looks.per_look, "level": looks.level, "draws": draws,
            "fixed_draws": grid.n_samples, "fraction": draws / grid.n_samples,
            "decisions": {d: sum(r["decision"] == d for r in rows) for d in ("below", "above", "undecided")}}


def save_figures(grid: Grid, results: dict, per_point: list[dict], outdir: Path, title: str,
                 confidence: float = 0.95, level: float = 0.05) -> None:
    """bound_vs_KEY.png per axis, bound_heatmap.png for two axes, histograms.png with Monte-Carlo."""
    ub, status = results["ultimate_bound"], results["status"]
    at = grid.points[grid.point_of(sample_ids(results))]
    for a, key in enumerate(grid.keys):
        x = grid.values[a]
        band = bands(at[:, a], ub, status, confidence)
        fig = sweep_figures.bound_against_axis(band, key, log_x=grid.log[a] or bool(np.all(x > 0)), title=title,
                                               confidence=confidence, level=level)
        save_figure(fig, outdir / f"bound_vs_{key}.png", dpi=110)
    if len(grid.keys) == 2:
        shape = tuple(len(v) for v in grid.values)
        grab = lambda name: np.array([r[name] for r in per_point]).reshape(shape)
        fig = sweep_figures.bound_heatmap(grid.values[1], grid.values[0], grab("ultimate_bound_median"),
                                          grab("failure_rate"), grid.keys[1], grid.keys[0], title,
                                          failure_lo=grab("failure_lo"), failure_hi=grab("failure_hi"),
                                          unresolved=grab("unresolved"), level=level, confidence=confidence)
        save_figure(fig, outdir / "bound_heatmap.png", dpi=110)
    if grid.seeds:
        fig = sweep_figures.measure_histograms({m: results[m] for m in ("ultimate_bound", "rms_error", "peak_torque")},
                                               Status.is_ok(status), title)
        save_figure(fig, outdir / "histograms.png", dpi=110)
