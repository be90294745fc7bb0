"""Gradient-based gain tuning, robust over a batch of Monte-Carlo perturbations.

``tune(robot, train, Tuning(space, objective, goals, optimiser), settings=...)`` descends the objective of
:mod:`.objective` over the training batch ``train`` with gradients from the forward
sensitivities of :mod:`.sensitivity`, in the log-gain box of :mod:`.space`, with the optax loop
of :mod:`.loop`. ``python -m fjtune tune`` (``fjtune.verbs.tune``) adds the held-out evaluation
(:mod:`.evaluation`); :func:`.from_config.tuning_from` builds the :class:`.tuning.Tuning` of
``tune.*``.
"""

from __future__ import annotations

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..control import Controller, ObserverController
from ..model.robots import Robot
from ..sim.memory import chunk_size_for
from ..sim.params import GAIN_NAMES, SimParams, SimSettings, StepControl, with_gains
from . import objective
from .goals import Goals, constraints, feasible
from .loop import Descent, Evaluation, Optimiser, descend
from .objective import Objective
from .sensitivity import Sensitivity
from .space import Space
from .training import Trainer
from .transforms import GoalsAt, onto_linearized_goals
from .tuning import Tuning

# The held-out fallbacks' slack (-g in the tightest goal: relative to the limit less the margin).
# Designs on a limit miss it on fresh draws by a few per cent at most: on two_link at 87 Nm the
# cheapest missed by 2.5 % (8 training draws) and by 0.05 % (16); iterates that bounce on the
# limit leave designs at every small slack, so the first rungs are fine.
FALLBACK_RUNGS = (0.01, 0.03, 0.10)


@dataclasses.dataclass(frozen=True)
class TuneStep:
    """The tuner's record of one evaluated iterate (on the first ``members`` training draws, the
    ones at their own delays; under a delay margin the rest are the same at the scaled delays)."""

    cost: float  # the objective at the iterate (normalised at the start)
    goals: dict  # each hard goal's g (<= 0: met with tune.goal_margin), by goal name
    batch: int  # the training batch's round (the adversary's; 0 without one)
    feasible: bool  # every goal met on the training draws
    peak_torque: float  # the worst peak |u| of the draws that did not fail [Nm]
    dt: float  # the training runs' step [s]
    failures: int  # draws that failed, confirmed at the finer step
    numerical_failures: int  # draws that failed at the step only (their measures from the finer run)
    delay_failures: int | None = None  # under a delay margin: draws that fail with both delays scaled

    @property
    def slack(self) -> float:
        """The tightest goal's g (0 without goals): how far inside its limits the iterate is.
        The delay margin's g is 0 on every feasible iterate: it says nothing of room."""
        return max((v for name, v in self.goals.items() if name != "delay_margin_min"), default=0.0)

    def as_dict(self) -> dict:
        """Flat, as files and minimisers take it: ``g_GOAL`` for each goal."""
        out = {"cost": self.cost, **{f"g_{k}": v for k, v in self.goals.items()}, "batch": self.batch}
        out |= {"feasible": self.feasible, "peak_torque": self.peak_torque, "dt": self.dt}
        out |= {"failures": self.failures, "numerical_failures": self.numerical_failures}
        return out | ({} if self.delay_failures is None else {"delay_failures": self.delay_failures})


