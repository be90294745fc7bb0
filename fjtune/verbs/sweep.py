"""``python -m fjtune sweep``: every sample of a grid x Monte-Carlo sweep, its tables, record and figures.

The samples are computed chunk by chunk by :mod:`fjtune.study.sweep` (resumable from its
store); this writes ``samples.csv`` (every number simulated and drawn, the measures),
``summary.csv`` (per grid point, with Theorem 3.1's columns), ``sweep.json`` (config, versions,
chunks, timings) and the figures into the run directory.

Split over jobs (:mod:`fjtune.study.shards`): ``sweep.shard=i/N`` computes a share of the
chunks into the store and writes only ``sweep.json``; ``sweep.merge=true`` writes the whole
sweep's files from the store. Over processes (``sweep.distributed=true``): every process
computes every chunk's own shards (:mod:`fjtune.sim.shard`), process 0 writes.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from pathlib import Path

import jax
import numpy as np

from ..config import Config, robot_of
from ..config.compose import overrides_of
from ..errors import FjtuneError
from ..io import check_writable, save_figure, write_json, write_text
from ..report import sweep_figures
from ..sim import shard
from ..sim.metrics import summarize
from ..sim.params import GAIN_NAMES
from ..study import sequential
from ..study.grid import Grid
from ..study.shards import chunks_of, missing_error, shard_of
from ..study.statements import plan_of, statements
from ..study.sweep import compute, merged, plan, prepare
from ..study.tables import bands, csv_text, gains_per_point, point_rows, sample_ids, sample_rows
from ..study.theory_columns import with_theory
from ..study.timing import measured
from ..theory import theory_unavailable


def validate(cfg: Config) -> None:
    """The grid and its values, the plan and the stopping rule, a writable store, the split keys
    (before any directory exists); a merge's chunks must all be in the store."""
    looks = sequential.looks_from(cfg, plan(cfg))
    if looks is not None and (cfg.sweep.shard is not None or cfg.sweep.merge):
        key = "sweep.shard" if cfg.sweep.shard is not None else "sweep.merge"
        raise FjtuneError(
            key,
            getattr(cfg.sweep, key.split(".")[1]),
            "cannot split a sequential sweep "
            "(sweep.stop_looks > 0): its next look depends on every point's results so far",
        )
    if cfg.montecarlo.draw is not None:
        raise FjtuneError(
            "montecarlo.draw",
            cfg.montecarlo.draw,
            "replays one draw with the simulate verb; a sweep draws sweep.seeds per grid point",
        )
    check_writable(cfg.sweep.store, "sweep.store")
    s = cfg.sweep
    for key in ("coordinator", "num_processes", "process_id"):
        if getattr(s, key) is not None and not s.distributed:
            raise FjtuneError(f"sweep.{key}", getattr(s, key), "needs sweep.distributed=true")
    if s.num_processes is not None and s.num_processes < 1:
        raise FjtuneError("sweep.num_processes", s.num_processes, "must be >= 1 (or null: detected)")
    if s.process_id is not None and not (0 <= s.process_id < (s.num_processes or s.process_id + 1)):
        raise FjtuneError("sweep.process_id", s.process_id, f"must be in [0, sweep.num_processes={s.num_processes})")
    part = shard_of(cfg)
    if part is not None or s.merge:  # not distributed: JAX may start here
        job = prepare(cfg)
        n = len(job.ranges)
        chunks_of(n, part)
        missing = [k for k in range(n) if s.merge and not job.store.path(k).exists()]
        if missing:
            raise missing_error(missing, n, job.store.root)


