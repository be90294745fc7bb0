"""Every value's range, checked before anything runs: bad input is one FjtuneError naming the
key, the value and what is allowed.

The schema (:mod:`.schema`) already fixed the keys and the types; this checks the numbers of
the sections every verb reads (the verbs check their own sections in ``fjtune.verbs``).
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from omegaconf import OmegaConf

from ..control import CONTROLLERS
from ..errors import FjtuneError
from ..sim.params import GAIN_NAMES, whole_steps
from .numerics import auto_step, delay_bounds, gains_of, per_joint, plant_numbers, robot_of, settings_from
from .schema import Config

SWITCHING = ("corrected", "blind")
PRECISIONS = ("float64", "float32")


def require_positive(key: str, v) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise FjtuneError(key, v, "must be a finite number > 0")


def require_choice(key: str, v, allowed) -> None:
    if v not in allowed:
        raise FjtuneError(key, v, f"must be one of {', '.join(allowed)}")


def _nonnegative(key: str, v) -> None:
    if not (math.isfinite(v) and v >= 0):
        raise FjtuneError(key, v, "must be a finite number >= 0")


def _range(key: str, v, least: float = -math.inf) -> None:
    """[lo, hi], finite, with least <= lo <= hi."""
    if not (len(v) == 2 and all(math.isfinite(x) for x in v) and least <= v[0] <= v[1]):
        floor = f"{least:g} <= " if math.isfinite(least) else ""
        raise FjtuneError(key, list(v), f"must be [lo, hi] with {floor}lo <= hi, both finite")


def _montecarlo(c: Config) -> None:
    mc = c.montecarlo
    for k in ("amp_factor", "freq_factor", "dist_factor"):
        _range(f"montecarlo.{k}", getattr(mc, k))
    for k in ("tau1", "tau2"):
        if getattr(mc, k) is not None:
            _range(f"montecarlo.{k}", getattr(mc, k), least=0.0)
    for k in ("phase_jitter", "init_offset"):
        _nonnegative(f"montecarlo.{k}", getattr(mc, k))
    if mc.draw is not None and mc.draw < 0:
        raise FjtuneError("montecarlo.draw", mc.draw, "must be a draw index >= 0 (or null: no draw)")


def _step(c: Config) -> None:
    """sim.dt (auto or a step), the auto step's keys and the verification keys."""
    s = c.sim
    if isinstance(s.dt, str):
        if s.dt != "auto":
            raise FjtuneError("sim.dt", s.dt, "must be auto or a finite number > 0")
        require_positive("sim.save_every", s.save_every)
        require_positive("sim.dt_max", s.dt_max)
        k = s.t_end / s.save_every
        if abs(k - round(k)) > 1e-6 * max(1.0, k):  # every auto step divides save_every, so t_end
            raise FjtuneError(
                "sim.save_every",
                s.save_every,
                f"must divide sim.t_end={s.t_end} with sim.dt=auto (each member's step is save_every / m)",
            )
    else:
        require_positive("sim.dt", s.dt)
    if s.verify is not None and not isinstance(s.verify, bool):
        raise FjtuneError("sim.verify", s.verify, "must be true, false or null (the verb's default)")
    if not (isinstance(s.verify_fraction, (int, float)) and 0 <= s.verify_fraction <= 1):
        raise FjtuneError("sim.verify_fraction", s.verify_fraction, "must be in [0, 1]")
    if not (isinstance(s.refine_factor, int) and s.refine_factor >= 2):
        raise FjtuneError("sim.refine_factor", s.refine_factor, "must be an integer >= 2")
    if not (isinstance(s.refine_levels, int) and s.refine_levels >= 1):
        raise FjtuneError("sim.refine_levels", s.refine_levels, "must be an integer >= 1")
    require_positive("sim.verify_rtol", s.verify_rtol)
    require_positive("sim.thin_margin", s.thin_margin)
    if not (isinstance(s.stability_safety, (int, float)) and 0 < s.stability_safety <= 1):
        raise FjtuneError("sim.stability_safety", s.stability_safety, "must be in (0, 1]")


