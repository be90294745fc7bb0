"""``python -m fjtune sweep``: every sample of a grid x Monte-Carlo sweep, chunk by chunk.

Samples run as batched :func:`fjtune.sim.simulate.simulate` calls, one per chunk; each finished
chunk is stored at once under the config's hash (:mod:`.store`), so an interrupted sweep rerun
with the same config computes only what is missing. The run directory gets ``samples.csv``,
``summary.csv``, ``sweep.json`` (config, versions, timings) and the figures.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import platform
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..cli import _check_writable
from ..config import Config, build
from ..config import validate as validate_config
from ..errors import FjtuneError
from ..io import save_figure, write_json, write_text
from ..model.robots import Robot
from ..report import sweep_figures
from ..sim import shard
from ..sim.metrics import METRIC_NAMES, OK, summarize
from ..sim.problem import SimParams, SimSettings
from ..sim.simulate import chunk_size_for, simulate
from .axes import with_value
from .grid import Grid, grid_from
from .samples import sample_params, tau_bound
from .store import ChunkStore, chunk_ranges, config_hash
from .tables import bands, csv_text, point_rows, sample_rows
from .theory_columns import with_theory
from .timing import measured

RESULT_NAMES = (*METRIC_NAMES, "status", "t_final")


# ---- checks before anything runs ------------------------------------------------------------


def plan(cfg: Config) -> Grid:
    """The sweep's grid, with every axis value range-checked as the config key it sets."""
    grid = grid_from(cfg.sweep)
    for i, (key, values) in enumerate(zip(grid.keys, grid.values)):
        for v in values:
            try:
                validate_config(with_value(cfg, key, float(v)))
            except FjtuneError as e:
                raise FjtuneError(f"sweep.axes[{i}]", f"{key}={v:g}", str(e)) from None
    if grid.seeds:
        for key, drawn in (("plant.tau1", cfg.montecarlo.tau1), ("plant.tau2", cfg.montecarlo.tau2)):
            if drawn is not None and key in grid.keys:
                raise FjtuneError(f"sweep.axes[{grid.keys.index(key)}].key", key,
                                  f"conflicts with montecarlo.{key.split('.')[1]}={drawn} (each draw would "
                                  f"replace the axis value): sweep one or draw it")
    longest = tau_bound(cfg, grid)
    if cfg.sim.tau_max is not None and cfg.sim.tau_max < longest:
        raise FjtuneError("sim.tau_max", cfg.sim.tau_max, f"must be >= every delay of the sweep ({longest})")
    return grid


def validate(cfg: Config) -> None:
    """Called by the CLI for every job before any directory exists."""
    plan(cfg)
    try:  # the CLI's own check of hydra.run.dir, applied to the store
        _check_writable(Path(cfg.sweep.store))
    except FjtuneError as e:
        raise FjtuneError("sweep.store", cfg.sweep.store, e.allowed) from None


# ---- the run ----------------------------------------------------------------------------------


def versions() -> dict:
    """The code that computed the numbers (part of the store's hash)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"fjtune": importlib.metadata.version("fjtune"), "commit": commit, "jax": jax.__version__,
            "jaxlib": importlib.metadata.version("jaxlib"), "numpy": np.__version__,
            "python": platform.python_version()}


def chunk_size(cfg: Config, robot: Robot, settings: SimSettings, n_samples: int) -> int:
    """sim.chunk_size if given, else the memory budget's, evened out over the chunks it takes."""
    if cfg.sim.chunk_size is not None:
        return shard.round_to_devices(cfg.sim.chunk_size)
    cap = chunk_size_for(robot, settings, False, cfg.sim.memory_budget_mb)
    return shard.round_to_devices(math.ceil(n_samples / math.ceil(n_samples / cap)))


@dataclasses.dataclass(frozen=True)
class Prepared:
    """What is fixed before the first chunk."""

    grid: Grid
    robot: Robot
    controller: str
    base: SimParams  # the experiment's member
    settings: SimSettings
    chunk_size: int
    hash: str
    store: ChunkStore
    versions: dict


def prepare(cfg: Config) -> Prepared:
    grid = plan(cfg)
    robot, controller, base, settings = build(cfg)
    if cfg.sim.tau_max is None:  # the buffer must hold the sweep's longest delay
        settings = dataclasses.replace(settings, tau_max=tau_bound(cfg, grid))
    size = chunk_size(cfg, robot, settings, grid.n_samples)
    vers = versions()
    key = config_hash(cfg, size, vers)
    return Prepared(grid, robot, controller, base, settings, size, key, ChunkStore(Path(cfg.sweep.store) / key), vers)


