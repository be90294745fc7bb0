"""The hard goals' share of a descent step, as optax transforms.

Each is an ``init``/``update`` pair of functions whose state is a value
(``optax.GradientTransformationExtraArgs``), wrapped around the optimiser the way
``optax.apply_if_finite`` is; :func:`fjtune.tune.loop.descend` calls ``update(grad, state,
theta, value=cost, goals=GoalsAt(...))`` once per evaluation:

- :func:`finite_value_only`: no step where the cost is not finite (its gradient marked nan, so
  that ``apply_if_finite`` inside skips it and counts it), the optimiser's update compiled once;
- :func:`slide_along_goals` (``goal_method=projection``): the optimiser is fed the objective's
  gradient less its part across the active goals (:func:`.goals.tangent_gradient`); the step
  it proposes is then projected onto the goals linearised (:func:`onto_linearized_goals`, a
  map of iterates as ``optax.projections`` are);
- :func:`augmented_lagrangian` (``goal_method=al``): the penalty's gradient added, the
  multipliers updated every ``every`` evaluations, and the optimiser restarted whenever the
  Lagrangian changes form (a term switching on or off, the multipliers moving): an adaptive
  method's moments, filled by one penalty spike, would otherwise push along it for tens of steps.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Float

from .goals import NO_GRADIENT, project_linearized, tangent_gradient


class GoalsAt(NamedTuple):
    """The hard goals at one iterate: {goal: g} (g <= 0 is met) and {goal: grad g}."""

    g: dict
    grad: dict


NO_GOALS = GoalsAt({}, {})


def finite_value_only(inner: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """``inner`` (an ``apply_if_finite`` optimiser) fed a nan gradient where ``value`` is not
    finite, so that a nan cost with a finite gradient is skipped too; its update jitted."""

    @jax.jit
    def update_fn(grad, state, params, value):
        return inner.update(jnp.where(jnp.isfinite(value), grad, jnp.nan), state, params)

    def update(updates, state, params=None, *, value=0.0, **extra):
        return update_fn(jnp.asarray(updates), state, params, value)

    return optax.GradientTransformationExtraArgs(inner.init, update)


def slide_along_goals(inner: optax.GradientTransformationExtraArgs) -> optax.GradientTransformationExtraArgs:
    """``inner`` fed the gradient without its part across the active ``goals``."""

    def update(updates, state, params=None, *, goals: GoalsAt = NO_GOALS, **extra):
        return inner.update(tangent_gradient(np.asarray(updates), goals.g, goals.grad), state, params, **extra)

    return optax.GradientTransformationExtraArgs(inner.init, update)


def onto_linearized_goals(box: tuple[np.ndarray, np.ndarray]):
    """(theta, proposed, goals) -> ``proposed`` moved onto the goals linearised at ``theta``
    and the box (:func:`.goals.project_linearized`)."""
    return lambda theta, proposed, goals: project_linearized(
        np.asarray(theta), np.asarray(proposed), goals.g, goals.grad, box
    )


class LagrangianState(NamedTuple):
    """The augmented Lagrangian's multipliers and weight, and the optimiser's own state."""

    inner: Any
    lam: dict  # goal -> multiplier
    rho: float
    evaluations: int  # evaluations observed
    last_violation: float  # the worst violation of the previous multiplier period
    worst: float  # the worst violation in this period so far
    active: frozenset  # goals whose penalty term was on at the last evaluation
    penalty: float  # the penalty terms of L at the last evaluation
    resets: int  # optimiser restarts
    skipped: int  # non-finite steps counted by the optimiser states restarted


def penalty(lam: dict, rho: float, goals: GoalsAt) -> tuple[float, Float[np.ndarray, " m"] | float, frozenset]:
    """(the penalty terms of L, their gradient, the goals whose term is on): L = J + sum_i
    (rho/2) max(0, lambda_i/rho + g_i)^2 - lambda_i^2 / (2 rho). The failure rate's g has no
    gradient and enters only through feasibility."""
    value, gradient, on = 0.0, 0.0, set()
    for k, gk in goals.g.items():
        if k in NO_GRADIENT or not math.isfinite(gk):
            continue
        mult = lam.get(k, 0.0)
        act = max(0.0, mult / rho + gk)
        value += 0.5 * rho * act**2 - mult**2 / (2 * rho)
        gradient = gradient + rho * act * goals.grad[k]
        if act > 0:
            on.add(k)
    return value, gradient, frozenset(on)


def observe(state: LagrangianState, g: dict, *, every: int, growth: float, rho_max: float) -> LagrangianState:
    """``state`` having counted an evaluation with goals ``g``; every ``every`` of them lambda_i
    <- max(0, lambda_i + rho g_i), and rho grows while the violation does not halve."""
    finite = [v for k, v in g.items() if k not in NO_GRADIENT and math.isfinite(v)]
    seen = state._replace(evaluations=state.evaluations + 1, worst=max([state.worst, *[max(0.0, v) for v in finite]]))
    if seen.evaluations % every:
        return seen
    lam = dict(seen.lam)
    for k, gk in g.items():
        if k not in NO_GRADIENT and math.isfinite(gk):
            lam[k] = max(0.0, lam.get(k, 0.0) + seen.rho * gk)
    rho = min(seen.rho * growth, rho_max) if seen.worst > 0.5 * seen.last_violation else seen.rho
    return seen._replace(lam=lam, rho=rho, last_violation=seen.worst, worst=0.0)


def augmented_lagrangian(
    inner: optax.GradientTransformationExtraArgs,
    rho: float = 10.0,
    every: int = 10,
    *,
    growth: float = 2.0,
    rho_max: float = 1e4,
) -> optax.GradientTransformationExtraArgs:
    """``inner`` descending the Powell-Hestenes-Rockafellar augmented Lagrangian of ``value``
    and ``goals`` (its penalty in the state: :func:`penalty_of`); restarted when L changes form."""

    def init(params) -> LagrangianState:
        return LagrangianState(inner.init(params), {}, rho, 0, math.inf, 0.0, frozenset(), 0.0, 0, 0)

    def update(updates, state: LagrangianState, params=None, *, value=0.0, goals: GoalsAt = NO_GOALS, **extra):
        pen, dpen, on = penalty(state.lam, state.rho, goals)
        seen = observe(state, goals.g, every=every, growth=growth, rho_max=rho_max)
        inner_state, resets, skipped = state.inner, state.resets, state.skipped
        if on != state.active or (seen.lam, seen.rho) != (state.lam, state.rho):  # L changed form
            skipped += not_finite_steps(inner_state)
            inner_state, resets = inner.init(params), resets + 1
        upd, inner_state = inner.update(np.asarray(updates) + dpen, inner_state, params, value=value + pen, **extra)
        return upd, seen._replace(inner=inner_state, active=on, penalty=pen, resets=resets, skipped=skipped)

    return optax.GradientTransformationExtraArgs(init, update)


def _lagrangian(state) -> LagrangianState | None:
    leaves = jax.tree.leaves(state, is_leaf=lambda x: isinstance(x, LagrangianState))
    return next((s for s in leaves if isinstance(s, LagrangianState)), None)


def penalty_of(state) -> float:
    """The augmented Lagrangian's penalty at the last update (0 without one): L = cost + this."""
    al = _lagrangian(state)
    return 0.0 if al is None else al.penalty


def restarts_of(state) -> int:
    al = _lagrangian(state)
    return 0 if al is None else al.resets


def not_finite_steps(state) -> int:
    """The steps ``apply_if_finite`` skipped, in ``state`` and in the optimiser states a
    restart replaced."""
    al = _lagrangian(state)
    inner = state if al is None else al.inner
    counts = optax.tree_utils.tree_get_all_with_path(inner, "total_notfinite")
    return sum(int(v) for _, v in counts) + (0 if al is None else al.skipped)