@dataclasses.dataclass(frozen=True)
class TuneResult:
    gains: Float[np.ndarray, "6"] | None  # the tuned gains, k1 k2 k01 k3 k4 k02 (None: no iterate met the goals)
    start: Float[np.ndarray, "6"]
    space: Space
    objective: Objective  # normalised at the start, so costs are comparable
    descent: Descent  # its costs are the augmented Lagrangian's under goal_method=al (else the cost itself)
    goals: Goals
    history: tuple[TuneStep, ...]  # every evaluation, in order
    candidates: tuple[int, ...]  # evaluations that met every goal on the last training batch, lowest cost first
    adversary: tuple = ()  # the worst-case rounds (tune.adversary)

    def held_out_order(self, k: int) -> list[int]:
        """The candidates to check on the held-out draws, at most ``k``: the ceil(k/2) lowest-cost
        ones, then (when a goal is imposed) fallbacks: the cheapest candidate at least 1 %, 3 %
        and 10 % inside its tightest goal on the training draws (``FALLBACK_RUNGS``, as many
        as fit before the last) and last the roomiest. Descending along a limit leaves the
        cheapest ones on its edge, where a fresh draw's torque may go over it; the rungs are the
        nearest designs with room for that, so that a miss by a few per cent costs a few per
        cent of the objective, not a fall back to an early iterate."""
        if not self.goals.any or k <= 1:
            return list(self.candidates[:k])
        chosen = list(self.candidates[: k - k // 2])
        slack = lambda i: self.history[i].slack
        for rung in FALLBACK_RUNGS[: k // 2 - 1]:
            inside = [i for i in self.candidates if slack(i) <= -rung and i not in chosen]
            chosen += inside[:1]
        roomy = [i for i in sorted(self.candidates, key=slack) if i not in chosen]
        return chosen + roomy[: k - len(chosen)]

    def gains_at(self, i: int) -> Float[np.ndarray, "6"]:
        """The gains of evaluation ``i`` (inside the box exactly: exp(log(bound)) may miss it by an ulp)."""
        return np.clip(np.asarray(self.space.gains(self.descent.thetas[i])), self.space.lower, self.space.upper)


def gains_text(gains) -> str:
    return " ".join(f"{g}={v:.4g}" for g, v in zip(GAIN_NAMES, np.asarray(gains)))


def with_delays_scaled(params: SimParams, factor: float) -> SimParams:
    """The members of ``params`` with both delays multiplied by ``factor`` (all else the same)."""
    return params.replace(plant=params.plant.replace(tau=params.plant.tau * factor))


def delay_settings(settings: SimSettings, params: SimParams, factor: float) -> SimSettings:
    """``settings`` with a delay buffer that holds ``params``' delays times ``factor`` too."""
    longest = float(np.max(np.asarray(params.plant.tau))) * factor
    return dataclasses.replace(settings, tau_max=max(settings.tau_max, longest))


def _setup(
    robot: Robot,
    train: SimParams,
    settings: SimSettings,
    controller: Controller,
    tuning: Tuning,
    step: StepControl,
    memory_budget_mb: float,
) -> Trainer:
    """What the tuner and a gradient-free search of its objective share: the trainer, whose
    batch carries the start's gains; under a delay margin S, the batch's draws and then the
    same draws with both delays times S."""
    space = tuning.space
    S = tuning.goals.delay_margin_min
    if S is not None:
        settings = delay_settings(settings, train, S)
        train = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), train, with_delays_scaled(train, S))
    # The tangents multiply the forward run's carry by 1 + m.
    chunk = tuning.chunk_size or max(
        1, chunk_size_for(robot, settings, False, memory_budget_mb) // (1 + len(space.free))
    )
    train = with_gains(train, space.start)
    return Trainer(robot, controller, settings, step, train, space.free, space.gains, chunk, tuning.gradient)


def _windowed(obj: Objective, settings: SimSettings) -> Objective:
    """The objective over the training runs' settle window (the ISE's length)."""
    return dataclasses.replace(obj, window=float(settings.t_end - settings.settle_time))


def _normalized(tuning: Tuning, obj: Objective, s0) -> Objective:
    return objective.normalized(obj, s0.rms_error, s0.rms_torque, s0.ok) if tuning.normalize else obj


def _constraints(goals: Goals, s, B: int) -> tuple[dict, dict]:
    """The goals at one evaluation of a batch whose first ``B`` members are the training draws
    at their own delays (the rest, under a delay margin, the same at the scaled delays)."""
    failures = int(np.sum(~np.asarray(s.ok, bool)[:B]))  # verified: numerical ones are ok by now
    return constraints(goals, s, failures / B, nominal=B)


def _step_record(value, g: dict, s, info: dict, B: int, batch: int = 0) -> TuneStep:
    """One evaluation's record; the peak and the failures are the first ``B`` members' (the
    draws at their own delays), ``delay_failures`` the rest's."""
    ok = np.asarray(s.ok, bool)
    return TuneStep(
        cost=float(value),
        goals={k: float(v) for k, v in g.items()},
        batch=batch,
        feasible=feasible(g),
        peak_torque=float(np.max(np.where(ok[:B], np.asarray(s.peak_torque)[:B], -np.inf))),
        dt=info["dt"],
        failures=int(np.sum(~ok[:B])),
        numerical_failures=info["numerical_failures"],
        delay_failures=int(np.sum(~ok[B:])) if len(ok) > B else None,
    )


@dataclasses.dataclass(frozen=True)
class _Assess:
    """A training evaluation (its Sensitivity and numerics) as the descent's :class:`Evaluation`:
    the objective's value and gradient, the goals, the tuner's record (``aux``: the evaluation)."""

    obj: Objective
    goals: Goals
    members: int
    batch: int

    def __call__(self, evaluated) -> Evaluation:
        s, info = evaluated
        value, grad = objective.value_and_grad(self.obj, s.rms_error, s.rms_torque, s.ok, s.d_rms_error, s.d_rms_torque)
        g, dg = _constraints(self.goals, s, self.members)
        record = _step_record(value, g, s, info, self.members, self.batch)
        return Evaluation(
            cost=float(value),
            grad=grad,
            goals=GoalsAt(g, dg),
            feasible=record.feasible,
            label="",
            record=(record, s, info),
        )


def _warn_missed_at_start(goals: Goals, g0: dict, B: int) -> None:
    for k, v in g0.items():  # warn and continue: the tuner moves toward the goal
        if v > 0:
            by = (
                f": {round(v * B)} of {B} fail with both delays x {goals.delay_margin_min:g}"
                if k == "delay_margin_min"
                else f" by {v:+.3g} (relative, with tune.goal_margin)"
            )
            print(
                f"fjtune: warning: tune.{k}: the start misses it on the training draws{by}; tuning toward it",
                file=sys.stderr,
            )


def _rounds(steps: int, every: int | None) -> list[int]:
    """The evaluations of each training batch: all ``steps`` on one, or ``every`` per
    adversary round (the last round the rest)."""
    if every is None:
        return [steps]
    return [min(every, steps - start) for start in range(0, steps, every)]


def tune(
    robot: Robot,
    train: SimParams,
    tuning: Tuning,
    *,
    settings: SimSettings = SimSettings(),
    controller: Controller = ObserverController(),
    step: StepControl = StepControl(),
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
    adversary=None,
) -> TuneResult:
    """Tune the gains on the batch ``train`` over ``tuning``'s space from its start.

    The training runs take their step from the members' stiffness at each iterate and verify
    failures (:class:`.training.Trainer`); the hard goals (:mod:`.goals`) are constraints,
    enforced by the optimiser's transform (:mod:`.transforms`): the step slid along them and
    projected onto them linearised (``Optimiser(goal_method="projection")``), or an augmented
    Lagrangian (``"al"``). The result's ``gains`` are the lowest-cost iterate that meets every
    goal on the training draws. ``adversary`` (:class:`.adversary.Adversary`): the outer loop
    of robust tuning; every ``adversary.every`` evaluations a worst-case round at the current
    gains replaces the last training member, the descent continuing on the new batch (the
    optimiser's state kept); it runs every step, and the design is chosen among the evaluations
    on the last batch.
    """
    space, goals, o = tuning.space, tuning.goals, tuning.optimiser
    obj = _windowed(tuning.objective, settings)
    trainer = _setup(robot, train, settings, controller, tuning, step, memory_budget_mb)
    B = int(np.shape(train.gains)[0])

    start = trainer(space.theta0)  # the start's evaluation: sets the scales, is the first step
    obj = _normalized(tuning, obj, start[0])
    _warn_missed_at_start(goals, _constraints(goals, start[0], B)[0], B)
    transform = o.transform(goals=goals.any)
    project = onto_linearized_goals(space.log_box) if goals.any and o.goal_method == "projection" else None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=o.steps, desc="tune", unit="step")
    lengths = _rounds(o.steps, adversary.every if adversary is not None else None)
    patience = o.steps if adversary is not None else o.patience  # batches' costs are not comparable
    parts: list[Descent] = []
    theta, state = space.theta0, None
    first: tuple | None = start
    labelled = lambda ev, th: ev._replace(label=gains_text(space.gains(th)))  # the progress bar's
    for r, length in enumerate(lengths):
        assess = _Assess(obj, goals, B, r)

        def evaluate(th, assess=assess, trainer=trainer):
            return labelled(assess(trainer(th)), th)

        part = descend(
            evaluate,
            theta,
            space.log_box,
            transform,
            length,
            project=project,
            patience=patience,
            min_delta=o.min_delta,
            progress=bar or False,
            first=None if first is None else labelled(assess(first), theta),
            state=state,
            update_last=r < len(lengths) - 1,
        )
        parts.append(part)
        if r == len(lengths) - 1:
            break
        # The adversary's round at the next iterate, from the last evaluation's errors and step.
        assert part.last is not None and part.next_theta is not None  # update_last: the last was updated
        _, s_last, info_last = part.last.record
        theta, state, first = part.next_theta, part.state, None
        gains = np.asarray(space.gains(theta))
        batch = adversary.round(gains, trainer.train, np.asarray(s_last.rms_error), info_last["dt"])
        trainer = dataclasses.replace(trainer, train=batch)
    if bar is not None:
        bar.close()
    descent = Descent.joined(parts, o.steps)
    history = tuple(rec for rec, _, _ in descent.records)
    last_batch = len(parts) - 1
    ok = [i for i, h in enumerate(history) if h.feasible and np.isfinite(h.cost) and h.batch == last_batch]
    candidates = tuple(sorted(ok, key=lambda i: history[i].cost))
    result = TuneResult(
        gains=None,
        start=space.start,
        space=space,
        objective=obj,
        descent=dataclasses.replace(descent, records=(), last=None, state=None),
        goals=goals,
        history=history,
        candidates=candidates,
        adversary=tuple(adversary.rounds) if adversary else (),
    )
    return dataclasses.replace(result, gains=result.gains_at(candidates[0]) if candidates else None)


