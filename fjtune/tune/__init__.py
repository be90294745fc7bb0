"""Gradient-based gain tuning, robust over a batch of Monte-Carlo perturbations.

``tune(robot, train, settings=..., config=TuneConfig(...))`` descends the objective of
:mod:`.objective` over the training batch ``train`` with gradients from the forward
sensitivities of :mod:`.sensitivity`, in the log-gain box of :mod:`.space`, with the optax loop
of :mod:`.loop`. ``python -m fjtune tune`` (``fjtune.verbs.tune``) adds the held-out evaluation
(:mod:`.evaluation`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float

from ..config.schema import TuneConfig
from ..control import CONTROLLERS
from ..errors import FjtuneError
from ..model.robots import Robot
from ..sim.problem import GAIN_NAMES, SimParams, SimSettings, with_gains
from ..sim.simulate import chunk_size_for
from . import objective
from .loop import Descent, descend, optimizer
from .objective import Objective, objective_from
from .sensitivity import Sensitivity, sensitivity_fn
from .space import Space, space_from


@dataclasses.dataclass(frozen=True)
class TuneResult:
    gains: Float[np.ndarray, "6"]  # the tuned gains (best training cost), k1 k2 k01 k3 k4 k02
    start: Float[np.ndarray, "6"]
    space: Space
    objective: Objective  # normalised at the start, so ``descent.costs`` are comparable
    descent: Descent


def gains_text(gains) -> str:
    return " ".join(f"{g}={v:.4g}" for g, v in zip(GAIN_NAMES, np.asarray(gains)))


def tune(
    robot: Robot,
    train: SimParams,
    *,
    settings: SimSettings = SimSettings(),
    controller: str = "observer",
    config: TuneConfig = TuneConfig(),
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
) -> TuneResult:
    """Tune the gains on the batch ``train`` (its gains, all equal, are the default start)."""
    if controller not in CONTROLLERS:
        raise FjtuneError("controller", controller, f"must be one of {', '.join(CONTROLLERS)}")
    space = space_from(config, np.asarray(train.gains[0]))
    opt = optimizer(config.optimizer, config.lr, config.clip_norm, config.max_bad_steps)
    obj = objective_from(config, settings.t_end - settings.settle_time)
    m = len(space.free)
    # The tangents multiply the forward run's carry by 1 + m.
    chunk = config.chunk_size or max(1, chunk_size_for(robot, settings, False, memory_budget_mb) // (1 + m))
    train = with_gains(train, space.start)
    measure = sensitivity_fn(robot, controller, settings, train, space.free, chunk, gradient=config.gradient)

    cache = [measure(space.theta0)]  # the start's evaluation: sets the scales, is the first step
    if config.normalize:
        obj = objective.normalized(obj, cache[0].rms_error, cache[0].rms_torque, cache[0].ok)

    def evaluate(theta):
        s: Sensitivity = cache.pop() if cache else measure(theta)
        return objective.value_and_grad(obj, s.rms_error, s.rms_torque, s.ok, s.d_rms_error, s.d_rms_torque)

    descent = descend(evaluate, space.theta0, space.log_box, opt, config.steps, patience=config.patience,
                      min_delta=config.min_delta, progress=progress,
                      describe=lambda th: gains_text(space.gains(th)))
    # exp(log(bound)) may miss the bound by an ulp: report gains inside the box exactly.
    gains = np.clip(np.asarray(space.gains(descent.theta)), space.lower, space.upper)
    return TuneResult(gains=gains, start=space.start, space=space, objective=obj, descent=descent)


__all__ = ["tune", "TuneResult", "TuneConfig", "Objective", "Space", "Descent", "Sensitivity", "gains_text"]
