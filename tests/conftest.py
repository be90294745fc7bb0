"""The tests run with the command line's JAX settings (fjtune.configure(), before any JAX
computation): float64, one XLA CPU device per core (batches split over them), the compilation
cache in .cache/jax."""

import pytest

import fjtune
from fjtune.runtime import release_programs_if_crowded

fjtune.configure()


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    """One process runs the whole suite's programs: past a third of Linux's memory-map limit
    they are dropped (fjtune.runtime.release_programs_if_crowded, which the engine also calls
    before each run; here it also covers what tests compile outside the engine). Measured
    before: 13,000 maps after 17 tests, and a crash inside XLA past 65,530."""
    yield
    release_programs_if_crowded()
