"""fjtune is imported before any test module imports jax, so the tests run with its defaults:
float64 and one XLA CPU device per core (batches split over them)."""

import fjtune  # noqa: F401
