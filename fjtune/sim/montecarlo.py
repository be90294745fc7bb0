"""Monte-Carlo draws of the plant's perturbations, reproducible from (seed, draw index).

Draw i uses ``fold_in(PRNGKey(seed), i)`` alone, so its numbers do not depend on the batch it
is drawn in, the chunk size or the device count: a sweep's sample, a tuning batch and a replay
(``simulate montecarlo.draw=i``) of the same (seed, i) are the same plant. The distributions
come in as :class:`Ranges` (``fjtune.config``'s ``montecarlo`` section is one), so sweeps and
tuning share this module without the simulation layer knowing the config.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .params import SimParams

DRAWN = ("pert_amp", "pert_freq", "pert_phase", "dist_coef")  # PlantParams leaves a draw changes


class Ranges(Protocol):
    """Each draw is uniform on the range given. Factors multiply the member's values; jitters and
    the initial offset are added, uniform on +- the number; a delay range (seconds) replaces the
    member's delay, None keeps it. The (lo, hi) ranges are read-only properties so that a list
    (the config's) or a tuple satisfies them."""

    phase_jitter: float  # added to their phases
    init_offset: float  # added to q1(0)

    @property
    def amp_factor(self) -> Sequence[float]: ...  # perturbation amplitudes

    @property
    def freq_factor(self) -> Sequence[float]: ...  # their frequencies

    @property
    def tau1(self) -> Sequence[float] | None: ...

    @property
    def tau2(self) -> Sequence[float] | None: ...

    @property
    def dist_factor(self) -> Sequence[float]: ...  # d1, d2 coefficients


def _uniform(key, shape, lo, hi, dtype):
    return jax.random.uniform(key, shape, dtype, minval=lo, maxval=hi)


def draw_one(base: SimParams, mc: Ranges, key) -> SimParams:
    """One perturbed copy of ``base`` (a single member)."""
    pl = base.plant
    dt = pl.theta0.dtype
    k = jax.random.split(key, 7)
    n = base.x0.shape[0] // 4
    tau = pl.tau
    if mc.tau1 is not None:
        tau = tau.at[0].set(_uniform(k[4], (), *mc.tau1, dt))  # type: ignore[call-arg]  # a (lo, hi) pair
    if mc.tau2 is not None:
        tau = tau.at[1].set(_uniform(k[5], (), *mc.tau2, dt))  # type: ignore[call-arg]  # a (lo, hi) pair
    plant = pl.replace(
        pert_amp=pl.pert_amp * _uniform(k[0], pl.pert_amp.shape, *mc.amp_factor, dt),  # type: ignore[call-arg]  # a (lo, hi) pair
        pert_freq=pl.pert_freq * _uniform(k[1], pl.pert_freq.shape, *mc.freq_factor, dt),  # type: ignore[call-arg]  # a (lo, hi) pair
        pert_phase=pl.pert_phase + _uniform(k[2], pl.pert_phase.shape, -mc.phase_jitter, mc.phase_jitter, dt),
        dist_coef=pl.dist_coef * _uniform(k[3], pl.dist_coef.shape, *mc.dist_factor, dt),  # type: ignore[call-arg]  # a (lo, hi) pair
        tau=tau,
    )
    dq = _uniform(k[6], (n,), -mc.init_offset, mc.init_offset, dt)
    return base.replace(plant=plant, x0=base.x0.at[:n].add(dq))


# Members one compiled draw takes: a batch of any size is drawn in blocks of this many (the last
# padded), so that a new batch size does not compile the draw's few dozen small programs again
# op by op (docs/performance.md, "The draws in blocks").
DRAW_BLOCK = 512


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Ranges:
    """:class:`Ranges` as data (a new range compiles nothing); only whether a delay is drawn is static."""

    amp_factor: Array
    freq_factor: Array
    phase_jitter: Array
    tau1: Array | None
    tau2: Array | None
    dist_factor: Array
    init_offset: Array

    @classmethod
    def of(cls, mc: Ranges, dtype) -> _Ranges:
        arr = lambda v: None if v is None else np.asarray(v, dtype)
        return cls(*(arr(getattr(mc, f.name)) for f in dataclasses.fields(cls)))  # type: ignore[arg-type]  # field by field


@functools.cache
def _block_fn(batched: bool):
    @jax.jit
    def block(base, ranges, seed, ids):
        root = jax.random.PRNGKey(seed)
        keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(ids)
        return jax.vmap(lambda b, key: draw_one(b, ranges, key), in_axes=(0 if batched else None, 0))(base, keys)

    return block


def draw(base: SimParams, mc: Ranges, seed: int, ids: Int[Array, " B"] | np.ndarray) -> SimParams:
    """A batch: member b perturbed with key fold_in(PRNGKey(seed), ids[b]).

    ``base`` may be a single member or already a batch (then one draw per member). Drawn in
    blocks of :data:`DRAW_BLOCK` members by one compiled program; member b's numbers depend on
    (seed, ids[b]) alone, so the blocks change nothing.
    """
    ids = np.asarray(ids, np.uint32)
    batched = base.gains.ndim == 2
    block, ranges = _block_fn(batched), _Ranges.of(mc, base.plant.theta0.dtype)
    B = ids.shape[0]
    if B == 0:
        return jax.tree.map(lambda a: jnp.zeros((0,) + np.shape(a)[batched:], np.asarray(a).dtype), base)
    if batched:  # to the host once, not once a block
        base = jax.tree.map(np.asarray, base)
    parts = []  # every block dispatched before any is fetched
    for lo in range(0, B, DRAW_BLOCK):
        rows = np.minimum(np.arange(lo, lo + DRAW_BLOCK), B - 1)  # the last block padded
        part = jax.tree.map(lambda a: a[rows], base) if batched else base  # noqa: B023 called within the iteration
        parts.append(block(part, ranges, np.uint32(seed), ids[rows]))
    # one fetch; device arrays, as draw_one's
    return jax.tree.map(lambda *a: jnp.asarray(np.concatenate(a)[:B]), *jax.device_get(parts))


def drawn_numbers(base: SimParams, params: SimParams) -> dict[str, Float[np.ndarray, "B k"]]:
    """What the draws made of ``base`` in the batch ``params``, one (B, k) array per quantity:
    the perturbation amplitudes, frequencies and phases and the disturbance coefficients
    simulated, the delays (``tau``), and ``init_offset``, each member's q1(0) minus base's."""
    n = base.x0.shape[0] // 4
    out = {name: np.asarray(getattr(params.plant, name)) for name in DRAWN}
    out["tau"] = np.asarray(params.plant.tau)
    out["init_offset"] = np.asarray(params.x0)[:, :n] - np.asarray(base.x0)[:n]
    return out
