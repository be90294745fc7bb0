"""Values that XLA computes once and keeps, instead of recomputing them in every kernel.

XLA's fusion copies a cheap elementwise producer (multiplies, adds) into every fusion that
consumes it. Where many kernels read one value, that repeats its arithmetic in each, and
compiles it again in each. A division is "expensive" to XLA's fusion and is never duplicated,
so dividing by a 1 that XLA cannot fold pins the value; dividing by an exact 1 changes no bit.

Used by the engine's step for theta(t) (read by nearly every kernel of the step: the compiled
two_link step did 2.1x the arithmetic of its program, 1.42x with it, checked by
tests/test_engine.py), by :mod:`fjtune.model.trig` for its polynomials, and for the tangents of
the RK4 stages (:func:`tangents_computed_once`: each stage's tangents are read by every later
stage's tangent kernels; the compiled sensitivities' step did 2.15x the arithmetic of its
program, 1.53x with them, checked by tests/test_tune.py).
"""

from __future__ import annotations

import jax


def runtime_one(x: jax.Array) -> jax.Array:
    """1 that XLA cannot fold into a constant, elementwise in ``x`` (a traced array): NaN where
    ``x`` is not finite (x * 0 is not folded for that reason)."""
    return 1.0 + 0.0 * x


def computed_once(tree, one: jax.Array):
    """``tree``, computed once and kept, not recomputed in each kernel that reads it.
    ``one``: :func:`runtime_one` of something finite wherever the values are wanted."""
    return jax.tree.map(lambda a: a / one, tree)


@jax.custom_jvp
def tangents_computed_once(tree, one: jax.Array):
    """``tree`` itself, its tangents :func:`computed_once` (under ``jax.jvp``, ``jax.linearize``
    and ``jax.jacfwd``): the primal program is untouched, bit for bit."""
    return tree


@tangents_computed_once.defjvp
def _tangents_computed_once_jvp(primals, tangents):
    tree, one = primals
    return tree, computed_once(tangents[0], one)
