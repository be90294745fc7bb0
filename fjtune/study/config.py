"""Configuration of ``python -m fjtune sweep`` and of the Monte-Carlo draws (shared with tuning).

A sweep spec (``sweeps/sweep/NAME.yaml``, selected with ``sweep=NAME``) fills
:class:`SweepConfig`: a list of axes over numeric config keys, whose Cartesian product is the
grid, and ``seeds`` Monte-Carlo draws per grid point.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from pathlib import Path

from omegaconf import MISSING, OmegaConf

SWEEPS_DIR = Path(__file__).resolve().parents[2] / "sweeps"

# conf/config.yaml adds ${fjtune.sweeps_dir:} to hydra.searchpath: an absolute path, so that
# `sweep=NAME` resolves whatever the working directory. Hydra reads the search path before
# composing, so the resolver must exist by then; every composition of the fjtune config imports
# this module (through the schema in fjtune.config), which registers it.
if not OmegaConf.has_resolver("fjtune.sweeps_dir"):
    OmegaConf.register_new_resolver("fjtune.sweeps_dir", lambda: str(SWEEPS_DIR))


@dataclasses.dataclass
class MonteCarloConfig:
    """Distributions of the random perturbations (each draw: uniform on the range given).

    Factors multiply the experiment's values; [1, 1] (or 0 for the jitters) keeps them fixed.
    """

    amp_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # perturbation amplitudes
    freq_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # their frequencies
    phase_jitter: float = 3.141592653589793  # added to their phases, uniform on +-
    tau1: list[float] | None = None  # [lo, hi] seconds; None keeps plant.tau1
    tau2: list[float] | None = None
    dist_factor: list[float] = field(default_factory=lambda: [0.5, 1.5])  # d1, d2 coefficients
    init_offset: float = 0.05  # added to q1(0), uniform on +- (rad)


@dataclasses.dataclass
class AxisConfig:
    """One grid axis: explicit ``values``, or ``num`` points from ``start`` to ``stop``
    (evenly spaced, or geometrically with ``log: true``)."""

    key: str = MISSING  # a sweepable config key, e.g. gains.k2, gains.scale, plant.tau1
    values: list[float] | None = None
    start: float | None = None
    stop: float | None = None
    num: int | None = None
    log: bool = False


@dataclasses.dataclass
class SweepConfig:
    name: str = "custom"  # the spec's name, for titles and the record
    axes: list[AxisConfig] = field(default_factory=list)
    seeds: int = 0  # Monte-Carlo draws per grid point; 0: Monte-Carlo off (the nominal plant)
    store: str = "results/sweeps"  # per-chunk results, one directory per config hash (resume)
    fresh: bool = False  # recompute every chunk even if the store has it
    figures: bool = True
    distributed: bool = False  # jax.distributed.initialize() first (multi-host, e.g. SLURM)
