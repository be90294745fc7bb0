"""Configuration of ``python -m fjtune sweep`` and of the Monte-Carlo draws (shared with tuning)."""

from __future__ import annotations

import dataclasses
from dataclasses import field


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
class SweepConfig:
    seeds: int = 1
