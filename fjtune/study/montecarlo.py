"""Monte-Carlo draws of the plant's perturbations, reproducible from (seed, sample index).

Sample i uses ``fold_in(PRNGKey(seed), i)`` alone, so its numbers do not depend on the batch
it is drawn in, the chunk size or the device count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from ..sim.problem import SimParams
from .config import MonteCarloConfig


def _uniform(key, shape, lo, hi, dtype):
    return jax.random.uniform(key, shape, dtype, minval=lo, maxval=hi)


def draw_one(base: SimParams, mc: MonteCarloConfig, key) -> SimParams:
    """One perturbed copy of ``base`` (a single member)."""
    pl = base.plant
    dt = pl.theta0.dtype
    k = jax.random.split(key, 7)
    n = base.x0.shape[0] // 4
    tau = pl.tau
    if mc.tau1 is not None:
        tau = tau.at[0].set(_uniform(k[4], (), *mc.tau1, dt))
    if mc.tau2 is not None:
        tau = tau.at[1].set(_uniform(k[5], (), *mc.tau2, dt))
    plant = pl.replace(
        pert_amp=pl.pert_amp * _uniform(k[0], pl.pert_amp.shape, *mc.amp_factor, dt),
        pert_freq=pl.pert_freq * _uniform(k[1], pl.pert_freq.shape, *mc.freq_factor, dt),
        pert_phase=pl.pert_phase + _uniform(k[2], pl.pert_phase.shape, -mc.phase_jitter, mc.phase_jitter, dt),
        dist_coef=pl.dist_coef * _uniform(k[3], pl.dist_coef.shape, *mc.dist_factor, dt),
        tau=tau,
    )
    dq = _uniform(k[6], (n,), -mc.init_offset, mc.init_offset, dt)
    return base.replace(plant=plant, x0=base.x0.at[:n].add(dq))


def draw(base: SimParams, mc: MonteCarloConfig, seed: int, ids: Int[Array, " B"] | np.ndarray) -> SimParams:
    """A batch: member b perturbed with key fold_in(PRNGKey(seed), ids[b]).

    ``base`` may be a single member or already a batch (then one draw per member).
    """
    root = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(ids, jnp.uint32))
    batched = base.gains.ndim == 2
    return jax.vmap(lambda b, key: draw_one(b, mc, key), in_axes=(0 if batched else None, 0))(base, keys)
