"""The tests run with the command line's JAX settings (fjtune.configure(), before any JAX
computation): float64, one XLA CPU device per core (batches split over them), the compilation
cache in .cache/jax."""

import gc
from pathlib import Path

import jax
import pytest

import fjtune

fjtune.configure()

_MAPS = Path("/proc/self/maps")
_MAPS_LIMIT = Path("/proc/sys/vm/max_map_count")


def _share_of_map_limit() -> float:
    try:
        return sum(1 for _ in _MAPS.open()) / int(_MAPS_LIMIT.read_text())
    except (OSError, ValueError):  # not Linux: no such limit to watch
        return 0.0


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    """Every compiled program stays loaded while JAX's in-memory caches hold it, and XLA:CPU
    maps each of its ~150 kernels into memory on its own: over the whole suite one process
    passes Linux's limit on memory maps (vm.max_map_count, 65,530 by default) and the next
    compile or cache read crashes inside XLA (SIGSEGV or SIGABRT; measured: 13,000 maps after
    17 tests). Past a third of the limit the programs are dropped; the persistent cache brings
    back what a later test needs."""
    yield
    if _share_of_map_limit() > 1 / 3:
        jax.clear_caches()
        gc.collect()