class TrainingObjective:
    """The tuner's training objective as a function of the six gains, by forward runs alone:
    the space, the training step and failure verification, the normalisation at the start and
    the hard goals of :func:`tune` (built by the same code), so that a gradient-free search
    (``tune.mode=evaluate``, the Optuna baseline) minimises exactly what the tuner descends.

    Building it runs the batch once at the start (the scales); each call is one more forward
    run. Its record's ``value`` is what a minimiser gets: the cost where the iterate meets every
    hard goal on the training draws; otherwise the cost plus ``failure_penalty * (1 + the total
    violation)`` (a goal every member failed to measure counts as violated by 1), so that an
    infeasible trial ranks behind every feasible one with a cost below the penalty, the less
    violating first. The tuner's own augmented Lagrangian is not a function of the gains alone
    (its multipliers move), so it cannot serve here.
    """

    def __init__(
        self,
        robot: Robot,
        train: SimParams,
        tuning: Tuning,
        *,
        settings: SimSettings = SimSettings(),
        controller: Controller = ObserverController(),
        step: StepControl = StepControl(),
        memory_budget_mb: float = 2048.0,
    ):
        self.space, self.goals = tuning.space, tuning.goals
        obj = _windowed(tuning.objective, settings)
        self._trainer = _setup(robot, train, settings, controller, tuning, step, memory_budget_mb)
        self._batch = int(np.shape(train.gains)[0])
        s0, info0 = self._trainer.forward(self.space.theta0)
        self.objective = _normalized(tuning, obj, s0)
        self.start = self._record(s0, info0)

    def __call__(self, gains: Float[np.ndarray, "6"]) -> dict:
        """The record at ``gains`` (checked and clipped into the box by :meth:`.Space.point`)."""
        gains = self.space.point(dict(zip(GAIN_NAMES, map(float, np.asarray(gains, float)))))
        return self._record(*self._trainer.forward(np.log(gains[list(self.space.free)])))

    def _record(self, s, info: dict) -> dict:
        value = objective.cost(self.objective, jnp.asarray(s.rms_error), jnp.asarray(s.rms_torque), jnp.asarray(s.ok))
        g, _ = _constraints(self.goals, s, self._batch)
        record = _step_record(value, g, s, info, self._batch)
        violation = sum(max(0.0, v) if np.isfinite(v) else 1.0 for v in g.values())
        penalty = 0.0 if record.feasible else self.objective.failure_penalty * (1.0 + violation)
        return {"value": record.cost + penalty, **record.as_dict()}


__all__ = [
    "tune",
    "TuneResult",
    "TuneStep",
    "TrainingObjective",
    "Tuning",
    "Optimiser",
    "Goals",
    "Objective",
    "Space",
    "Descent",
    "Sensitivity",
    "gains_text",
]
