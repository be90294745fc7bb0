"""Tuning a configured experiment, beside the loop itself: the training runs' settings, the
Monte-Carlo training and held-out batches, and the held-out evaluation of gain sets (the
library half of ``python -m fjtune tune``, which writes what these compute).

Training and evaluation run in float64 whatever sim.precision says (the sensitivities are
checked against finite differences in float64 only).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, settings_from
from ..model.robots import Robot
from ..sim.metrics import METRIC_NAMES, summarize
from ..sim.montecarlo import draw
from ..sim.problem import SimParams, SimSettings, broadcast, with_gains
from ..sim.simulate import simulate

HELDOUT_KEYS = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "failure_rate")
_FIGURE_POINTS = 2000  # samples per trajectory kept for the closed-loop figure


def training_settings(c: Config) -> SimSettings:
    """The simulation settings of the training runs: sim.*, with tune.t_end as the horizon."""
    s = settings_from(c)
    return s if c.tune.t_end is None else dataclasses.replace(s, t_end=float(c.tune.t_end))


def training_and_heldout(c: Config, base: SimParams) -> tuple[SimParams, SimParams]:
    """The Monte-Carlo draws of ``base`` the tuning trains on (ids 0 .. tune.train_seeds-1) and
    those it is judged on (tune.heldout_seeds from tune.heldout_start: disjoint)."""
    t = c.tune
    train = draw(base, c.montecarlo, c.seed, np.arange(t.train_seeds))
    held = draw(base, c.montecarlo, c.seed, np.arange(t.heldout_start, t.heldout_start + t.heldout_seeds))
    return train, held


def heldout_runs(robot: Robot, controller: str, settings: SimSettings, base: SimParams, held: SimParams,
             gains: dict[str, np.ndarray], *, memory_budget_mb: float = 2048.0, progress: bool = False):
    """({label: held-out measures}, t, {label: trajectory of the unperturbed plant}).

    Every gain set's held-out batch and unperturbed run go through one simulate call: one
    compiled program (trajectories are kept at figure resolution only).
    """
    stride = max(settings.save_stride, math.ceil(settings.n_steps / _FIGURE_POINTS))
    fig_settings = dataclasses.replace(settings, save_every=stride * settings.dt)
    B = int(held.gains.shape[0])
    labels = list(gains)
    batches = [with_gains(held, gains[k]) for k in labels] + [with_gains(broadcast(base, 1), gains[k]) for k in labels]
    batch = jax.tree.map(lambda *a: jnp.concatenate(a), *batches)
    res = simulate(robot, batch, controller=controller, settings=fig_settings, trajectories=True,
                   memory_budget_mb=memory_budget_mb, progress=progress)
    heldout, runs = {}, {}
    for i, k in enumerate(labels):
        part = {name: v[i * B : (i + 1) * B] for name, v in res.metrics.items()}
        s = summarize(part)
        heldout[k] = {**{m: s[f"{m}_mean"] for m in METRIC_NAMES}, "failure_rate": s["failure_rate"]}
        j = len(labels) * B + i
        runs[k] = {name: v[j] for name, v in res.trajectories.items()}
    return heldout, res.t, runs
