"""A grid x Monte-Carlo sweep computed chunk by chunk: its plan, what is fixed before the first
chunk, and every sample's results (the library half of ``python -m fjtune sweep``).

Samples run as batched :func:`fjtune.sim.simulate.simulate` calls, one per group of chunks
(:data:`GROUP_MEMBERS`); each finished chunk is stored at once under the config's hash
(:mod:`.store`), so an interrupted sweep rerun with the same config computes only what is
missing. ``fjtune.verbs.sweep`` writes the tables, the record and the figures.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, problem_from, step_control_from
from ..config import validate as validate_config
from ..control import Controller
from ..errors import FjtuneError
from ..model.robots import Robot
from ..provenance import versions
from ..sim import shard
from ..sim.memory import chunk_size_for
from ..sim.metrics import METRIC_NAMES
from ..sim.montecarlo import drawn_numbers
from ..sim.params import SimParams, SimSettings, StepControl
from ..sim.simulate import simulate
from .axes import with_value
from .grid import Grid, grid_from
from .samples import sample_params, tau_bound
from .shards import chunks_of, missing_error
from .statements import check as check_statements
from .store import ChunkStore, chunk_ranges, config_hash
from .tables import NUMERICS
from .timing import measured

# What the store keeps per sample: the measures, the verdict and the numerics behind it.
RESULT_NAMES = (*METRIC_NAMES, "status", "t_final", *NUMERICS)
STORED_NAMES = ("gains", "tau", *RESULT_NAMES)  # a chunk file without one of these is recomputed

# Chunks computed together, up to this many samples: one simulate call, so the verification's
# re-runs (a few percent of the members, at a quarter of the step) run as one batch rather than
# as many padded ones, which took longer (docs/performance.md, "Verification's re-runs as one
# batch"). Every member's numbers are its own (the verification sample is a hash of its
# parameters), so a group gives the same numbers as its chunks one by one.
GROUP_MEMBERS = 16384


def plan(cfg: Config) -> Grid:
    """The sweep's grid, with every axis value range-checked as the config key it sets."""
    check_statements(cfg.sweep)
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
                raise FjtuneError(
                    f"sweep.axes[{grid.keys.index(key)}].key",
                    key,
                    f"conflicts with montecarlo.{key.split('.')[1]}={drawn} (each draw would "
                    f"replace the axis value): sweep one or draw it",
                )
    longest = tau_bound(cfg, grid)
    if cfg.sim.tau_max is not None and cfg.sim.tau_max < longest:
        raise FjtuneError("sim.tau_max", cfg.sim.tau_max, f"must be >= every delay of the sweep ({longest})")
    return grid


# ---- computing --------------------------------------------------------------------------------


def chunk_size(cfg: Config, robot: Robot, settings: SimSettings, n_samples: int) -> int:
    """sim.chunk_size if given, else the memory budget's, evened out over the chunks it takes and
    rounded up to the device count. A given size is kept as it is (the engine pads each chunk to
    the devices), so jobs with different device counts share a store (``sweep.shard``)."""
    if cfg.sim.chunk_size is not None:
        return cfg.sim.chunk_size
    cap = chunk_size_for(robot, settings, False, cfg.sim.memory_budget_mb)
    return shard.round_to_devices(math.ceil(n_samples / math.ceil(n_samples / cap)), at_least=shard.MIN_PER_DEVICE)


@dataclasses.dataclass(frozen=True)
class Prepared:
    """What is fixed before the first chunk."""

    grid: Grid
    robot: Robot
    controller: Controller
    base: SimParams  # the experiment's member
    settings: SimSettings
    step: StepControl  # the step per member and the verification (on unless sim.verify=false)
    chunk_size: int
    hash: str
    store: ChunkStore
    versions: dict

    @property
    def ranges(self) -> list[range]:
        """Each chunk's samples, chunk k at index k."""
        return chunk_ranges(self.grid.n_samples, self.chunk_size)


def prepare(cfg: Config) -> Prepared:
    grid = plan(cfg)
    problem = problem_from(cfg)
    robot, controller, base, settings = problem.robot, problem.controller, problem.params, problem.settings
    if cfg.sim.tau_max is None:  # the buffer must hold the sweep's longest delay
        settings = dataclasses.replace(settings, tau_max=tau_bound(cfg, grid))
    size = chunk_size(cfg, robot, settings, grid.n_samples)
    vers = versions()
    key = config_hash(cfg, size, vers)
    step = step_control_from(cfg, verify_default=True)
    return Prepared(
        grid, robot, controller, base, settings, step, size, key, ChunkStore(Path(cfg.sweep.store) / key), vers
    )


def compute_chunks(cfg: Config, job: Prepared, ks: list[int], timings: dict) -> dict[int, dict]:
    """Chunks ``ks`` in one simulate call: {k: the gains simulated, the numbers drawn (delays
    included) and the engine's measures of chunk k's samples}."""
    # The short last chunk is filled with samples from the start (not copies of one): every chunk
    # has one shape and, with Monte-Carlo, as many time signatures, so one program serves all.
    ranges = job.ranges
    ids = [np.arange(ranges[k].start, ranges[k].start + job.chunk_size) % job.grid.n_samples for k in ks]
    got = compute_samples(cfg, job, np.concatenate(ids), timings)
    at = np.arange(len(ks)) * job.chunk_size
    return {k: {name: a[i : i + len(ranges[k])] for name, a in got.items()} for k, i in zip(ks, at)}