def _margin(c: Config) -> None:
    """The margin section's numbers (fjtune.study.margin checks that the draws can decide)."""
    m = c.margin
    for k in ("start", "stop", "max_factor", "rtol"):
        require_positive(f"margin.{k}", getattr(m, k))
    if not m.stop > m.start:
        raise FjtuneError("margin.stop", m.stop, f"must be > margin.start={m.start} (the first batch spans them)")
    if m.max_factor < m.stop:
        raise FjtuneError("margin.max_factor", m.max_factor, f"must be >= margin.stop={m.stop}")
    for k, least in (("draws", 1), ("batch", 2), ("rounds", 1), ("looks", 1)):
        if getattr(m, k) < least:
            raise FjtuneError(f"margin.{k}", getattr(m, k), f"must be an integer >= {least}")
    if m.looks > m.draws:
        raise FjtuneError("margin.looks", m.looks, f"must be <= margin.draws={m.draws}: each look draws at least one")
    if m.bound_max is not None:
        require_positive("margin.bound_max", m.bound_max)


def validate(cfg) -> Config:
    """Config object from a composed DictConfig, with every value's range checked."""
    c: Config = cast(Config, OmegaConf.to_object(cfg)) if not isinstance(cfg, Config) else cfg
    n = robot_of(c).n
    for g in (*GAIN_NAMES, "scale"):
        require_positive(f"gains.{g}", getattr(c.gains, g))
    if not np.all(np.isfinite(gains_of(c))):
        raise FjtuneError("gains.scale", c.gains.scale, "makes a gain overflow: gains times scale must be finite")
    for k in ("tau1", "tau2"):
        _nonnegative(f"plant.{k}", getattr(c.plant, k))
    plant_numbers(c)
    for k in ("perturbation_scale", "delayed_term_scale", "disturbance_scale"):
        _nonnegative(f"uncertainty.{k}", getattr(c.uncertainty, k))
    require_positive("uncertainty.stiffness_scale", c.uncertainty.stiffness_scale)
    for k in ("q1", "q1d", "q2", "q2d", "eta10", "eta20"):
        per_joint(f"init.{k}", getattr(c.init, k), n)
    for k in ("amplitude", "phase", "offset"):
        per_joint(f"reference.{k}", getattr(c.reference, k), n)
    if not math.isfinite(c.reference.omega):
        raise FjtuneError("reference.omega", c.reference.omega, "must be finite")
    require_choice("controller.kind", c.controller.kind, tuple(CONTROLLERS))
    _montecarlo(c)
    s = c.sim
    require_positive("sim.t_end", s.t_end)  # before the step checks, which divide by them
    require_positive("sim.save_every", s.save_every)
    _step(c)
    settings = settings_from(c)
    settings.n_steps, settings.save_stride  # raise if not multiples of dt  # noqa: B018
    if c.controller.kind == "difference":
        require_positive("controller.sample_time", c.controller.sample_time)
        if auto_step(c):  # every auto step divides the grid min(save_every, sample_time)
            lo, hi = sorted((c.controller.sample_time, s.save_every))
            whole_steps("controller.sample_time", hi, lo)
        else:
            whole_steps("controller.sample_time", c.controller.sample_time, s.dt)
    if c.plant.torque_limit is not None:
        limit = per_joint("plant.torque_limit", c.plant.torque_limit, n)
        if not np.all(limit > 0):
            raise FjtuneError("plant.torque_limit", limit.tolist(), "must be > 0 and finite (null: no limit)")
    if s.settle is not None and not (0 <= s.settle < s.t_end):
        raise FjtuneError("sim.settle", s.settle, f"must be in [0, sim.t_end={s.t_end})")
    longest = max(delay_bounds(c, drawn=c.montecarlo.draw is not None))
    if s.tau_max is not None and s.tau_max < longest:
        raise FjtuneError(
            "sim.tau_max",
            s.tau_max,
            f"must be >= every delay of the run ({longest:g}: plant.tau1 "
            "and plant.tau2, or with montecarlo.draw the top of montecarlo.tau1/tau2)",
        )
    require_positive("sim.divergence_threshold", s.divergence_threshold)
    require_choice("sim.switching", s.switching, SWITCHING)
    require_choice("sim.precision", s.precision, PRECISIONS)
    if s.chunk_size is not None and s.chunk_size < 1:
        raise FjtuneError("sim.chunk_size", s.chunk_size, "must be >= 1 (or null)")
    require_positive("sim.memory_budget_mb", s.memory_budget_mb)
    if c.seed < 0:
        raise FjtuneError("seed", c.seed, "must be >= 0")
    _margin(c)
    return c
