"""Per-member measures accumulated inside the scan, and batch statistics that skip failures.

RMS error and the empirical ultimate bound are taken over the grid points of the settle
window [t_s, t_end]; |.| is the Euclidean norm over joints. Peak torque is the largest |u_i|
over the run and the joints; RMS torque the RMS of |u| over the run.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .status import Status

# Legacy aliases (the engine and callers move to Status).
OK, DIVERGED, NONFINITE = int(Status.OK), int(Status.DIVERGED), int(Status.NONFINITE)
STATUS_NAMES = tuple(s.label for s in Status)
METRIC_NAMES = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Accumulator:
    sum_e2: Float[Array, ""]
    count: Float[Array, ""]
    max_e: Float[Array, ""]
    max_u: Float[Array, ""]
    sum_u2: Float[Array, ""]
    count_u: Float[Array, ""]


def start(dtype) -> Accumulator:
    z = jnp.zeros((), dtype)
    return Accumulator(z, z, z, z, z, z)


def update(acc: Accumulator, e, u, in_window) -> Accumulator:
    e2 = jnp.sum(e * e)
    in_window = jnp.asarray(in_window)
    w = in_window.astype(e2.dtype)
    return Accumulator(
        sum_e2=acc.sum_e2 + w * e2,
        count=acc.count + w,
        max_e=jnp.where(in_window, jnp.maximum(acc.max_e, jnp.sqrt(e2)), acc.max_e),
        max_u=jnp.maximum(acc.max_u, jnp.max(jnp.abs(u))),
        sum_u2=acc.sum_u2 + jnp.sum(u * u),
        count_u=acc.count_u + 1,
    )


def rms(acc: Accumulator) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """(RMS error over the settle window, RMS torque over the run): the smooth measures."""
    return jnp.sqrt(acc.sum_e2 / jnp.maximum(acc.count, 1)), jnp.sqrt(acc.sum_u2 / jnp.maximum(acc.count_u, 1))


def finish(acc: Accumulator, status) -> dict:
    """The run's measures; a member that failed reports inf, never a number to average."""
    bad = status != OK
    inf = jnp.inf
    rms_error, rms_torque = rms(acc)
    return {
        "rms_error": jnp.where(bad, inf, rms_error),
        "ultimate_bound": jnp.where(bad, inf, acc.max_e),
        "peak_torque": jnp.where(bad, inf, acc.max_u),
        "rms_torque": jnp.where(bad, inf, rms_torque),
        "status": status,
    }


def summarize(metrics: dict) -> dict:
    """count, failure rate and mean/median/p95/max of each measure over the members that are ok."""
    status = np.asarray(metrics["status"])
    ok = status == OK
    out = {"count": int(status.size), "failures": int((~ok).sum()),
           "failure_rate": float((~ok).mean()) if status.size else float("nan")}
    for name in METRIC_NAMES:
        v = np.asarray(metrics[name])[ok]
        for stat, fn in (("mean", np.mean), ("median", np.median), ("p95", lambda a: np.percentile(a, 95)), ("max", np.max)):
            out[f"{name}_{stat}"] = float(fn(v)) if v.size else float("nan")
    return out
