"""Structured configs (validated at compose time) and their translation into numerics.

Hydra composes YAML from ``conf/`` against these dataclasses, so an unknown key or a value of
the wrong type fails before anything runs; :func:`validate` then checks every value's range and
:func:`build` turns the config into a robot, a controller and one member's parameters.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field
from typing import Any

import jax.numpy as jnp
import numpy as np
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from .errors import FjtuneError
from .model.reference import Reference
from .model.robots import ROBOTS, Robot
from .sim.problem import GAIN_NAMES, SimParams, SimSettings
from .study.config import MonteCarloConfig, SweepConfig
from .theory.config import CheckConfig
from .tune.config import TuneConfig

CONTROLLERS = ("observer", "difference")
SWITCHING = ("corrected", "blind")
PRECISIONS = ("float64", "float32")


@dataclasses.dataclass
class GainsConfig:
    k1: float = 2.0
    k2: float = 10.0
    k01: float = 20.0
    k3: float = 40.0
    k4: float = 60.0
    k02: float = 80.0


@dataclasses.dataclass
class PlantConfig:
    robot: str = "single_link"
    tau1: float = 1.0
    tau2: float = 2.0


@dataclasses.dataclass
class UncertaintyConfig:
    perturbation_scale: float = 1.0  # multiplies every time-varying perturbation amplitude
    delayed_term_scale: float = 1.0  # multiplies H1, H2
    disturbance_scale: float = 1.0  # multiplies d1, d2


@dataclasses.dataclass
class InitConfig:
    # Per joint; a scalar applies to every joint.
    q1: Any = 0.0
    q1d: Any = 0.0
    q2: Any = 0.0
    q2d: Any = 0.0
    eta10: Any = 0.0
    eta20: Any = 0.0


@dataclasses.dataclass
class ReferenceConfig:
    # qr_i = offset_i + amplitude_i sin(omega t + phase_i)
    omega: float = 1.0
    amplitude: Any = 1.0
    phase: Any = 0.0
    offset: Any = 0.0


@dataclasses.dataclass
class ControllerConfig:
    kind: str = "observer"
    sample_time: float = 1e-3  # backward-difference baseline's T


@dataclasses.dataclass
class SimConfig:
    dt: float = 1e-3
    t_end: float = 20.0
    settle: float | None = None  # None: the last half of the run
    save_every: float = 1e-3
    tau_max: float | None = None  # ring-buffer capacity; None: the configured delays
    divergence_threshold: float = 1e6
    switching: str = "corrected"
    precision: str = "float64"
    chunk_size: int | None = None  # None: from memory_budget_mb
    memory_budget_mb: float = 2048.0
    progress: bool = True


@dataclasses.dataclass
class Config:
    name: str = MISSING  # the experiment
    plant: PlantConfig = field(default_factory=PlantConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    init: InitConfig = field(default_factory=InitConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    montecarlo: MonteCarloConfig = field(default_factory=MonteCarloConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    check: CheckConfig = field(default_factory=CheckConfig)
    tune: TuneConfig = field(default_factory=TuneConfig)
    seed: int = 0


def register() -> None:
    """Register the schema with Hydra's ConfigStore (``conf/config.yaml`` extends it)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="fjtune_schema", node=Config)


# ---- validation ---------------------------------------------------------------------------


def _positive(key: str, v) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise FjtuneError(key, v, "must be a finite number > 0")


def _choice(key: str, v, allowed) -> None:
    if v not in allowed:
        raise FjtuneError(key, v, f"must be one of {', '.join(allowed)}")


def per_joint(key: str, v, n: int) -> np.ndarray:
    """A scalar or a list of n finite numbers, as an (n,) array."""
    if isinstance(v, (ListConfig, DictConfig)):
        v = OmegaConf.to_container(v)
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise FjtuneError(key, v, f"must be a number or a list of {n} numbers") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise FjtuneError(key, arr.tolist(), f"must be a number or a list of {n} numbers (n = {n})")
    if not np.all(np.isfinite(arr)):
        raise FjtuneError(key, arr.tolist(), "must be finite")
    return arr


