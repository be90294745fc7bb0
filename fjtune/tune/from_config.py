"""The tuner's config edge: ``tune.*`` (a :class:`~fjtune.config.schema.TuneConfig`) into the
typed parts the library takes (:class:`.tuning.Tuning`), checked once, with errors that name
the config's keys (``tune.lr``) where the library names its arguments (``optimiser.lr``); the
training and held-out draws, the training runs' settings, the adversary and Theorem 3.1's
verdicts of a configured experiment. The rest of :mod:`fjtune.tune` never reads the config.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..config import Config, robot_of, settings_from
from ..config.schema import TuneConfig
from ..errors import FjtuneError
from ..sim.montecarlo import draw
from ..sim.params import GAIN_NAMES, SimParams, SimSettings
from ..sim.problem import Problem
from ..sim.uncertainty import box_from
from ..theory import CONDITION_NAMES, bounds_from_config, evaluate, theory_unavailable
from ..theory.certificate import constants_of
from ..worst.from_config import validate as validate_worst
from ..worst.from_config import worst_case_of
from .adversary import Adversary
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


def theorem_beside(cfg: Config, gains: dict[str, np.ndarray]) -> dict[str, dict]:
    """Theorem 3.1's check for each gain set (the configured free constants and delta mode):
    certified, the chain's smallest ratio (certified iff > 1) and the conditions that fail; on a
    robot whose spec gives no h_bounds, certified None and why (the bounds are not computed)."""
    why = theory_unavailable(robot_of(cfg))
    if why is not None:
        return {label: {"certified": None, "min_ratio": None, "failing": [], "note": why} for label in gains}
    bounds = bounds_from_config(cfg)
    c = constants_of(cfg)
    out = {}
    for label, k in gains.items():
        r = evaluate(bounds, jnp.asarray(k, float), c, delta_mode=cfg.check.delta_mode, verbatim=cfg.check.verbatim)
        ratios = np.asarray(r.ratios)
        out[label] = {
            "certified": bool(r.certified),
            "min_ratio": float(r.min_ratio),
            "failing": [n for n, x in zip(CONDITION_NAMES, ratios) if not x > 1],
            "ratios": dict(zip(CONDITION_NAMES, map(float, ratios))),
            "mu": float(r.mu) if bool(r.certified) else None,
        }
    return out


def check_adversary(cfg: Config, problem: Problem) -> None:
    """tune.adversary_* and the worst.* keys the adversary uses (FjtuneError on bad input)."""
    t = cfg.tune
    for key in ("adversary_every", "adversary_iterations"):
        v = getattr(t, key)
        if not (isinstance(v, int) and v >= 1):
            raise FjtuneError(f"tune.{key}", v, "must be an integer >= 1")
    validate_worst(cfg, problem)


def adversary_from(cfg: Config, problem: Problem, settings: SimSettings) -> Adversary | None:
    """The adversary of ``tune.adversary`` (None when off)."""
    if not cfg.tune.adversary:
        return None
    w, t = cfg.worst, cfg.tune
    return Adversary(
        problem.robot,
        problem.controller,
        settings,
        problem.params,
        box_from(problem.robot, problem.params, cfg.montecarlo),
        w.measure,
        t.adversary_every,
        t.adversary_iterations,
        w.starts,
        w.directions,
        w.step,
        w.fd_step,
        w.power,
        float(w.save_every),
        cfg.seed,
    )


def worst_cases(cfg: Config, problem: Problem, designs: dict[str, np.ndarray]) -> dict[str, dict]:
    """The worst case searched against each design's gains (the held-out record's): its
    measures, where it came from and the Monte-Carlo maximum of the first batch."""
    out = {}
    for label, gains in designs.items():
        wc = worst_case_of(cfg, problem, gains=np.asarray(gains, float), compare=False)
        out[label] = {
            "measures": wc.metrics,
            "source": wc.source,
            "numbers": wc.numbers,
            "first_batch_max": wc.montecarlo["first_batch"]["max"],
            "compute": wc.compute,
        }
    return out
