"""Projected gradient descent with an optax transform: skip non-finite steps, stop on a plateau.

The parameters live in a box (log-gain bounds); after every update they are projected back
onto it, and onto the hard goals linearised where a ``project`` map is given. The transform
(:meth:`Optimiser.transform`, the goals' wrappers of :mod:`.transforms` around it) sees each
evaluation's cost and goals as extra arguments. ``optax.apply_if_finite`` inside turns a step
whose gradient is not finite into no step at all (counted in its state). The plateau test
judges the objective of feasible iterates once one is found (an infeasible one never counts
as progress), the cost descended until then.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ..errors import FjtuneError
from .goals import METHODS
from .transforms import (
    NO_GOALS,
    GoalsAt,
    augmented_lagrangian,
    finite_value_only,
    not_finite_steps,
    penalty_of,
    restarts_of,
    slide_along_goals,
)

OPTIMIZERS: dict[str, Callable[[float], optax.GradientTransformation]] = {
    "adam": optax.adam,
    "adamw": optax.adamw,
    "amsgrad": optax.amsgrad,
    "adabelief": optax.adabelief,
    "nadam": optax.nadam,
    "lion": optax.lion,
    "rmsprop": optax.rmsprop,
    "adagrad": optax.adagrad,
    "yogi": optax.yogi,
    "sgd": optax.sgd,
}


@dataclasses.dataclass(frozen=True)
class Optimiser:
    """How the descent runs, checked when built (FjtuneError naming ``optimiser.FIELD``): an optax
    optimiser by name (:data:`OPTIMIZERS`) at step ``lr``, the gradient's norm clipped to
    ``clip_norm``, up to ``max_bad_steps`` non-finite steps skipped in a row; at most ``steps``
    evaluations, stopping after ``patience`` without a relative improvement of ``min_delta``; and
    the hard goals enforced by ``goal_method`` (``al``: the augmented Lagrangian's initial
    penalty ``al_rho``, its multipliers updated every ``al_every`` evaluations)."""

    name: str = "adam"
    lr: float = 0.1
    clip_norm: float | None = None
    max_bad_steps: int = 5
    steps: int = 100
    patience: int = 15
    min_delta: float = 1e-3
    goal_method: str = "projection"
    al_rho: float = 10.0
    al_every: int = 10

    def __post_init__(self):
        if self.name not in OPTIMIZERS:
            raise FjtuneError("optimiser.name", self.name, f"must be one of {', '.join(OPTIMIZERS)}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise FjtuneError("optimiser.lr", self.lr, "must be a finite number > 0")
        if self.clip_norm is not None and not (math.isfinite(self.clip_norm) and self.clip_norm > 0):
            raise FjtuneError("optimiser.clip_norm", self.clip_norm, "must be a finite number > 0 (or null)")
        if self.max_bad_steps < 0:
            raise FjtuneError("optimiser.max_bad_steps", self.max_bad_steps, "must be >= 0")
        check_budget(self.steps, self.patience, self.min_delta, prefix="optimiser.")
        if self.goal_method not in METHODS:
            raise FjtuneError("optimiser.goal_method", self.goal_method, f"must be one of {', '.join(METHODS)}")
        if self.al_every < 1 or not self.al_rho > 0:
            raise FjtuneError(
                "optimiser.al_every" if self.al_every < 1 else "optimiser.al_rho",
                self.al_every if self.al_every < 1 else self.al_rho,
                "must be >= 1 (al_every) and > 0 (al_rho)",
            )

    def transform(self, goals: bool = False) -> optax.GradientTransformationExtraArgs:
        """``apply_if_finite(chain(clip?, name(lr)))``, no step where the cost is not finite;
        with ``goals``, wrapped in ``goal_method``'s transform (:mod:`.transforms`)."""
        inner = OPTIMIZERS[self.name](self.lr)
        if self.clip_norm is not None:
            inner = optax.chain(optax.clip_by_global_norm(self.clip_norm), inner)
        tx = finite_value_only(optax.apply_if_finite(inner, self.max_bad_steps))
        if not goals:
            return tx
        if self.goal_method == "al":
            return augmented_lagrangian(tx, self.al_rho, self.al_every)
        return slide_along_goals(tx)


def optimizer(name: str, lr: float, clip_norm: float | None = None, max_bad_steps: int = 5):
    """:meth:`Optimiser.transform` of these settings (FjtuneError for an unknown name or bad number)."""
    return Optimiser(name, lr, clip_norm, max_bad_steps).transform()


def check_budget(steps: int, patience: int, min_delta: float, *, prefix: str = "") -> None:
    """FjtuneError naming ``{prefix}steps`` etc. unless steps, patience >= 1 and 0 <= min_delta < 1."""
    for key, v in (("steps", steps), ("patience", patience)):
        if v < 1:
            raise FjtuneError(prefix + key, v, "must be >= 1")
    if not 0 <= min_delta < 1:
        raise FjtuneError(prefix + "min_delta", min_delta, "must be in [0, 1)")


class Evaluation(NamedTuple):
    """One evaluation of the function descended: its cost and gradient, the hard goals there
    (``goals``: g and grad g; none by default) and whether it meets them, a ``label`` for the
    progress bar, and the caller's ``record`` of it (kept in :attr:`Descent.records`)."""

    cost: float
    grad: Any
    goals: GoalsAt = NO_GOALS
    feasible: bool = True
    label: str = ""
    record: Any = None


