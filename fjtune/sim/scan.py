"""The chunked loop driver that the forward run and the sensitivities share.

A run of n steps is an outer loop over chunks of :data:`TIME_CHUNK` steps (time-only inputs
are tabulated per chunk: whole-chunk kernels instead of work inside every step) and an inner
loop over the chunk's steps; the last chunk is cut short. n is data (the
:class:`~.problem.Span`), so both loops are while loops and one program runs every length,
with the step compiled once (compiling the step is most of a program's compile time).
Forward mode (``jax.jvp``, ``jax.jacfwd``) differentiates through them; reverse mode does not.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import lax

TIME_CHUNK = 128  # steps whose time-only inputs are computed together


def n_chunks(n_steps) -> jax.Array:
    """Chunks of a run of ``n_steps`` steps (the last one may be short)."""
    return (n_steps + TIME_CHUNK - 1) // TIME_CHUNK


def drive(state, n_steps, begin: Callable, step: Callable, end: Callable | None = None):
    """``n_steps`` (an integer scalar, traced) steps of ``step(state, inputs) -> state`` in chunks.

    ``begin(state, index) -> (state, inputs)`` at each chunk's start (index: the chunk's number;
    inputs: leaves with a leading axis of TIME_CHUNK, row j for the chunk's step j);
    ``end(state, index, inputs) -> state`` after each chunk. Returns the final state."""

    def chunk(i, state):
        state, inputs = begin(state, i)
        one = lambda j, s: step(s, jax.tree.map(lambda a: lax.dynamic_index_in_dim(a, j, 0, keepdims=False), inputs))
        state = lax.fori_loop(0, jnp.minimum(TIME_CHUNK, n_steps - i * TIME_CHUNK), one, state)
        return state if end is None else end(state, i, inputs)

    return lax.fori_loop(0, n_chunks(n_steps), chunk, state)