def main(cfg: Config, outdir: Path) -> dict:
    s = cfg.sweep
    if s.distributed:  # before any computation; SLURM's variables or the sweep.* keys say who is who
        shard.initialize(s.coordinator, s.num_processes, s.process_id)
    primary = jax.process_index() == 0  # the one process that writes
    part = shard_of(cfg)
    timings: dict = {}
    with measured(timings, "total_s", "compile_s"):
        job = prepare(cfg)
        if not shard.same_everywhere(bytes.fromhex(job.hash)):
            raise FjtuneError(
                "sweep.distributed",
                True,
                "the processes run different configs (their hashes differ): start every process with the same command",
            )
        grid = job.grid
        if primary:
            job.store.describe(
                {
                    "hash": job.hash,
                    "chunk_size": job.chunk_size,
                    "samples": grid.n_samples,
                    "versions": job.versions,
                    "config": dataclasses.asdict(cfg),
                }
            )
        planned, looks = announce(cfg, grid)
        replaced: list[int] = []
        computed: list[int]
        if s.merge:
            results, computed, reused = merged(job), [], list(range(len(job.ranges)))
        elif looks is None:
            results, computed, reused = compute(cfg, job, timings, primary, part, replaced)
        else:
            results, computed, reused = sequential.compute(cfg, job, looks, timings, primary)
        rows = (
            None
            if part is not None
            else point_rows(grid, results, s.confidence, s.failure_level, looks.looks if looks else 1)
        )
        if primary and part is None:  # a shard's samples are a part: its tables come from the merge
            with measured(timings, "write_s"):
                assert rows is not None
                per_point = with_theory(cfg, gains_per_point(grid, results), rows)
                write_text(outdir / "samples.csv", csv_text(with_replay(cfg, grid, sample_rows(grid, results))))
                write_text(outdir / "summary.csv", csv_text(per_point))
            if s.figures:
                with measured(timings, "figures_s"):
                    save_figures(
                        grid, results, per_point, outdir, f"{cfg.name}: sweep {s.name}", s.confidence, s.failure_level
                    )
    timings["engine_run_s"] = timings.get("engine_s", 0.0) - timings.get("engine_compile_s", 0.0)
    record = {
        "experiment": cfg.name,
        "sweep": s.name,
        "hash": job.hash,
        "store": str(job.store.root.resolve()),
        "samples": grid.n_samples,
        "grid_points": grid.n_points,
        "seeds": grid.seeds,
        "axes": [{"key": k, "values": v} for k, v in zip(grid.keys, grid.values)],
        "chunks": {
            "size": job.chunk_size,
            "count": len(job.ranges) if looks is None else len(computed) + len(reused),
            "computed": computed,
            "reused": reused,
            "replaced": replaced,
        },
        "shard": s.shard,
        "merge": s.merge,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "backend": jax.default_backend(),
        "jax_cache_dir": jax.config.jax_compilation_cache_dir,  # type: ignore[attr-defined]  # a config option
        "summary": summarize(results) | statements(results, s.confidence, s.failure_level),
        "theory_columns": theory_unavailable(robot_of(cfg)) or "certified, min_ratio, mu in summary.csv",
        "confidence": s.confidence,
        "failure_level": s.failure_level,
        "plan": planned,
        "stopping": stopping_record(looks, rows, grid),  # type: ignore[arg-type]  # rows is None only without looks
        "timings": timings,
        "versions": job.versions,
        "config": dataclasses.asdict(cfg),
    }
    if primary:
        write_json(outdir / "sweep.json", record)
        print(_line(cfg, record, timings, outdir))
        if record["stopping"]:
            st = record["stopping"]
            print(
                f"sequential: {st['draws']} of {st['fixed_draws']} draws ({100 * st['fraction']:.0f} %); "
                "decisions " + ", ".join(f"{k} {v}" for k, v in st["decisions"].items())
            )
    return record


def _line(cfg: Config, record: dict, timings: dict, outdir: Path) -> str:
    """What the verb prints: the samples, the chunks, the failures, the bound, the time."""
    c, sm = record["chunks"], record["summary"]
    what = (
        f"shard {record['shard']}: {sm['count']} of {record['samples']} samples"
        if record["shard"]
        else f"{record['samples']} samples ({record['grid_points']} points x {max(record['seeds'], 1)})"
    )
    chunks = f"{len(c['computed'])} chunks computed, {len(c['reused'])} {'merged' if record['merge'] else 'reused'}"
    if c["replaced"]:
        chunks += f" ({len(c['replaced'])} unreadable in the store, recomputed)"
    engine, compiled = timings.get("engine_s", 0.0), timings.get("engine_compile_s", 0.0)
    change = sm.get("bound_change_max", float("nan"))
    refined = f"{change:.2g}" if math.isfinite(change) else "none re-run"
    numerics = (
        f"failures {sm['failures']} (verified), unresolved {sm.get('unresolved', 0)}, re-run "
        f"{sm.get('verified', 0)}, largest bound change under refinement {refined}"
    )
    return (
        f"{cfg.name}: {what}, {chunks}; {numerics}; ultimate bound median "
        f"{sm['ultimate_bound_median']:.4g} max {sm['ultimate_bound_max']:.4g}; {timings['total_s']:.1f} s "
        f"(engine {engine:.1f} s, of which compile {compiled:.1f} s) -> {outdir}"
    )


