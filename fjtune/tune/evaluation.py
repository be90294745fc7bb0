"""The held-out evaluation of gain sets, beside the tuning loop: their measures and verdicts on
draws the tuner did not train on, and the goals checked against them (the library half of
``python -m fjtune tune``, which writes what these compute).

Training and evaluation run in float64 whatever sim.precision says (the sensitivities are
checked against finite differences in float64 only).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..control import Controller
from ..model.robots import Robot
from ..sim.metrics import METRIC_NAMES, summarize
from ..sim.params import SimParams, SimSettings, StepControl, broadcast, with_each_gains
from ..sim.simulate import simulate
from ..sim.status import Status
from . import delay_settings, with_delays_scaled

HELDOUT_KEYS = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "failure_rate")
# What the hard goals are checked against on the held-out draws: worst case over the draws.
WORST_KEYS = ("peak_torque_worst", "rms_torque_worst")
_FIGURE_POINTS = 2000  # samples per trajectory kept for the closed-loop figure


def heldout_runs(
    robot: Robot,
    controller: Controller,
    settings: SimSettings,
    base: SimParams,
    held: SimParams,
    gains: dict[str, np.ndarray],
    *,
    step: StepControl = StepControl(verify=True),
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
):
    """({label: held-out measures}, t, {label: trajectory of the unperturbed plant}).

    Every gain set's held-out batch and unperturbed run go through one simulate call (the step
    per member and verification as ``step`` says; trajectories at figure resolution only).
    Measures are means over the draws that are ok, plus the failure rate (verified failures),
    the unresolved count and the worst peak and RMS torque over the draws (the hard goals').
    """
    stride = max(settings.save_stride, math.ceil(settings.n_steps / _FIGURE_POINTS))
    fig_settings = dataclasses.replace(settings, save_every=stride * settings.dt)
    B = int(held.gains.shape[0])
    labels = list(gains)
    sets = [gains[k] for k in labels]
    batch = jax.tree.map(
        lambda *a: jnp.concatenate(a), with_each_gains(held, sets), with_each_gains(broadcast(base, 1), sets)
    )
    res = simulate(
        robot,
        batch,
        controller=controller,
        settings=fig_settings,
        step=step,
        trajectories=True,
        memory_budget_mb=memory_budget_mb,
        progress=progress,
    )
    heldout, runs = {}, {}
    for i, k in enumerate(labels):
        part = res.metrics.take(slice(i * B, (i + 1) * B))
        s = summarize(part)
        worst = lambda v: float(np.max(v)) if s["failures"] == 0 else float("inf")  # noqa: B023 called within the iteration
        heldout[k] = {
            **{m: s[f"{m}_mean"] for m in METRIC_NAMES},
            "failure_rate": s["failure_rate"],
            "unresolved": s["unresolved"],
            "peak_torque_worst": worst(part.peak_torque),
            "rms_torque_worst": worst(part.rms_torque),
            "saturated_fraction": float(np.mean(part.saturated_fraction)),
        }
        j = len(labels) * B + i
        assert res.trajectories is not None  # trajectories=True
        runs[k] = {name: v[j] for name, v in res.trajectories.items()}
    return heldout, res.t, runs


def delay_runs(
    robot: Robot,
    controller: Controller,
    settings: SimSettings,
    held: SimParams,
    gains: dict[str, np.ndarray],
    factor: float,
    *,
    step: StepControl = StepControl(verify=True),
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
) -> dict[str, dict]:
    """{label: the verdicts' counts} of every gain set on the held-out draws with both delays
    times ``factor`` (the delay margin's check), in one simulate call: ``draws``, ``ok``,
    ``failed`` (verified failures) and ``unresolved``."""
    B = int(held.gains.shape[0])
    labels = list(gains)
    batch = with_each_gains(with_delays_scaled(held, factor), [gains[k] for k in labels])
    res = simulate(
        robot,
        batch,
        controller=controller,
        settings=delay_settings(settings, held, factor),
        step=step,
        memory_budget_mb=memory_budget_mb,
        progress=progress,
    )
    status = np.asarray(res.metrics.status)
    out = {}
    for i, k in enumerate(labels):
        st = status[i * B : (i + 1) * B]
        failed, unresolved = int(Status.is_failure(st).sum()), int((st == Status.UNRESOLVED).sum())
        out[k] = {"factor": float(factor), "draws": B, "ok": int(Status.is_ok(st).sum()), "failed": failed}
        out[k]["unresolved"] = unresolved
    return out


def goals_met(goals, heldout: dict) -> dict[str, bool]:
    """Each imposed hard goal against one design's held-out measures (the limit itself, no margin)."""
    out = {}
    if goals.peak_torque_max is not None:
        out["peak_torque_max"] = heldout["peak_torque_worst"] <= goals.peak_torque_max
    if goals.rms_torque_max is not None:
        out["rms_torque_max"] = heldout["rms_torque_worst"] <= goals.rms_torque_max
    if goals.failure_rate_max is not None:
        out["failure_rate_max"] = heldout["failure_rate"] <= goals.failure_rate_max
    if goals.delay_margin_min is not None:  # decided by the verb against sweep.failure_level
        out["delay_margin_min"] = bool(heldout["delay_margin"]["met"])
    return out


def shortfall(goals, heldout: dict) -> dict[str, float]:
    """By how much each goal is missed on the held-out draws (relative to the limit; <= 0: met;
    the delay margin's: the failure probability's upper bound less the level it is decided
    against)."""
    out = {}
    for goal, key in (("peak_torque_max", "peak_torque_worst"), ("rms_torque_max", "rms_torque_worst")):
        if getattr(goals, goal) is not None:
            out[goal] = heldout[key] / getattr(goals, goal) - 1.0
    if goals.failure_rate_max is not None:
        out["failure_rate_max"] = heldout["failure_rate"] - goals.failure_rate_max
    if goals.delay_margin_min is not None:
        d = heldout["delay_margin"]
        out["delay_margin_min"] = d["failure_hi"] - d["failure_level"]
    return out
