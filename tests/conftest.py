"""The tests run with the command line's JAX settings (fjtune.configure(), before any JAX
computation): float64, one XLA CPU device per core (batches split over them), the compilation
cache in .cache/jax."""

import sys

import absl.logging
import pytest

import fjtune
from fjtune.runtime import release_programs_if_crowded

fjtune.configure()

# absl (imported by optax through chex) makes a handler at import on the sys.stderr of that
# moment, here pytest's capture file; an in-process Hydra run reconfigures logging, which closes
# every handler, and absl's close() closes its stream unless it is the current sys.stderr: under
# capsys it is not, and the worker's capture died (857 errors from one test on). Point it at the
# real stderr, which absl never closes.
absl.logging.get_absl_handler().python_handler.setStream(sys.__stderr__)


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    """One process runs the whole suite's programs: past a third of Linux's memory-map limit
    they are dropped (fjtune.runtime.release_programs_if_crowded, which the engine also calls
    before each run; here it also covers what tests compile outside the engine). Measured
    before: 13,000 maps after 17 tests, and a crash inside XLA past 65,530."""
    yield
    release_programs_if_crowded()
