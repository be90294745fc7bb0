"""The report's studies: how large each is (:class:`Sizes`) and how one is run (:func:`sweep`,
:func:`case_runs`): through the sweep's own steps in chunks of one size, stored and reused, so
that the report's parts and its robots' section share their compiled programs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, load, load_config
from ..sim.metrics import METRIC_NAMES
from ..sim.params import stack
from ..sim.simulate import simulate
from ..sim.status import Status
from ..study import sequential
from ..study.grid import Grid
from ..study.sweep import compute, plan, prepare


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How many points and draws each study takes (the full report's by default)."""

    scale: tuple[float, float, int] = (0.25, 256.0, 11)  # common gain factor: start, stop, points (log)
    scale_seeds: int = 16
    span: float = 4.0  # single gains and the map: the paper's value / span ... * span (log)
    gain_points: int = 7
    gain_seeds: int = 8
    # The two-gain map: up to map_seeds draws a cell in map_looks looks (sequential stopping), so
    # that a cell where the loop is robust can be decided bounded (72 failure-free draws in two
    # looks at level 0.05, confidence 0.95) and a failing one stops at its first look.
    map_points: int = 5
    map_seeds: int = 72
    map_looks: int = 2
    montecarlo_seeds: int = 256
    # The certified design times these factors. Its gains are in the thousands (tight deltas) or
    # near 1e6 (printed deltas: k4, k02), and the stable step halves as they double.
    certified: tuple[float, ...] = (1.0, 2.0, 4.0)
    certified_seeds: int = 8
    # Horizons of the certified studies where the experiment's own is unaffordable: the printed
    # deltas' design needs a step of 2 us (0.5 us at x4), 4e7 steps over 20 s. Its measuring
    # window is the last half of the horizon, as everywhere; the README says which it was.
    certified_t_end: tuple[tuple[str, float], ...] = (("printed", 1.0),)
    # A certified study whose largest factor needs more auto steps than this is not simulated
    # (two_link's printed-deltas design would need steps of ~1e-9 s); the README says so.
    certified_max_steps: float = 4e6
    # Margins along the common gain scale: the delay and the stiffness margin (fjtune.study.margin)
    # at these gain factors, each a coarse search (margin_batch factors a batch, margin_rounds
    # batches, its draws in looks) at its own level and confidence, over runs of margin_t_end s
    # (None: the experiment's; a delay margin is below the run's length over the longest delay);
    # per direction (name, the first batch's top, the largest factor tried): the delays' stays
    # below the paper examples' 20 s / 2 s.
    margin_scales: tuple[float, ...] = (1.0, 2.0, 4.0)
    margin_directions: tuple[tuple[str, float, float], ...] = (("delays", 9.6, 9.6), ("stiffness", 32.0, 32.0))
    margin_draws: int = 30
    margin_looks: int = 2
    margin_level: float = 0.1
    margin_confidence: float = 0.9
    margin_batch: int = 4
    margin_rounds: int = 2
    margin_t_end: float | None = None
    # The shipped robots' section (fjtune.report.robot_section): the gain factors (start, stop,
    # points, log) and their draws, and the Monte-Carlo draws at the robot's gains.
    robot_scale: tuple[float, float, int] = (0.25, 4.0, 5)
    robot_scale_seeds: int = 8
    robot_seeds: int = 64
    chunk: int = 128  # one chunk size (the smallest sweeps: their own): one compiled program per example and step


def case_runs(cases: tuple[str, ...], overrides: tuple[str, ...]) -> dict[str, tuple[str, dict, dict]]:
    """Each case's (controller, trajectories, metrics); cases sharing robot, controller and
    settings run as one batch (one compiled program)."""
    groups: dict = {}
    for name in cases:
        p = load(name, *overrides)
        groups.setdefault((p.robot, p.controller, p.settings), []).append((name, p.params))
    out: dict[str, Any] = {}
    for (robot, controller, settings), members in groups.items():
        res = simulate(
            robot, stack([p for _, p in members]), controller=controller, settings=settings, trajectories=True
        )
        for i, (name, _) in enumerate(members):
            assert res.trajectories is not None  # trajectories=True
            tr = {k: np.asarray(v[i]) for k, v in res.trajectories.items()}
            m: dict[str, Any] = {k: float(res.metrics.column(k)[i]) for k in METRIC_NAMES}
            m["status"] = Status(int(res.metrics.status[i])).label
            out[name] = (controller.name, {"t": res.t, **tr}, m)
    return out


def axes_override(axes: dict[str, np.ndarray]) -> str:
    return (
        "sweep.axes=["
        + ",".join(f"{{key:{k},values:[{','.join(repr(float(v)) for v in vals)}]}}" for k, vals in axes.items())
        + "]"
    )


def sweep(
    example: str,
    name: str,
    axes: dict[str, np.ndarray],
    seeds: int,
    sizes: Sizes,
    overrides: tuple[str, ...],
    store: Path,
    tally: dict,
    looks: int = 0,
) -> tuple[Config, Grid, dict]:
    """One sweep of ``example`` through the sweep's own steps: (config, grid, results);
    ``tally`` counts its chunks, simulated (``computed``) or loaded from the store (``reused``);
    ``looks`` > 0: sequential stopping in so many looks (:mod:`fjtune.study.sequential`)."""
    cfg = load_config(
        example,
        f"sweep.name={name}",
        f"sweep.seeds={seeds}",
        f"sweep.stop_looks={looks}",
        axes_override(axes),
        f"sim.chunk_size={sizes.chunk}",
        "sim.progress=false",
        f"sweep.store={store}",
        *overrides,
    )
    # A sweep of at most a quarter chunk (the certified studies: 24 samples) runs as one chunk of
    # its own size, not as one filled up with its samples again (5 times over, and each at steps
    # of microseconds); larger ones keep the common size and so share its programs.
    fit = 1 << (plan(cfg).n_samples - 1).bit_length()
    if 4 * fit <= sizes.chunk:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, chunk_size=fit))
    job = prepare(cfg)
    schedule = sequential.looks_from(cfg, job.grid)
    if schedule is None:
        results, computed, reused = compute(cfg, job, {}, True)
    else:
        results, computed, reused = sequential.compute(cfg, job, schedule, {}, True)
    tally["computed"] += len(computed)
    tally["reused"] += len(reused)
    return cfg, job.grid, results


def around(value: float, sizes: Sizes, points: int) -> np.ndarray:
    return np.geomspace(value / sizes.span, value * sizes.span, points)
