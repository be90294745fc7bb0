"""The tuner's config edge: ``tune.*`` (a :class:`~fjtune.config.schema.TuneConfig`) into the
typed parts the library takes (:class:`.tuning.Tuning`), checked once, with errors that name
the config's keys (``tune.lr``) where the library names its arguments (``optimiser.lr``).
The rest of :mod:`fjtune.tune` never reads the config.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from jaxtyping import Float

from ..config.schema import TuneConfig
from ..errors import FjtuneError
from ..sim.params import GAIN_NAMES
from .goals import Goals
from .loop import Optimiser
from .objective import ERRORS, Objective
from .space import Space
from .tuning import Tuning

# The library's argument -> the config's key, where the two differ in more than the prefix.
_KEYS = {"optimiser.name": "tune.optimizer", "tuning.gradient": "tune.gradient", "tuning.chunk_size": "tune.chunk_size"}


def config_key(key: str) -> str:
    """The ``tune.*`` key of a library argument's name (``optimiser.lr`` -> ``tune.lr``)."""
    return _KEYS.get(key, "tune." + key.split(".", 1)[-1])


def _named_by_config(build):
    """``build()``, its FjtuneError re-raised with the config's key."""
    try:
        return build()
    except FjtuneError as e:
        raise FjtuneError(config_key(e.key), e.value, e.allowed) from None


def optimiser_from(t: TuneConfig, steps: int | None = None) -> Optimiser:
    """The optimiser of ``t`` (``steps``: instead of ``tune.steps``)."""
    return _named_by_config(
        lambda: Optimiser(
            name=t.optimizer,
            lr=t.lr,
            clip_norm=t.clip_norm,
            max_bad_steps=t.max_bad_steps,
            steps=t.steps if steps is None else steps,
            patience=t.patience,
            min_delta=t.min_delta,
            goal_method=t.goal_method,
            al_rho=t.al_rho,
            al_every=t.al_every,
        )
    )


def tuning_from(
    t: TuneConfig, default_start: Float[np.ndarray, "6"], *, start=None, steps: int | None = None
) -> Tuning:
    """Every part of ``t``: the space around ``tune.start`` (else ``start``, clipped into the
    box, else ``default_start``: the training batch's gains), the objective, the goals and the
    optimiser (``steps``: instead of ``tune.steps``)."""
    space = space_from(t, np.asarray(default_start if start is None else start, float))
    if start is not None and t.start is None:
        space = dataclasses.replace(space, start=np.clip(np.asarray(start, float), space.lower, space.upper))
    objective = objective_from(t)
    goals = goals_from(t)
    optimiser = optimiser_from(t, steps)
    return _named_by_config(
        lambda: Tuning(
            space=space,
            objective=objective,
            goals=goals,
            optimiser=optimiser,
            normalize=t.normalize,
            gradient=t.gradient,
            chunk_size=t.chunk_size,
        )
    )


def _six(key: str, v) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (6,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise FjtuneError(key, v, f"must be six finite numbers > 0, for {' '.join(GAIN_NAMES)}")
    return arr


def _factor(key: str, v: float, lo: float, hi: float) -> float:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and lo < v < hi):
        raise FjtuneError(key, v, f"must be a finite number in ({lo}, {hi})")
    return float(v)


def space_from(cfg: TuneConfig, default_start: Float[np.ndarray, "6"]) -> Space:
    """The box and the free gains of ``cfg``; FjtuneError for a box that is empty or misses the start."""
    start = _six("tune.start", cfg.start) if cfg.start is not None else np.asarray(default_start, float)
    lower = (
        _six("tune.lower", cfg.lower)
        if cfg.lower is not None
        else start * _factor("tune.lower_factor", cfg.lower_factor, 0.0, 1.0)
    )
    upper = (
        _six("tune.upper", cfg.upper)
        if cfg.upper is not None
        else start * _factor("tune.upper_factor", cfg.upper_factor, 1.0, math.inf)
    )
    for i, g in enumerate(GAIN_NAMES):
        if not lower[i] < upper[i]:
            raise FjtuneError("tune.lower", list(lower), f"must be < tune.upper={list(upper)} ({g})")
        if not lower[i] <= start[i] <= upper[i]:
            raise FjtuneError("tune.start", list(start), f"{g}={start[i]} outside [{lower[i]}, {upper[i]}]")
    unknown = [g for g in cfg.freeze if g not in GAIN_NAMES]
    if unknown:
        raise FjtuneError("tune.freeze", list(cfg.freeze), f"names must be among {', '.join(GAIN_NAMES)}")
    free = tuple(i for i, g in enumerate(GAIN_NAMES) if g not in cfg.freeze)
    if not free:
        raise FjtuneError("tune.freeze", list(cfg.freeze), "leaves no gain to tune")
    return Space(start=start, lower=lower, upper=upper, free=free)


def objective_from(cfg: TuneConfig) -> Objective:
    """The (unnormalised) objective of ``cfg``; FjtuneError for an unknown or out-of-range term."""
    if cfg.error not in ERRORS:
        raise FjtuneError("tune.error", cfg.error, f"must be one of {', '.join(ERRORS)}")
    if not (math.isfinite(cfg.torque_weight) and cfg.torque_weight >= 0):
        raise FjtuneError("tune.torque_weight", cfg.torque_weight, "must be a finite number >= 0")
    if not 0 <= cfg.cvar_alpha < 1:
        raise FjtuneError("tune.cvar_alpha", cfg.cvar_alpha, "must be in [0, 1) (0: the mean)")
    if not (math.isfinite(cfg.failure_penalty) and cfg.failure_penalty > 0):
        raise FjtuneError("tune.failure_penalty", cfg.failure_penalty, "must be a finite number > 0")
    return Objective(
        error=cfg.error,
        torque_weight=float(cfg.torque_weight),
        cvar_alpha=float(cfg.cvar_alpha),
        failure_penalty=float(cfg.failure_penalty),
    )


def goals_from(cfg: TuneConfig) -> Goals:
    """The hard goals of a TuneConfig; FjtuneError for a limit (or delay factor) <= 0 or not finite."""
    for key in ("peak_torque_max", "rms_torque_max"):
        v = getattr(cfg, key)
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise FjtuneError(f"tune.{key}", v, "must be a finite number > 0 (or null: no such goal)")
    v = cfg.failure_rate_max
    if v is not None and not (isinstance(v, (int, float)) and 0 <= v < 1):
        raise FjtuneError("tune.failure_rate_max", v, "must be in [0, 1) (or null: no such goal)")
    v = cfg.delay_margin_min
    if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise FjtuneError(
            "tune.delay_margin_min", v, "must be a finite factor > 0 on both delays (or null: no such goal)"
        )
    if not 0 <= cfg.goal_margin < 1:
        raise FjtuneError("tune.goal_margin", cfg.goal_margin, "must be in [0, 1)")
    return Goals(
        peak_torque_max=cfg.peak_torque_max,
        rms_torque_max=cfg.rms_torque_max,
        failure_rate_max=cfg.failure_rate_max,
        delay_margin_min=None if v is None else float(v),
        margin=float(cfg.goal_margin),
    )