def validate(cfg) -> Config:
    """Config object from a composed DictConfig, with every value's range checked."""
    c: Config = OmegaConf.to_object(cfg) if not isinstance(cfg, Config) else cfg
    _choice("plant.robot", c.plant.robot, tuple(ROBOTS))
    n = ROBOTS[c.plant.robot].n
    for g in GAIN_NAMES:
        _positive(f"gains.{g}", getattr(c.gains, g))
    for k in ("tau1", "tau2"):
        v = getattr(c.plant, k)
        if not (math.isfinite(v) and v >= 0):
            raise FjtuneError(f"plant.{k}", v, "must be a finite number >= 0")
    for k in ("perturbation_scale", "delayed_term_scale", "disturbance_scale"):
        v = getattr(c.uncertainty, k)
        if not (math.isfinite(v) and v >= 0):
            raise FjtuneError(f"uncertainty.{k}", v, "must be a finite number >= 0")
    for k in ("q1", "q1d", "q2", "q2d", "eta10", "eta20"):
        per_joint(f"init.{k}", getattr(c.init, k), n)
    for k in ("amplitude", "phase", "offset"):
        per_joint(f"reference.{k}", getattr(c.reference, k), n)
    if not math.isfinite(c.reference.omega):
        raise FjtuneError("reference.omega", c.reference.omega, "must be finite")
    _choice("controller.kind", c.controller.kind, CONTROLLERS)
    s = c.sim
    _positive("sim.dt", s.dt)
    _positive("sim.t_end", s.t_end)
    settings = settings_from(c)
    settings.n_steps, settings.save_stride  # raise if not multiples of dt
    if c.controller.kind == "difference":
        _positive("controller.sample_time", c.controller.sample_time)
        from .sim.problem import _ratio

        _ratio("controller.sample_time", c.controller.sample_time, s.dt)
    if s.settle is not None and not (0 <= s.settle < s.t_end):
        raise FjtuneError("sim.settle", s.settle, f"must be in [0, sim.t_end={s.t_end})")
    if s.tau_max is not None and s.tau_max < max(c.plant.tau1, c.plant.tau2):
        raise FjtuneError("sim.tau_max", s.tau_max, "must be >= plant.tau1 and plant.tau2")
    _positive("sim.divergence_threshold", s.divergence_threshold)
    _choice("sim.switching", s.switching, SWITCHING)
    _choice("sim.precision", s.precision, PRECISIONS)
    if s.chunk_size is not None and s.chunk_size < 1:
        raise FjtuneError("sim.chunk_size", s.chunk_size, "must be >= 1 (or null)")
    _positive("sim.memory_budget_mb", s.memory_budget_mb)
    if c.seed < 0:
        raise FjtuneError("seed", c.seed, "must be >= 0")
    return c


# ---- config -> numerics ---------------------------------------------------------------------


def settings_from(c: Config) -> SimSettings:
    s = c.sim
    return SimSettings(
        dt=float(s.dt),
        t_end=float(s.t_end),
        settle=None if s.settle is None else float(s.settle),
        save_every=float(s.save_every),
        tau_max=float(s.tau_max if s.tau_max is not None else max(c.plant.tau1, c.plant.tau2)),
        divergence_threshold=float(s.divergence_threshold),
        switching=s.switching,
    )


def build(c: Config) -> tuple[Robot, str, SimParams, SimSettings]:
    """(robot, controller kind, one member's parameters, batch-wide settings) from a config."""
    robot = ROBOTS[c.plant.robot]
    n = robot.n
    j = lambda key, v: jnp.asarray(per_joint(key, v, n))
    u = c.uncertainty
    params = SimParams(
        plant=robot.plant_params(
            tau=(c.plant.tau1, c.plant.tau2),
            scales=(u.perturbation_scale, u.delayed_term_scale, u.disturbance_scale),
        ),
        gains=jnp.asarray([float(getattr(c.gains, g)) for g in GAIN_NAMES]),
        x0=jnp.concatenate([j(f"init.{k}", getattr(c.init, k)) for k in ("q1", "q1d", "q2", "q2d")]),
        eta0=jnp.concatenate([j("init.eta10", c.init.eta10), j("init.eta20", c.init.eta20)]),
        ref=Reference(
            omega=jnp.asarray(float(c.reference.omega)),
            amplitude=j("reference.amplitude", c.reference.amplitude),
            phase=j("reference.phase", c.reference.phase),
            offset=j("reference.offset", c.reference.offset),
        ),
        sample_time=jnp.asarray(float(c.controller.sample_time)),
    )
    return robot, c.controller.kind, params, settings_from(c)
