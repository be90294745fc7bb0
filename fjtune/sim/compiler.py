"""How the engine's programs are compiled: :data:`OPTIONS`, given by :func:`top_level` to the
jits that launch the engine's programs (per program, so nothing global changes for anyone
else's JAX code), and :func:`computed_once` for values XLA's fusion would otherwise repeat in
every kernel that reads them. The building blocks (:func:`fjtune.sim.forward.run`,
:func:`fjtune.sim.tangent.run`) stay plain jits: JAX takes compile options only from the
outermost jit and refuses them on a nested one, and a user may jit around them.

Why. XLA:CPU's MLIR fusion emitters (its default) regenerate a fused value for every index at
which a fusion reads it. The sensitivities' tangent step slices and re-stacks the joints of
(m, n, B) tangents many times inside one loop fusion, and the recomputation grows with each
such level: one fusion took 0.95 ms a step at 64 members, 0.07 ms with the classic elemental
emitter. ``python benchmarks/layout.py --parts emitters`` on 12-16 (both compilations in one
process, compiled before timing, alternating; two_link, 2 s): the tuner's sensitivities of 128
members 2.06 / 3.21 s against 5.88 / 6.20 s with the fusion emitters; the forward run of 2048
members 3.36 / 5.32 s against 5.31 / 5.26 s (the box drifted between the rounds). The numbers
agree to 1.6e-14 (forward) and 2.5e-11 (sensitivities), relative. The option is a CPU field of
XLA's debug options, which other backends do not read (not checked on a GPU: none was lent).
"""

from __future__ import annotations

from collections.abc import Callable

import jax

OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def top_level(fn: Callable, *, options: dict | None = OPTIONS, **jit_kwargs) -> Callable:
    """``fn`` (jitted or not) as a top-level jit with ``options`` (default :data:`OPTIONS`;
    None: XLA's defaults); call it only outside other jits."""
    return jax.jit(fn, compiler_options=options, **jit_kwargs)


def runtime_one(x: jax.Array) -> jax.Array:
    """1.0 that XLA cannot fold into a constant (``x``: a finite traced scalar, e.g. the time):
    the divisor of :func:`computed_once`."""
    return 1.0 + 0.0 * x  # x * 0 is not folded: it is NaN for x = inf or NaN


def computed_once(tree, one: jax.Array):
    """``tree``, computed once per evaluation and kept, not recomputed in each kernel that reads it.

    XLA's fusion copies a cheap elementwise producer (multiplies, adds) into every fusion that
    consumes it. The perturbed parameters theta(t) (P, B), read by nearly every kernel of the
    step, were recomputed about 20 times a step: the compiled step did 2.5x the arithmetic of
    its jaxpr (two_link, 128 members; a division, which XLA's fusion never duplicates, pins the
    value, and dividing by an exact 1 changes no bit of it). ``one``: :func:`runtime_one`."""
    return jax.tree.map(lambda a: a / one, tree)
