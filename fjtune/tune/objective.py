"""The tuning cost: per-member tracking error plus a torque penalty, aggregated over the batch.

A member's cost is ``err / err_scale + w * rms_torque / torque_scale`` with ``err`` the RMS
tracking error over the settle window or its integral of |e|^2 (the smooth measures: the
ultimate bound and the peak torque are maxima, with gradients that jump between samples). The
batch's cost is the mean or the CVaR (mean of the worst fraction). A member that failed costs
a fixed, finite ``failure_penalty`` with zero gradient, so one divergence neither poisons the
gradient with inf * 0 nor hides behind the average.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..errors import FjtuneError

ERRORS = ("rms", "ise")


@dataclasses.dataclass(frozen=True)
class Objective:
    error: str = "rms"
    torque_weight: float = 0.0
    cvar_alpha: float = 0.0
    failure_penalty: float = 100.0
    window: float = 1.0  # length of the settle window [s]: ISE = window * mean |e|^2 (tune() sets it)
    error_scale: float = 1.0
    torque_scale: float = 1.0


def _error(obj: Objective, rms_error):
    return rms_error if obj.error == "rms" else obj.window * rms_error**2


def normalized(obj: Objective, rms_error, rms_torque, ok) -> Objective:
    """``obj`` with both terms scaled by their means over the members that are ok (at the start),
    so that the torque weight is dimensionless and a cost of 1 + w means "as good as the start"."""
    ok = np.asarray(ok, bool)
    if not ok.any():
        raise FjtuneError("tune.start", "gains", "every training member fails at the start gains")
    e = float(np.mean(np.asarray(_error(obj, np.asarray(rms_error)))[ok]))
    u = float(np.mean(np.asarray(rms_torque)[ok]))
    return dataclasses.replace(obj, error_scale=e, torque_scale=u)


def member_costs(
    obj: Objective, rms_error: Float[Array, " B"], rms_torque: Float[Array, " B"], ok: Bool[Array, " B"]
) -> Float[Array, " B"]:
    # Failed members' numbers (inf from simulate, anything from the tangents) are replaced before
    # use, not after: where() after the arithmetic would still send inf * 0 = nan into gradients.
    e = jnp.where(ok, rms_error, 0.0)
    u = jnp.where(ok, rms_torque, 0.0)
    c = _error(obj, e) / obj.error_scale + obj.torque_weight * u / obj.torque_scale
    return jnp.where(ok, c, obj.failure_penalty)


def cvar(costs: Float[Array, " B"], alpha: float) -> Float[Array, ""]:
    """Mean of the worst (1 - alpha) fraction of ``costs`` (alpha = 0: the mean).

    The member on the quantile gets a fractional weight, so the value is continuous in alpha.
    """
    mass = (1.0 - alpha) * costs.shape[0]
    weights = jnp.clip(mass - jnp.arange(costs.shape[0]), 0.0, 1.0)
    return jnp.sum(weights * jnp.sort(costs)[::-1]) / mass


@partial(jax.jit, static_argnums=0)
def cost(obj: Objective, rms_error, rms_torque, ok) -> Float[Array, ""]:
    return cvar(member_costs(obj, rms_error, rms_torque, ok), obj.cvar_alpha)


@partial(jax.jit, static_argnums=0)
def value_and_grad(
    obj: Objective, rms_error, rms_torque, ok, d_rms_error: Float[Array, "B m"], d_rms_torque: Float[Array, "B m"]
) -> tuple[Float[Array, ""], Float[Array, " m"]]:
    """The cost and its gradient w.r.t. the parameters, given each member's Jacobian of its
    measures (the chain rule across the batch: members only meet in the aggregation)."""
    value, pull = jax.vjp(lambda e, u: cost(obj, e, u, ok), rms_error, rms_torque)
    ge, gu = pull(jnp.ones_like(value))
    mask = ok[:, None]
    grad = jnp.sum(jnp.where(mask, ge[:, None] * d_rms_error + gu[:, None] * d_rms_torque, 0.0), axis=0)
    return value, grad
