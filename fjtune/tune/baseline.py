"""Random search over the same log-gain box, at a given budget of forward runs: the
gradient-free baseline the tuner is measured against.

Candidates are drawn uniformly in log-gain inside the box (seeded), every candidate's training
batch runs as one batched forward simulation, and each candidate gets the tuner's training
cost and the worst peak and RMS torque over the training draws, so the hard goals select the
same way as for the tuner.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..control import Controller
from ..sim.params import SimParams, SimSettings, StepControl, with_each_gains
from ..sim.simulate import simulate
from ..sim.status import Status
from . import objective
from .goals import Goals
from .objective import Objective
from .space import Space


@dataclasses.dataclass(frozen=True)
class Cloud:
    gains: Float[np.ndarray, "N 6"]
    cost: Float[np.ndarray, " N"]  # the training cost (the tuner's objective)
    peak_torque: Float[np.ndarray, " N"]  # worst over the training draws (inf if one failed)
    rms_torque: Float[np.ndarray, " N"]
    failure_rate: Float[np.ndarray, " N"]

    def feasible(self, goals: Goals) -> np.ndarray:
        """Candidates that meet every goal on the training draws (with the goals' margin)."""
        ok = np.isfinite(self.cost)
        tight = 1.0 - goals.margin
        if goals.peak_torque_max is not None:
            ok &= self.peak_torque <= tight * goals.peak_torque_max
        if goals.rms_torque_max is not None:
            ok &= self.rms_torque <= tight * goals.rms_torque_max
        if goals.failure_rate_max is not None:
            ok &= self.failure_rate <= goals.failure_rate_max
        return ok

    def best(self, goals: Goals) -> int | None:
        ok = self.feasible(goals)
        return int(np.flatnonzero(ok)[np.argmin(self.cost[ok])]) if ok.any() else None


def random_search(
    robot,
    controller: Controller,
    settings: SimSettings,
    train: SimParams,
    space: Space,
    obj: Objective,
    n: int,
    *,
    seed: int = 0,
    step: StepControl = StepControl(),
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
) -> Cloud:
    """``n`` random candidates (the start first), each over the whole training batch."""
    rng = np.random.default_rng(seed)
    lo, hi = space.log_box
    free = np.asarray(space.free)
    gains = np.tile(space.start, (n, 1))
    gains[1:, free] = np.exp(rng.uniform(lo, hi, (n - 1, len(free))))
    B = int(np.shape(train.gains)[0])
    batch = with_each_gains(train, gains)
    m = simulate(
        robot,
        batch,
        controller=controller,
        settings=settings,
        step=step,
        memory_budget_mb=memory_budget_mb,
        progress=progress,
    ).metrics
    shape = lambda a: np.asarray(a).reshape(n, B)
    ok = shape(m.ok)
    costs = np.array(
        [
            float(objective.cost(obj, jnp.asarray(e), jnp.asarray(u), jnp.asarray(k)))
            for e, u, k in zip(shape(m.rms_error), shape(m.rms_torque), ok)
        ]
    )
    worst = lambda v: np.where(ok.all(axis=1), shape(v).max(axis=1), np.inf)
    failed = Status.is_failure(shape(m.status)).mean(axis=1)
    return Cloud(
        gains=gains, cost=costs, peak_torque=worst(m.peak_torque), rms_torque=worst(m.rms_torque), failure_rate=failed
    )
