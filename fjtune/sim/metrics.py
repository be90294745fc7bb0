"""Per-member measures accumulated inside the scan, the record :func:`fjtune.simulate` returns
them in (:class:`Metrics`), and batch statistics that skip failures.

RMS error and the empirical ultimate bound are taken over the grid points of the settle
window [t_s, t_end]; |.| is the Euclidean norm over joints. Peak torque is the largest |u_i|
over the run and the joints; RMS torque the RMS of |u| over the run; both are of the commanded
torque (before any saturation). The saturated fraction is the share of grid points at which
some joint's command exceeds its torque limit. Batch-last: every field is a (B,) vector, the
counts (the same for every member) are scalars.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .status import Status

METRIC_NAMES = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque")
SMOOTH_MAX_POWER = 16  # the p of the p-norm that stands in for the peak torque in gradients


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Accumulator:
    sum_e2: Float[Array, " B"]  # sum of |e|^2 over the settle window's grid points
    max_e: Float[Array, " B"]  # max |e| there: the empirical ultimate bound
    max_u: Float[Array, " B"]  # max |u_i| over the run
    sum_u2: Float[Array, " B"]  # sum of |u|^2 over the run
    sum_up: Float[Array, " B"]  # sum of |u_i|^p over the run: the smooth peak's p-norm
    saturated: Float[Array, " B"]  # grid points with some |u_i| over its torque limit
    peak_x: Float[Array, " B"]  # max |x| over the run (how far a transient went)
    count: Float[Array, ""]  # grid points in the settle window
    count_u: Float[Array, ""]  # grid points in the run


def start(batch: int, dtype) -> Accumulator:
    z = jnp.zeros((batch,), dtype)
    s = jnp.zeros((), dtype)
    return Accumulator(z, z, z, z, z, z, z, s, s)


def update(
    acc: Accumulator,
    e: Float[Array, "n B"],
    u: Float[Array, "n B"],
    x_norm: Float[Array, " B"],
    in_window: Bool[Array, ""],
    take: Bool[Array, " B"],
    limit: Float[Array, "n B"],
) -> Accumulator:
    """Add one grid point; members with ``take`` false (stopped) keep their sums."""
    e2 = jnp.sum(e * e, axis=0)
    au = jnp.abs(u)
    w = jnp.asarray(in_window).astype(e2.dtype)
    keep = lambda new, old: jnp.where(take, new, old)
    return Accumulator(
        sum_e2=keep(acc.sum_e2 + w * e2, acc.sum_e2),
        max_e=keep(jnp.where(in_window, jnp.maximum(acc.max_e, jnp.sqrt(e2)), acc.max_e), acc.max_e),
        max_u=keep(jnp.maximum(acc.max_u, jnp.max(au, axis=0)), acc.max_u),
        sum_u2=keep(acc.sum_u2 + jnp.sum(u * u, axis=0), acc.sum_u2),
        sum_up=keep(acc.sum_up + jnp.sum(au**SMOOTH_MAX_POWER, axis=0), acc.sum_up),
        saturated=keep(acc.saturated + jnp.any(au > limit, axis=0).astype(e2.dtype), acc.saturated),
        peak_x=keep(jnp.maximum(acc.peak_x, x_norm), acc.peak_x),
        count=acc.count + w,
        count_u=acc.count_u + 1,
    )


def rms(acc: Accumulator) -> tuple[Float[Array, " B"], Float[Array, " B"]]:
    """(RMS error over the settle window, RMS torque over the run): the smooth measures."""
    return jnp.sqrt(acc.sum_e2 / jnp.maximum(acc.count, 1)), jnp.sqrt(acc.sum_u2 / jnp.maximum(acc.count_u, 1))


def smooth_peak(acc: Accumulator) -> Float[Array, " B"]:
    """(sum over the run and joints of |u_i|^p)^(1/p): a smooth stand-in for the peak torque
    (>= it, within a factor (grid points x joints)^(1/p))."""
    return acc.sum_up ** (1.0 / SMOOTH_MAX_POWER)


def finish(acc: Accumulator, status) -> dict:
    """The run's measures; a member that failed reports inf, never a number to average."""
    bad = status != Status.OK
    inf = jnp.inf
    rms_error, rms_torque = rms(acc)
    return {
        "rms_error": jnp.where(bad, inf, rms_error),
        "ultimate_bound": jnp.where(bad, inf, acc.max_e),
        "peak_torque": jnp.where(bad, inf, acc.max_u),
        "rms_torque": jnp.where(bad, inf, rms_torque),
        "smooth_peak": jnp.where(bad, inf, smooth_peak(acc)),
        "saturated_fraction": acc.saturated / jnp.maximum(acc.count_u, 1),
        "peak_state": acc.peak_x,
        "status": status,
    }


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """Each member's measures, verdict and the numerics behind the verdict: what
    :func:`fjtune.simulate` returns as ``SimResult.metrics``, one (B,) numpy array per field.

    The tracking measures are inf for a member that is not ok (never a number to average).
    :meth:`as_dict` gives the fields by name in this order, for tables and JSON.
    """

    rms_error: Float[np.ndarray, " B"]
    """RMS of the tracking error |q1 - qr| (norm over the joints) over the settle window [rad]."""
    ultimate_bound: Float[np.ndarray, " B"]
    """The largest |q1 - qr| in the settle window, the measured ultimate bound [rad]."""
    peak_torque: Float[np.ndarray, " B"]
    """The largest commanded |u_i| over the run and the joints [Nm]."""
    rms_torque: Float[np.ndarray, " B"]
    """RMS of the commanded |u| over the run [Nm]."""
    smooth_peak: Float[np.ndarray, " B"]
    """The p-norm (p = SMOOTH_MAX_POWER) of every |u_i| of the run: peak_torque's smooth stand-in, >= it [Nm]."""
    saturated_fraction: Float[np.ndarray, " B"]
    """The share of grid points at which some joint's command exceeds its torque limit [1]."""
    peak_state: Float[np.ndarray, " B"]
    """The largest norm of the plant's state (q1, q1', q2, q2') over the run [rad and rad/s together]."""
    status: Int[np.ndarray, " B"]
    """The verdict, a :class:`~fjtune.sim.status.Status` code (int32)."""
    ambiguous_start: Bool[np.ndarray, " B"]
    """The start could leave a switching surface (a Coulomb term, the square wave) more than one way."""
    t_final: Float[np.ndarray, " B"]
    """Where the run ended: t_end, or the last step before a non-finite number [s]."""
    dt: Float[np.ndarray, " B"]
    """The integration step whose run decided the verdict [s]."""
    stable_step: Float[np.ndarray, " B"]
    """The largest step inside RK4's stability region, at the start and along the run (inf: unlimited) [s]."""
    step_margin: Float[np.ndarray, " B"]
    """stable_step / dt: below 1 the step is outside RK4's stability region [1]."""
    verified: Bool[np.ndarray, " B"]
    """The verdict was checked by re-running the member at smaller steps."""
    bound_change: Float[np.ndarray, " B"]
    """The relative change of ultimate_bound under refinement, nan where not re-run [1]."""

    @property
    def ok(self) -> Bool[np.ndarray, " B"]:
        """``status == Status.OK`` per member."""
        return Status.is_ok(self.status)

    def as_dict(self) -> dict[str, np.ndarray]:
        """{field name: array}, in field order: for tables, stores and JSON keyed by name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def column(self, name: str) -> np.ndarray:
        """The field ``name`` (a measure chosen by the config, such as ``worst.measure``)."""
        if name not in _FIELD_NAMES:
            raise KeyError(f"{name!r}: not a measure of a run (one of {', '.join(_FIELD_NAMES)})")
        return getattr(self, name)

    def take(self, index) -> Metrics:
        """The members ``index`` (a slice or an integer array) of every field, batch axis kept."""
        return Metrics(**{k: v[index] for k, v in self.as_dict().items()})


_FIELD_NAMES = tuple(f.name for f in dataclasses.fields(Metrics))


def summarize(metrics: Metrics | Mapping[str, Any]) -> dict:
    """count, failures (diverged or non-finite), unresolved members and the failure rate, and
    mean/median/p95/max of each measure over the members that are ok; ``metrics`` is a run's
    :class:`Metrics` or any mapping of such columns (a sweep's samples)."""
    if isinstance(metrics, Metrics):
        metrics = metrics.as_dict()
    status = np.asarray(metrics["status"])
    ok = Status.is_ok(status)
    failed = Status.is_failure(status)
    out = {
        "count": int(status.size),
        "failures": int(failed.sum()),
        "unresolved": int((status == Status.UNRESOLVED).sum()),
        "failure_rate": float(failed.mean()) if status.size else float("nan"),
    }
    for name in METRIC_NAMES:
        v = np.asarray(metrics[name])[ok]
        for stat, fn in (
            ("mean", np.mean),
            ("median", np.median),
            ("p95", lambda a: np.percentile(a, 95)),
            ("max", np.max),
        ):
            out[f"{name}_{stat}"] = float(fn(v)) if v.size else float("nan")
    # The numerics behind the verdicts (where the run reports them): members outside RK4's
    # stability region at their step, members re-run, and the largest relative change of the
    # ultimate bound under refinement (the study's error bar on its numerics).
    if "step_margin" in metrics:
        out["outside_region"] = int((np.asarray(metrics["step_margin"]) < 1).sum())
    if "verified" in metrics:
        out["verified"] = int(np.asarray(metrics["verified"]).sum())
    if "ambiguous_start" in metrics:  # starts that could leave a switching surface more than one way
        out["ambiguous_start"] = int(np.asarray(metrics["ambiguous_start"]).sum())
    if "bound_change" in metrics:
        change = np.asarray(metrics["bound_change"], float)
        out["bound_change_max"] = float(np.nanmax(change)) if np.isfinite(change).any() else float("nan")
    return out
