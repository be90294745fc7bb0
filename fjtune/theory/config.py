"""Configuration of ``python -m fjtune check`` (Theorem 3.1, ``shared/spec/theorem31.md``)."""

from __future__ import annotations

import dataclasses
from dataclasses import field

DELTA_MODES = ("printed", "tight")
CHECK_MODES = ("check", "min_gains_sequential", "min_gains_joint")


@dataclasses.dataclass
class ConstantsConfig:
    """Level F: the free constants of the proof (all > 0).

    The defaults are what ``check.search=true`` finds (seed 0) at Example 4.1's gains with
    printed deltas, rounded: the best margin there (min ratio 0.04, not a certificate).
    """

    alpha1: float = 29.0
    alpha5: float = 8.8e-05
    beta2: float = 0.1
    beta3: float = 160.0
    beta4: float = 19.0
    beta6: float = 0.022
    a1: float = 590.0
    a2: float = 110.0
    a3: float = 34.0
    a4: float = 0.74
    a5: float = 20.0
    a6: float = 1.1
    a7: float = 47.0
    a8: float = 110.0
    a9: float = 4.7
    a10: float = 99.0
    a11: float = 720.0
    a12: float = 0.063
    a13: float = 0.13
    a14: float = 0.15
    a15: float = 0.054
    rho: float = 9.6


@dataclasses.dataclass
class CheckConfig:
    mode: str = "check"  # "check" | "min_gains_sequential" | "min_gains_joint"
    delta_mode: str = "printed"  # "printed" (40)-(42) or "tight" (dropped gain factors kept)
    verbatim: bool = False  # the formulas as printed: none of the fixes F1, F2, F8, F11
    constants: ConstantsConfig = field(default_factory=ConstantsConfig)
    search: bool = False  # search the free constants (maximise the smallest ratio)
    search_steps: int = 1000  # Adam iterations per phase of every search
    search_starts: int = 8  # seeded starts (the configured point and perturbations of it)
    search_time_grid: int = 256  # time points the search evaluates; the result is re-checked on time_grid
    margin: float = 0.02  # min-gains modes: every ratio >= 1 + margin
    tau_bar: list[float] | None = None  # (tau1_bar, tau2_bar) delay bounds; None: the configured delays
    time_grid: int = 4096  # points per common period of the plant and reference
    horizon: float | None = None  # sup-over-time window [s]; None: the common period
    q_grid: int = 17  # points per joint over [-pi, pi] for sup over configurations