def compute_chunk(cfg: Config, job: Prepared, r: range, timings: dict) -> dict:
    """Samples ``r``: the gains and delays simulated and the engine's measures."""
    # The short last chunk is filled with samples from the start (not copies of one): every chunk
    # has one shape and, with Monte-Carlo, as many time signatures, so one program serves all.
    ids = np.arange(r.start, r.start + job.chunk_size) % job.grid.n_samples
    with measured(timings, "draw_s"):
        params = sample_params(job.base, job.grid, cfg.montecarlo, cfg.seed, ids)
    with measured(timings, "engine_s", "engine_compile_s"):
        res = simulate(job.robot, params, controller=job.controller, settings=job.settings,
                       chunk_size=job.chunk_size, dtype=jnp.dtype(cfg.sim.precision))
    got = {"gains": np.asarray(params.gains), "tau": np.asarray(params.plant.tau),
           **{m: res.metrics[m] for m in RESULT_NAMES}}
    return {name: a[: len(r)] for name, a in got.items()}


def compute(cfg: Config, job: Prepared, timings: dict, primary: bool) -> tuple[dict, list[int], list[int]]:
    """(every sample's results, chunks computed, chunks reused from the store)."""
    ranges = chunk_ranges(job.grid.n_samples, job.chunk_size)
    chunks = enumerate(ranges)
    if cfg.sim.progress:
        from tqdm.auto import tqdm

        chunks = tqdm(chunks, total=len(ranges), unit="chunk", desc=f"sweep {job.grid.n_samples} samples")
    done, computed, reused = [], [], []
    for k, r in chunks:
        got = None if cfg.sweep.fresh else job.store.load(k, len(r))
        if got is None:
            got = compute_chunk(cfg, job, r, timings)
            if primary:
                job.store.save(k, got)
            computed.append(k)
        else:
            reused.append(k)
        done.append(got)
    return {name: np.concatenate([d[name] for d in done]) for name in done[0]}, computed, reused


def run(cfg: Config, outdir: Path) -> dict:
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
        results, computed, reused = compute(cfg, job, timings, primary)
        if primary:
            with measured(timings, "write_s"):
                per_point = with_theory(cfg, grid.per_point_value(results["gains"]), point_rows(grid, results))
                write_text(outdir / "samples.csv", csv_text(sample_rows(grid, results)))
                write_text(outdir / "summary.csv", csv_text(per_point))
            if cfg.sweep.figures:
                with measured(timings, "figures_s"):
                    save_figures(grid, results, per_point, outdir, f"{cfg.name}: sweep {cfg.sweep.name}")
    timings["engine_run_s"] = timings.get("engine_s", 0.0) - timings.get("engine_compile_s", 0.0)
    record = {
        "experiment": cfg.name, "sweep": cfg.sweep.name, "hash": job.hash, "store": str(job.store.root.resolve()),
        "samples": grid.n_samples, "grid_points": grid.n_points, "seeds": grid.seeds,
        "axes": [{"key": k, "values": v} for k, v in zip(grid.keys, grid.values)],
        "chunks": {"size": job.chunk_size, "count": len(computed) + len(reused), "computed": computed,
                   "reused": reused},
        "devices": jax.device_count(), "backend": jax.default_backend(),
        "jax_cache_dir": jax.config.jax_compilation_cache_dir, "summary": summarize(results),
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
    return record


def save_figures(grid: Grid, results: dict, per_point: list[dict], outdir: Path, title: str) -> None:
    ub, status = results["ultimate_bound"], results["status"]
    at = grid.sample_points
    for a, key in enumerate(grid.keys):
        x = grid.values[a]
        band = bands(at[:, a], ub, status)
        fig = sweep_figures.bound_against_axis(band, key, log_x=grid.log[a] or bool(np.all(x > 0)), title=title)
        save_figure(fig, outdir / f"bound_vs_{key}.png", dpi=110)
    if len(grid.keys) == 2:
        shape = tuple(len(v) for v in grid.values)
        grab = lambda name: np.array([r[name] for r in per_point]).reshape(shape)
        fig = sweep_figures.bound_heatmap(grid.values[1], grid.values[0], grab("ultimate_bound_median"),
                                          grab("failure_rate"), grid.keys[1], grid.keys[0], title)
        save_figure(fig, outdir / "bound_heatmap.png", dpi=110)
    if grid.seeds:
        fig = sweep_figures.measure_histograms({m: results[m] for m in ("ultimate_bound", "rms_error", "peak_torque")},
                                               status == OK, title)
        save_figure(fig, outdir / "histograms.png", dpi=110)
