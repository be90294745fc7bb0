"""Robust tuning against a searched worst case (``tune.adversary=true``): the outer loop of
:func:`fjtune.tune.tune` around its descent.

Gain steps and worst-case steps alternate: every ``tune.adversary_every`` evaluations the
tuner stops at its current gains and a short worst-case search (:func:`fjtune.worst.ascend`,
``tune.adversary_iterations`` iterations, the ``worst.*`` keys' measure, starts, directions and
steps) climbs the box of the ``montecarlo.*`` ranges from the last round's worst plant and the
training draws with the largest RMS error at those gains; the plant it finds replaces the last
training member (the batch keeps its size, so the compiled programs stay). The gain steps that
follow train against it. The costs of successive batches are not comparable, so with an
adversary the descent runs all ``tune.steps`` (no early stop) and the tuned design is chosen
among the evaluations on the last batch.

The held-out record then adds the worst case searched (the full ``worst.budget``) against the
start's and the tuned gains (:func:`fjtune.tune.from_config.worst_cases`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control import Controller
from ..model.robots import Robot
from ..sim.params import SimParams, SimSettings
from ..sim.uncertainty import Box
from ..worst import ascend
from ..worst.probe import Probe


@dataclasses.dataclass
class Adversary:
    """The worst-case half of robust tuning: a round at the current gains returns the training
    batch with its last member replaced by the worst plant found."""

    robot: Robot
    controller: Controller
    settings: SimSettings  # the training runs'
    base: SimParams  # the experiment's member (its gains are replaced by the tuner's)
    box: Box
    measure: str
    every: int
    iterations: int
    starts: int
    directions: int
    step: float
    fd_step: float
    power: int
    save_every: float
    seed: int = 0
    point: np.ndarray | None = None  # the current worst plant's coordinates
    rounds: list = dataclasses.field(default_factory=list)

    def due(self, evaluations: int) -> bool:
        return evaluations > 0 and evaluations % self.every == 0

    def round(self, gains: np.ndarray, train: SimParams, rms_error: np.ndarray, dt: float) -> SimParams:
        """One worst-case round at ``gains`` (training step ``dt``): the new training batch."""
        base = self.base.replace(gains=jnp.asarray(gains, self.base.gains.dtype))
        order = np.argsort(-np.where(np.isfinite(rms_error), rms_error, np.inf), kind="stable")
        take = order[: self.starts - (self.point is not None)]
        starts = self.box.coordinates(base, jax.tree.map(lambda a: a[take], train))
        if self.point is not None:
            starts = np.concatenate([self.point[None], starts])
        probe = Probe(
            self.robot,
            self.controller,
            dataclasses.replace(self.settings, dt=dt, save_every=self.save_every),
            base,
            self.box,
            self.measure,
            self.power,
        )
        asc = ascend(
            probe,
            starts,
            self.iterations,
            directions=self.directions,
            step=self.step,
            fd_step=self.fd_step,
            seed=self.seed + len(self.rounds),
        )
        k = int(np.nanargmax(np.where(np.isfinite(asc.top_true), asc.top_true, -np.inf)))
        failed = len(asc.failed) > 0
        self.point = asc.failed[0] if failed else asc.top[k]
        self.rounds.append(
            {
                "round": len(self.rounds),
                "measure": self.measure,
                "value": float("inf") if failed else float(asc.top_true[k]),
                "failed": failed,
                "starts": [float(v) for v in _first_values(asc.trace, len(starts))],
                "gains": np.asarray(gains, float).tolist(),
                "point": np.asarray(self.point).tolist(),
                "members_run": probe.members_run,
                "dt": dt,
            }
        )
        worst = self.box.members(base, jnp.asarray(self.point[None]))
        return jax.tree.map(lambda a, b: a.at[-1].set(b[0].astype(a.dtype)), train, worst)


def _first_values(trace: list[dict], starts: int) -> list[float]:
    """The true measure at each start (the ascent's first iteration evaluates the starts)."""
    return [r["trial_true"] for r in trace[:starts]]


def summary(out: dict) -> str:
    """The adversary's lines of the tune verb's summary."""
    lines = [f"  adversary: {len(out['adversary'])} worst-case rounds"]
    for label, w in out["worst_case"].items():
        m = w["measures"]
        lines.append(
            f"  worst case against the {label} gains: {m['ultimate_bound']:.4g} ultimate bound, "
            f"{m['rms_error']:.4g} RMS error ({m['status']}, {w['source']})"
        )
    return "\n".join(lines)
