"""The chunked scan driver that the forward run and the sensitivities share.

A run of n steps is an outer ``lax.scan`` over chunks of ``length`` steps (time-only inputs are
tabulated per chunk: whole-chunk kernels instead of work inside every step), then, if
``length`` does not divide n, one more chunk of the rest. Choosing ``length`` as a divisor of n
where one is near :data:`TIME_CHUNK` avoids that second copy of the step in the program
(compiling the step is most of the compile time).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax import lax

TIME_CHUNK = 128  # steps whose time-only inputs are computed together


def chunk_length(n_steps: int, multiple: int = 1) -> int:
    """Steps per chunk: a multiple of ``multiple`` (the recording stride) near TIME_CHUNK that
    divides ``n_steps`` where there is one, else the multiple nearest TIME_CHUNK."""
    base = multiple * max(1, TIME_CHUNK // multiple)
    for length in range(base, base // 2, -multiple):
        if length > 0 and n_steps % length == 0:
            return length
    return base


def drive(carry, n_steps: int, length: int, advance: Callable):
    """``advance(carry, length, index) -> (carry, out)`` over n_steps in chunks of ``length``;
    returns (carry, [outs of the scanned chunks stacked, out of the rest]) (empty parts left out).
    ``index`` is the chunk's number (traced in the scan)."""
    n_chunks, rest = divmod(n_steps, length)
    outs = []
    if n_chunks:
        carry, ys = lax.scan(lambda c, i: advance(c, length, i), carry, jax.numpy.arange(n_chunks))
        outs.append(ys)
    if rest:
        carry, ys = advance(carry, rest, jax.numpy.asarray(n_chunks))
        outs.append(jax.tree.map(lambda a: a[None], ys))
    return carry, outs
