"""Hard goals for the tuner: limits on the peak torque, the RMS torque and the failure rate,
enforced as constraints (MATLAB systune's hard goals, DiffTune's feasible set), not folded into
the weighted objective.

The peak torque is a maximum over the run, the draws and the joints: its gradient jumps from
sample to sample. Each goal is written g(theta) <= 0 with a smooth stand-in: per member the
p-norm of |u| over the run (:func:`fjtune.sim.metrics.smooth_peak`), over the members a p-norm
again, scaled by kappa = (the true maximum / the stand-in) at the current gains, held constant
in the gradient. So g equals the true worst peak over the training draws divided by the limit,
minus 1, at every iterate, and its gradient is the stand-in's direction. The RMS torque goal is
the worst member's RMS torque, the same way. The failure rate has no gradient: it only decides
whether an iterate is feasible.

The delay margin (``delay_margin_min`` = S) has none either. Under it the training batch holds
each training draw twice, at its delays and at its delays times S (:func:`fjtune.tune.tune`);
the objective is the mean (or CVaR) over both halves, the torque and failure-rate goals are the
first half's, and the margin's g is the share of the second half that fails (verified): an
iterate is feasible only where none does.

Two ways to enforce them (``tune.goal_method``):

- ``projection`` (the default): the optimiser (Adam) is fed the objective's gradient alone,
  less its part across the active goals (:func:`tangent_gradient`), and its proposed step is
  projected onto the goals linearised at the iterate (:func:`project_linearized`): an iterate
  on a limit slides along it, one over a limit is pulled back by the linearised (Newton) step.
  Nothing in the function descended changes form, so the optimiser is never restarted.
- ``al``: a Powell-Hestenes-Rockafellar augmented Lagrangian: L = J + sum_i (rho/2) max(0,
  lambda_i/rho + g_i)^2 - lambda_i^2 / (2 rho); every ``every`` evaluations lambda_i <- max(0,
  lambda_i + rho g_i), and rho grows while the violation does not halve; the optimiser restarts
  whenever L changes form. On two_link under a peak limit its iterates bounce on the limit.

Both are optax transforms around the optimiser (:mod:`.transforms`); this module holds the goals
and the geometry they use.

The reported design is the iterate with the lowest J among those that meet every goal with the
margin on the training draws, then checked on the held-out draws (:mod:`.evaluation`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from jaxtyping import Float

POWER = 16  # the members' p-norm (the per-member run's p is fjtune.sim.metrics.SMOOTH_MAX_POWER)
GOAL_NAMES = ("peak_torque_max", "rms_torque_max", "failure_rate_max", "delay_margin_min")
NO_GRADIENT = ("failure_rate_max", "delay_margin_min")  # counts: they decide feasibility only


@dataclasses.dataclass(frozen=True)
class Goals:
    """Hard goals (None: not imposed); ``margin``: the training draws must meet each limit
    times (1 - margin), so that fresh draws are likely to meet the limit itself."""

    peak_torque_max: float | None = None
    rms_torque_max: float | None = None
    failure_rate_max: float | None = None
    delay_margin_min: float | None = None  # S: the same plants with both delays times S survive
    margin: float = 0.10

    @property
    def any(self) -> bool:
        return any(getattr(self, k) is not None for k in GOAL_NAMES)

    def replace(self, **kw) -> Goals:
        return dataclasses.replace(self, **kw)


def _pnorm(values: Float[np.ndarray, " B"], jac: Float[np.ndarray, "B m"]):
    """(the members' p-norm, its gradient) of positive ``values`` with Jacobian ``jac``."""
    top = np.max(values)
    w = (values / top) ** POWER
    norm = top * np.sum(w) ** (1.0 / POWER)
    grad = np.sum(((values / norm) ** (POWER - 1))[:, None] * jac, axis=0)
    return norm, grad


def constraints(goals: Goals, s, failure_rate: float, nominal: int | None = None) -> tuple[dict, dict]:
    """({goal: g}, {goal: grad g}) at one iterate from its :class:`~fjtune.tune.sensitivity.Sensitivity`
    ``s``: g <= 0 is met (with the margin). Members that failed are left out of the torque goals
    (their failure counts in the failure rate). ``nominal``: the members at their own delays
    come first, so many, and the rest are them at the delays times ``delay_margin_min``
    (``failure_rate`` is then the first part's)."""
    ok_all = np.asarray(s.ok, bool)
    n = len(ok_all) if nominal is None else nominal
    ok = ok_all[:n]  # the torque goals are the plants' at their own delays
    g, grad = {}, {}
    tight = 1.0 - goals.margin
    m = np.asarray(s.d_rms_torque).shape[1]
    for key, smooth, jac, true in (
        ("peak_torque_max", s.smooth_peak, s.d_smooth_peak, s.peak_torque),
        ("rms_torque_max", s.rms_torque, s.d_rms_torque, s.rms_torque),
    ):
        limit = getattr(goals, key)
        if limit is None:
            continue
        if not ok.any():
            g[key], grad[key] = math.inf, np.zeros(m)
            continue
        vals, J = np.asarray(smooth)[:n][ok], np.asarray(jac)[:n][ok]
        norm, dnorm = _pnorm(vals, J)
        kappa = float(np.max(np.asarray(true)[:n][ok])) / norm  # the stand-in scaled to the true maximum here
        g[key] = kappa * norm / (tight * limit) - 1.0
        grad[key] = kappa * dnorm / (tight * limit)
    if goals.failure_rate_max is not None:
        g["failure_rate_max"] = failure_rate - goals.failure_rate_max
        grad["failure_rate_max"] = np.zeros(m)
    if goals.delay_margin_min is not None:
        scaled_ok = ok_all[n:]
        g["delay_margin_min"] = float(np.mean(~scaled_ok)) if len(scaled_ok) else math.inf
        grad["delay_margin_min"] = np.zeros(m)
    return g, grad


METHODS = ("projection", "al")


ACTIVE = 0.02  # a goal within this (relative) slack of its limit is active: the gradient slides along it


def _with_gradient(g: dict, dg: dict) -> list[tuple[float, np.ndarray]]:
    """(g_k, grad g_k) of the goals that have a gradient (not the failure rate) and a finite value."""
    return [
        (float(g[k]), np.asarray(dg[k], float))
        for k in g
        if k not in NO_GRADIENT and math.isfinite(g[k]) and np.any(np.asarray(dg[k]) != 0)
    ]


def tangent_gradient(
    grad: Float[np.ndarray, " m"], g: dict, dg: dict, active: float = ACTIVE
) -> Float[np.ndarray, " m"]:
    """The objective's gradient without its part across the active goals (g > -``active``)
    that descent would push further over: what the optimiser is fed under
    :func:`project_linearized`. An adaptive method scales each coordinate on its own, so fed
    the whole gradient on a limit it steps across it (that part projected off, nothing is left
    along it); fed this, its moments hold the slide along the limit."""
    grad = np.asarray(grad, float)
    # -grad raises g: descent pushes over the limit
    rows = [a for gk, a in _with_gradient(g, dg) if gk > -active and grad @ a < 0]
    if not rows:
        return grad
    A = np.stack(rows)
    return grad - A.T @ np.linalg.lstsq(A @ A.T, A @ grad, rcond=None)[0]


def project_linearized(
    theta: Float[np.ndarray, " m"],
    proposed: Float[np.ndarray, " m"],
    g: dict,
    grad: dict,
    box: tuple[np.ndarray, np.ndarray],
    sweeps: int = 50,
) -> Float[np.ndarray, " m"]:
    """``proposed`` moved onto the goals linearised at ``theta`` (g + grad g . (x - theta) <= 0
    for each goal with a gradient) and the box, by cyclic projections onto the half-spaces and
    the box (onto their intersection when it is not empty; the nearest point for one goal
    inside the box). The optimiser's step on the objective alone keeps its tangent part; its
    part across an active limit is taken off, and an iterate over a limit is pulled back by the
    linearised (Newton) step."""
    lower, upper = (np.asarray(b, float) for b in box)
    rows = _with_gradient(g, grad)
    x = np.clip(np.asarray(proposed, float), lower, upper)
    for _ in range(sweeps):
        moved = False
        for gk, a in rows:
            v = gk + a @ (x - theta)
            if v > 1e-12:
                x, moved = x - v * a / (a @ a), True
        x = np.clip(x, lower, upper)
        if not moved:
            break
    return x


def feasible(g: dict) -> bool:
    return all(v <= 0 for v in g.values())
