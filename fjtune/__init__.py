"""fjtune: Chang & Wu's observer-based robust tracking controller for flexible-joint robots
with time delays, as a batched JAX simulation for sweeps, Theorem 3.1 checks and tuning."""

import os
import sys
from pathlib import Path


def _one_cpu_device_per_core() -> None:
    """XLA:CPU runs one device's program on about one core for arrays this small; one host
    device per core lets every batch be split over the cores (fjtune.sim.shard), with the same
    numbers. FJTUNE_CPU_DEVICES sets the count (1: off); a device count in XLA_FLAGS wins; the
    flag is only read when JAX starts, so nothing changes if jax was imported first."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" in sys.modules or "xla_force_host_platform_device_count" in flags:
        return
    n = os.environ.get("FJTUNE_CPU_DEVICES", "").strip() or str(len(os.sched_getaffinity(0)))
    if not (n.isdigit() and int(n) >= 1):
        sys.stderr.write(f"fjtune: error: FJTUNE_CPU_DEVICES={n}: must be an integer >= 1\n")
        raise SystemExit(2)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={int(n)}".strip()


_one_cpu_device_per_core()

import jax  # noqa: E402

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
