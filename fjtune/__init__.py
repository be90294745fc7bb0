"""fjtune: Chang & Wu's observer-based robust tracking controller for flexible-joint robots
with time delays, as a batched JAX simulation for sweeps, Theorem 3.1 checks and tuning."""

import jax

# The observer gains are high (k02^2 = 6400 multiplies q2): float64 is the default.
jax.config.update("jax_enable_x64", True)

from .model import ROBOTS, SINGLE_LINK, TWO_LINK, Plant, PlantParams, Reference, Robot  # noqa: E402
