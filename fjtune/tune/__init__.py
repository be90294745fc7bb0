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
from ..sim.problem import GAIN_NAMES, SimParams, SimSettings, StepControl, with_gains
from ..sim.simulate import chunk_size_for
from . import objective
from .loop import Descent, descend, optimizer
from .objective import Objective, objective_from
from .goals import AugmentedLagrangian, Goals, constraints, feasible, goals_from
from .sensitivity import Sensitivity
from .space import Space, space_from
from .training import Trainer


@dataclasses.dataclass(frozen=True)
class TuneResult:
    gains: Float[np.ndarray, "6"] | None  # the tuned gains, k1 k2 k01 k3 k4 k02 (None: no iterate met the goals)
    start: Float[np.ndarray, "6"]
    space: Space
    objective: Objective  # normalised at the start, so costs are comparable
    descent: Descent  # its costs are the augmented Lagrangian's (the cost itself when there are no goals)
    goals: Goals
    history: list  # per evaluation: cost, each goal's g, feasible, the training step, failures
    candidates: list  # evaluations that met every goal on the training draws, lowest cost first
    adversary: list = dataclasses.field(default_factory=list)  # the worst-case rounds (tune.adversary)

    def gains_at(self, i: int) -> Float[np.ndarray, "6"]:
        """The gains of evaluation ``i`` (inside the box exactly: exp(log(bound)) may miss it by an ulp)."""
        return np.clip(np.asarray(self.space.gains(self.descent.thetas[i])), self.space.lower, self.space.upper)


def gains_text(gains) -> str:
    return " ".join(f"{g}={v:.4g}" for g, v in zip(GAIN_NAMES, np.asarray(gains)))


def tune(
    robot: Robot,
    train: SimParams,
    *,
    settings: SimSettings = SimSettings(),
    controller: str = "observer",
    config: TuneConfig = TuneConfig(),
    step: StepControl = StepControl(),
    start: Float[np.ndarray, "6"] | None = None,
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
    adversary=None,
) -> TuneResult:
    """Tune the gains on the batch ``train``; ``start`` (default: ``tune.start``, else the
    batch's gains, all equal) is where the descent begins.

    The training runs take their step from the members' stiffness at each iterate and verify
    failures (:class:`.training.Trainer`); the hard goals of ``config`` (:mod:`.goals`) are
    constraints of an augmented Lagrangian. The result's ``gains`` are the lowest-cost
    iterate that meets every goal on the training draws. ``adversary``
    (:class:`.adversary.Adversary`): worst-case rounds between the gain steps, each replacing
    the last training member; the descent then runs every step and the design is chosen among
    the evaluations on the last batch.
    """
    if controller not in CONTROLLERS:
        raise FjtuneError("controller", controller, f"must be one of {', '.join(CONTROLLERS)}")
    space = space_from(config, np.asarray(train.gains[0] if start is None else start, float))
    if start is not None and config.start is None:
        space = dataclasses.replace(space, start=np.clip(np.asarray(start, float), space.lower, space.upper))
    goals = goals_from(config)
    opt = optimizer(config.optimizer, config.lr, config.clip_norm, config.max_bad_steps)
    obj = objective_from(config, settings.t_end - settings.settle_time)
    m = len(space.free)
    # The tangents multiply the forward run's carry by 1 + m.
    chunk = config.chunk_size or max(1, chunk_size_for(robot, settings, False, memory_budget_mb) // (1 + m))
    train = with_gains(train, space.start)
    trainer = Trainer(robot, controller, settings, step, train, space.free, space.gains, chunk, config.gradient)
    B = int(np.shape(train.gains)[0])

    cache = [trainer(space.theta0)]  # the start's evaluation: sets the scales, is the first step
    if config.normalize:
        s0 = cache[0][0]
        obj = objective.normalized(obj, s0.rms_error, s0.rms_torque, s0.ok)
    al = AugmentedLagrangian(rho=config.al_rho, every=config.al_every)
    history: list[dict] = []

    state = {"trainer": trainer, "round": 0, "last": None}

    def evaluate(theta):
        if adversary is not None and adversary.due(len(history)):
            s_prev, info_prev = state["last"]
            batch = adversary.round(np.asarray(space.gains(theta)), state["trainer"].train,
                                    np.asarray(s_prev.rms_error), info_prev["dt"])
            state["trainer"] = dataclasses.replace(state["trainer"], train=batch)
            state["round"] += 1
        s, info = cache.pop() if cache else state["trainer"](theta)
        state["last"] = (s, info)
        value, grad = objective.value_and_grad(obj, s.rms_error, s.rms_torque, s.ok, s.d_rms_error, s.d_rms_torque)
        g, dg = constraints(goals, s, info["failures"] / B)
        pen, dpen = al.penalty(g, dg)
        al.observe(g)
        history.append({"cost": float(value), **{f"g_{k}": float(v) for k, v in g.items()}, "batch": state["round"],
                        "feasible": feasible(g), "peak_torque": float(np.max(np.where(s.ok, s.peak_torque, -np.inf))),
                        **info})
        return float(value) + pen, np.asarray(grad) + dpen

    patience = config.steps if adversary is not None else config.patience  # batches' costs are not comparable
    descent = descend(evaluate, space.theta0, space.log_box, opt, config.steps, patience=patience,
                      min_delta=config.min_delta, progress=progress,
                      describe=lambda th: gains_text(space.gains(th)))
    ok = [i for i, h in enumerate(history) if h["feasible"] and np.isfinite(h["cost"]) and h["batch"] == state["round"]]
    candidates = sorted(ok, key=lambda i: history[i]["cost"])
    result = TuneResult(gains=None, start=space.start, space=space, objective=obj, descent=descent, goals=goals,
                        history=history, candidates=candidates, adversary=adversary.rounds if adversary else [])
    return dataclasses.replace(result, gains=result.gains_at(candidates[0]) if candidates else None)


__all__ = ["tune", "TuneResult", "TuneConfig", "Goals", "Objective", "Space", "Descent", "Sensitivity", "gains_text"]
