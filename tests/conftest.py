"""The tests run with the command line's JAX settings (fjtune.configure(), before any JAX
computation): float64, one XLA CPU device per core (batches split over them), the compilation
cache in .cache/jax."""

import fjtune

fjtune.configure()