# What a sample's replay leaves out of the sweep's overrides: the sweep's own keys, the experiment
# (given first), the run's directories.
REPLAY_SKIP = ("sweep", "hydra", "experiment", "name")


def with_replay(cfg: Config, grid: Grid, rows: list[dict]) -> list[dict]:
    """samples.csv's rows, each with ``replay``: the simulate command that repeats the sample,
    every override of the sweep included (``sim.t_end=5``, ``seed=3``, ``montecarlo.*``), its
    gains and delays as simulated (so that an axis over gains.scale, or a gain given to the
    sweep, needs no arithmetic), its other axes' values and its draw."""
    axes = [k for k in grid.keys if not k.startswith("gains.") and k not in ("plant.tau1", "plant.tau2")]
    own = [*(f"gains.{g}" for g in GAIN_NAMES), "gains.scale", "plant.tau1", "plant.tau2", *axes]
    base = overrides_of(cfg, skip=REPLAY_SKIP, replaced=[f"{k}=" for k in own])
    for r in rows:
        mine = [
            *(f"gains.{g}={r[g]!r}" for g in GAIN_NAMES),
            "gains.scale=1.0",
            f"plant.tau1={r['tau1']!r}",
            f"plant.tau2={r['tau2']!r}",
            *(f"{k}={r[k]!r}" for k in axes),
        ]
        if grid.seeds:
            mine.append(f"montecarlo.draw={r['seed']}")
        r["replay"] = shlex.join(["python", "-m", "fjtune", "simulate", f"+experiment={cfg.name}", *base, *mine])
    return rows


def announce(cfg: Config, grid: Grid):
    """(the plan's record, the stopping schedule), the plan printed before the run."""
    planned = plan_of(cfg.sweep)
    if planned:
        use = "drawn per point (sweep.use_plan)" if planned["used"] else "set sweep.use_plan=true to draw them"
        print(
            f"plan: {planned['draws']} draws with no failure certify failure probability <= {planned['eps']:g} "
            f"with confidence {1 - planned['delta']:g}; {use}",
            flush=True,
        )
    looks = sequential.looks_from(cfg, grid)
    if looks:
        print(
            f"sequential: up to {grid.seeds} draws per point in {looks.looks} looks of {looks.per_look}, a point "
            f"stops once its failure probability is decided against {looks.level:g} at {looks.confidence:g}",
            flush=True,
        )
    return planned, looks


def stopping_record(looks, rows: list[dict], grid: Grid) -> dict | None:
    """What sequential stopping saved: draws made against the fixed design's, decisions."""
    if looks is None:
        return None
    draws = sum(r["count"] for r in rows)
    return {
        "looks": looks.looks,
        "per_look": looks.per_look,
        "level": looks.level,
        "draws": draws,
        "fixed_draws": grid.n_samples,
        "fraction": draws / grid.n_samples,
        "decisions": {d: sum(r["decision"] == d for r in rows) for d in ("below", "above", "undecided")},
    }


def save_figures(
    grid: Grid,
    results: dict,
    per_point: list[dict],
    outdir: Path,
    title: str,
    confidence: float = 0.95,
    level: float = 0.05,
) -> None:
    """bound_vs_KEY.png per axis, bound_heatmap.png for two axes, histograms.png with Monte-Carlo."""
    ub, status = results["ultimate_bound"], results["status"]
    at = grid.points[grid.point_of(sample_ids(results))]
    for a, key in enumerate(grid.keys):
        x = grid.values[a]
        band = bands(at[:, a], ub, status, confidence)
        fig = sweep_figures.bound_against_axis(
            band, key, log_x=grid.log[a] or bool(np.all(x > 0)), title=title, confidence=confidence, level=level
        )
        save_figure(fig, outdir / f"bound_vs_{key}.png", dpi=110)
    if len(grid.keys) == 2:
        shape = tuple(len(v) for v in grid.values)
        grab = lambda name: np.array([r[name] for r in per_point]).reshape(shape)
        fig = sweep_figures.bound_heatmap(
            grid.values[1],
            grid.values[0],
            grab("ultimate_bound_median"),
            grab("failure_rate"),
            grid.keys[1],
            grid.keys[0],
            title,
            failure_lo=grab("failure_lo"),
            failure_hi=grab("failure_hi"),
            unresolved=grab("unresolved"),
            level=level,
            confidence=confidence,
        )
        save_figure(fig, outdir / "bound_heatmap.png", dpi=110)
    if grid.seeds:
        fig = sweep_figures.sample_histograms(results, title)
        save_figure(fig, outdir / "histograms.png", dpi=110)