def groups(ks: list[int], chunk_size: int) -> list[list[int]]:
    """``ks`` in runs of consecutive chunks of at most :data:`GROUP_MEMBERS` samples (one chunk at least)."""
    per = max(1, GROUP_MEMBERS // chunk_size)
    out: list[list[int]] = []
    for k in ks:
        if out and len(out[-1]) < per and out[-1][-1] == k - 1:
            out[-1].append(k)
        else:
            out.append([k])
    return out


def compute_samples(cfg: Config, job: Prepared, ids: np.ndarray, timings: dict) -> dict:
    """The samples ``ids`` (any of the sweep's, in any order): the gains simulated, the numbers
    drawn (delays included) and the engine's measures, one row per id."""
    # Drawn as the problem's numbers, then made the engine's (sim.precision), so that the table
    # records the very numbers simulated (a float32 sweep's gains are float32 values).
    dtype = jnp.dtype(cfg.sim.precision)
    engine_numbers = lambda tree: jax.tree.map(lambda a: jnp.asarray(a, dtype), tree)
    with measured(timings, "draw_s"):
        params = engine_numbers(sample_params(job.base, job.grid, cfg.montecarlo, cfg.seed, ids, cfg.gains.scale))
    with measured(timings, "engine_s", "engine_compile_s"):
        res = simulate(
            job.robot,
            params,
            controller=job.controller,
            settings=job.settings,
            step=job.step,
            chunk_size=job.chunk_size,
            dtype=dtype,
        )
    return {
        "gains": np.asarray(params.gains),
        **drawn_numbers(engine_numbers(job.base), params),
        **{m: res.metrics.column(m) for m in RESULT_NAMES},
    }


def stored(job: Prepared, ks: list[int]) -> tuple[dict[int, dict], list[int]]:
    """({k: chunk k's arrays} for the chunks ``ks`` the store holds whole, the chunks whose file
    is there but unreadable or of the wrong length: those are recomputed, never used)."""
    found = {k: got for k in ks if (got := job.store.load(k, len(job.ranges[k]), STORED_NAMES)) is not None}
    return found, [k for k in ks if k not in found and job.store.path(k).exists()]


def _agreed(job: Prepared, ks: list[int], found: dict[int, dict]) -> dict[int, dict]:
    """With several processes, process 0's view of the store: a chunk it recomputes everyone
    recomputes (their shards must belong to the same chunk), one it reuses everyone must read."""
    have = shard.agree(np.array([k in found for k in ks], np.int32)).astype(bool)
    for k, h in zip(ks, have):
        if not h:
            found.pop(k, None)
        elif k not in found:
            raise FjtuneError(
                "sweep.store",
                str(job.store.root),
                f"this process cannot read chunk {k}, which process "
                "0 reuses: put sweep.store on a file system every process shares",
            )
    return found


def compute(
    cfg: Config,
    job: Prepared,
    timings: dict,
    primary: bool,
    part: tuple[int, int] | None = None,
    replaced: list[int] | None = None,
) -> tuple[dict, list[int], list[int]]:
    """(the results of the chunks this job computes, in order: every chunk, or with ``part`` =
    (i, N) those with k % N == i; chunks computed; chunks reused from the store). The chunks
    whose file was there but unreadable or of the wrong length (recomputed) are appended to
    ``replaced`` if given."""
    ranges = job.ranges
    mine = chunks_of(len(ranges), part)
    found, damaged = ({}, []) if cfg.sweep.fresh else stored(job, mine)
    if replaced is not None:
        replaced += damaged
    found = _agreed(job, mine, found)
    reused = [k for k in mine if k in found]
    todo = groups([k for k in mine if k not in found], job.chunk_size)
    bar = None
    if cfg.sim.progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=sum(map(len, todo)), unit="chunk", desc=f"sweep {sum(len(ranges[k]) for k in mine)} samples")
    for ks in todo:
        got = compute_chunks(cfg, job, ks, timings)
        for k in ks:
            if primary:
                job.store.save(k, got[k])
        found.update(got)
        if bar is not None:
            bar.update(len(ks))
    if bar is not None:
        bar.close()
    computed = [k for ks in todo for k in ks]
    done = [found[k] for k in mine]
    return {name: np.concatenate([d[name] for d in done]) for name in done[0]}, computed, reused


def merged(job: Prepared) -> dict:
    """Every sample's results from the store alone (``sweep.merge``); FjtuneError naming the
    chunks that are missing or unreadable."""
    n = len(job.ranges)
    found, _ = stored(job, list(range(n)))
    missing = [k for k in range(n) if k not in found]
    if missing:
        raise missing_error(missing, n, job.store.root)
    return {name: np.concatenate([found[k][name] for k in range(n)]) for name in found[0]}
