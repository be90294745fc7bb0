"""fjtune: Chang & Wu's observer-based robust tracking controller for flexible-joint robots
with time delays, as a batched JAX simulation for sweeps, Theorem 3.1 checks and tuning."""

import os
from pathlib import Path

import jax

# The observer gains are high (k02^2 = 6400 multiplies q2): float64 is the default.
jax.config.update("jax_enable_x64", True)

# Compiling one closed-loop program takes 10-60 s and every process (each CLI call, each
# multirun job) would pay it again: keep compiled programs in the project's cache dir
# (JAX_COMPILATION_CACHE_DIR, if set, wins). Programs compiling in over 0.5 s are kept (ours,
# not the many tiny eager ops), whatever their size.
CACHE_DIR = Path(__file__).resolve().parent.parent / ".cache" / "jax"
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

from .model import ROBOTS, SINGLE_LINK, TWO_LINK, Plant, PlantParams, Reference, Robot  # noqa: E402
from .config import Config, build  # noqa: E402
from .errors import FjtuneError  # noqa: E402
from .sim.metrics import summarize  # noqa: E402
from .sim.problem import GAIN_NAMES, SimParams, SimSettings, broadcast, stack  # noqa: E402
from .sim.simulate import SimResult, simulate  # noqa: E402

__all__ = [
    "Config", "build", "FjtuneError", "simulate", "SimResult", "SimParams", "SimSettings",
    "broadcast", "stack", "summarize", "GAIN_NAMES", "ROBOTS", "SINGLE_LINK", "TWO_LINK",
    "Plant", "PlantParams", "Reference", "Robot",
]
