"""Projected gradient descent with an optax optimiser: skip non-finite steps, stop on a plateau.

The parameters live in a box (log-gain bounds); after every update they are projected back
onto it. ``optax.apply_if_finite`` turns a step whose gradient is not finite into no step at
all (counted in its state); a non-finite cost marks the gradient non-finite, so that a nan
cost with a finite gradient is skipped too.

When the function being descended changes under the optimiser (an augmented Lagrangian's
penalty switching on or off, its multipliers moving), the caller's ``reset`` restarts the
optimiser's state: an adaptive method's moments, filled by one penalty spike, would otherwise
keep pushing along the spike for tens of steps while damping the cost's own gradient. The
plateau test may judge a ``score`` other than the cost (the objective of feasible iterates).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ..errors import FjtuneError
from .goals import METHODS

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

    def transform(self) -> optax.GradientTransformation:
        """``apply_if_finite(chain(clip?, name(lr)))``."""
        inner = OPTIMIZERS[self.name](self.lr)
        if self.clip_norm is not None:
            inner = optax.chain(optax.clip_by_global_norm(self.clip_norm), inner)
        return optax.apply_if_finite(inner, self.max_bad_steps)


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


@dataclasses.dataclass(frozen=True)
class Descent:
    theta: Float[np.ndarray, " m"]  # the best iterate (lowest cost evaluated)
    cost: float  # its cost
    best_step: int
    costs: Float[np.ndarray, " K"]  # the cost at every evaluated iterate
    thetas: Float[np.ndarray, "K m"]
    skipped: int  # steps apply_if_finite rejected
    stopped_early: bool
    resets: int = 0  # optimiser restarts asked for by ``reset``


def descend(
    evaluate: Callable[[Array], tuple[float, np.ndarray]],
    theta0: Float[np.ndarray, " m"],
    box: tuple[np.ndarray, np.ndarray],
    opt: optax.GradientTransformation,
    steps: int,
    *,
    patience: int = 15,
    min_delta: float = 1e-3,
    progress: bool = False,
    describe: Callable[[np.ndarray], str] = lambda th: "",
    reset: Callable[[], bool] | None = None,
    score: Callable[[], float] | None = None,
    project: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> Descent:
    """Up to ``steps`` evaluations of ``evaluate(theta) -> (cost, grad)``, an update after each.

    Stops early once the best ``score()`` (default: the cost) has not improved by ``min_delta``
    times its magnitude for ``patience`` evaluations in a row. ``reset()``, asked after each
    evaluation: True restarts the optimiser's state before the update (counted in ``resets``).
    ``project(theta, proposed)``, asked after each update: the proposed iterate moved onto a
    feasible set (the hard goals linearised at ``theta``), then projected onto the box again.
    """
    check_budget(steps, patience, min_delta)
    lower, upper = (jnp.asarray(b) for b in box)

    @jax.jit
    def update(theta, state, cost, grad):
        grad = jnp.where(jnp.isfinite(cost), grad, jnp.nan)
        upd, state = opt.update(grad, state, theta)
        return optax.projections.projection_box(optax.apply_updates(theta, upd), lower, upper), state

    theta = jnp.clip(jnp.asarray(theta0), lower, upper)
    state = opt.init(theta)
    costs, thetas = [], []
    best, best_step, since = math.inf, -1, 0
    best_score, resets, skipped = math.inf, 0, 0
    bar: Any = range(steps)  # or its tqdm
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(bar, desc="tune", unit="step")
    for k in bar:
        cost, grad = evaluate(theta)
        cost = float(cost)
        costs.append(cost)
        thetas.append(np.asarray(theta))
        value = cost if score is None else float(score())
        improved = value < best_score - min_delta * abs(best_score) if math.isfinite(best_score) else value < best_score
        since = 0 if improved else since + 1
        best_score = min(best_score, value)
        if cost < best:
            best, best_step = cost, k
        if progress:
            bar.set_postfix_str(f"cost={cost:.4g} best={best:.4g} {describe(np.asarray(theta))}")
        if since >= patience or k == steps - 1:
            break
        if reset is not None and reset():
            skipped += int(state.total_notfinite)
            state, resets = opt.init(theta), resets + 1
        proposed, state = update(theta, state, cost, jnp.asarray(grad))
        if project is not None:
            proposed = jnp.clip(jnp.asarray(project(np.asarray(theta), np.asarray(proposed))), lower, upper)
        theta = proposed
    stopped = len(costs) < steps
    if progress:
        bar.close()
    skipped += int(state.total_notfinite)
    if best_step < 0:  # every cost non-finite: report the start
        best_step = 0
    return Descent(
        theta=thetas[best_step],
        cost=costs[best_step],
        best_step=best_step,
        costs=np.asarray(costs),
        thetas=np.stack(thetas),
        skipped=skipped,
        stopped_early=stopped,
        resets=resets,
    )