@dataclasses.dataclass(frozen=True)
class Descent:
    theta: Float[np.ndarray, " m"]  # the best iterate (lowest cost evaluated)
    cost: float  # its cost
    best_step: int
    costs: Float[np.ndarray, " K"]  # the cost descended at every evaluated iterate
    thetas: Float[np.ndarray, "K m"]
    skipped: int  # steps apply_if_finite rejected
    stopped_early: bool
    resets: int = 0  # optimiser restarts (the augmented Lagrangian's changes of form)
    records: tuple = ()  # each evaluation's ``record``
    last: Evaluation | None = None  # the last evaluation
    next_theta: np.ndarray | None = None  # with ``update_last``: the iterate after the last update
    state: Any = None  # the transform's state there (what a continued descent starts from)

    @classmethod
    def joined(cls, parts: list[Descent], steps: int) -> Descent:
        """The descents of consecutive runs (each continuing the last) as one of ``steps``."""
        costs, thetas = np.concatenate([d.costs for d in parts]), np.concatenate([d.thetas for d in parts])
        best_step = _first_minimum(costs)
        last = parts[-1]
        return cls(
            theta=thetas[best_step],
            cost=float(costs[best_step]),
            best_step=best_step,
            costs=costs,
            thetas=thetas,
            skipped=last.skipped,
            stopped_early=len(costs) < steps,
            resets=last.resets,
            records=sum((d.records for d in parts), ()),
            last=last.last,
            next_theta=last.next_theta,
            state=last.state,
        )


def _first_minimum(costs) -> int:
    """The first strict minimum of the costs (0 if none is finite)."""
    best, at = math.inf, 0
    for k, c in enumerate(costs):
        if c < best:
            best, at = c, k
    return at


def descend(
    evaluate: Callable[[Array], Evaluation],
    theta0: Float[np.ndarray, " m"],
    box: tuple[np.ndarray, np.ndarray],
    transform: optax.GradientTransformationExtraArgs,
    steps: int,
    *,
    project: Callable | None = None,
    patience: int = 15,
    min_delta: float = 1e-3,
    progress: Any = False,
    first: Evaluation | None = None,
    state: Any = None,
    update_last: bool = False,
) -> Descent:
    """Up to ``steps`` evaluations ``evaluate(theta) -> Evaluation``, an update after each
    (``transform.update(grad, state, theta, value=cost, goals=goals)``, the new iterate projected
    onto the box, and by ``project(theta, proposed, goals)`` first where given).

    The cost descended is the evaluation's plus the augmented Lagrangian's penalty where the
    transform has one. Stops early once the best score (the cost; the evaluation's own cost
    where it is feasible, once any has been) has not improved by ``min_delta`` times its
    magnitude for ``patience`` evaluations in a row. ``first``: the evaluation at ``theta0``,
    already made; ``state``: the transform's state to continue from (else ``init``);
    ``update_last``: update after the last evaluation too (:attr:`Descent.next_theta`), so that
    another descent continues where this one stopped; ``progress``: a tqdm bar to advance, or
    True for one of its own.
    """
    check_budget(steps, patience, min_delta)
    lower, upper = (jnp.asarray(b) for b in box)
    theta = jnp.clip(jnp.asarray(theta0), lower, upper)
    state = transform.init(theta) if state is None else state
    costs, thetas, records = [], [], []
    best_score, since, any_feasible = math.inf, 0, False
    bar = progress
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc="tune", unit="step")
    ev, proposed = None, None
    for k in range(steps):
        ev = first if (k == 0 and first is not None) else evaluate(theta)
        proposed, new_state = transform.update(jnp.asarray(ev.grad), state, theta, value=ev.cost, goals=ev.goals)
        cost = float(ev.cost) + penalty_of(new_state)
        costs.append(cost)
        thetas.append(np.asarray(theta))
        records.append(ev.record)
        value = float(ev.cost) if ev.feasible else (math.inf if any_feasible else cost)
        any_feasible |= bool(ev.feasible)
        improved = value < best_score - min_delta * abs(best_score) if math.isfinite(best_score) else value < best_score
        since = 0 if improved else since + 1
        best_score = min(best_score, value)
        if bar:
            bar.update(1)
            bar.set_postfix_str(f"cost={cost:.4g} best={min(costs):.4g} {ev.label}")
        if (since >= patience or k == steps - 1) and not (update_last and k == steps - 1):
            proposed = None
            break
        state = new_state
        proposed = optax.projections.projection_box(optax.apply_updates(theta, proposed), lower, upper)
        if project is not None:
            proposed = jnp.clip(jnp.asarray(project(np.asarray(theta), np.asarray(proposed), ev.goals)), lower, upper)
        theta = proposed
    if progress is True:
        bar.close()
    best_step = _first_minimum(costs)
    return Descent(
        theta=thetas[best_step],
        cost=costs[best_step],
        best_step=best_step,
        costs=np.asarray(costs),
        thetas=np.stack(thetas),
        skipped=not_finite_steps(state),
        stopped_early=len(costs) < steps,
        resets=restarts_of(state),
        records=tuple(records),
        last=ev,
        next_theta=None if proposed is None else np.asarray(proposed),
        state=state,
    )
