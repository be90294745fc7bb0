"""A validated config turned into numerics: the robot, one member's parameters, the settings.

Every verb and ``fjtune.load`` read the config through here, so a key means the same thing
everywhere: ``gains.scale`` multiplies the six gains wherever gains are read, and
``montecarlo.draw`` replaces the configured plant by that Monte-Carlo draw of it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float
from omegaconf import DictConfig, ListConfig, OmegaConf

from ..control import controller_named
from ..errors import FjtuneError
from ..model.reference import Reference
from ..model.robots import Robot
from ..model.spec import load_robot
from ..runtime import float64_scope, host_array
from ..sim.montecarlo import draw
from ..sim.params import GAIN_NAMES, SimParams, SimSettings, StepControl
from ..sim.problem import Problem
from .schema import Config


def robot_of(c: Config) -> Robot:
    """The robot ``plant.robot`` names: a shipped robot's name or a spec file's path."""
    return load_robot(c.plant.robot)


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


def gains_of(c: Config) -> Float[np.ndarray, "6"]:
    """The six gains k1 k2 k01 k3 k4 k02 the config asks for: each times ``gains.scale``."""
    return np.array([float(getattr(c.gains, g)) * float(c.gains.scale) for g in GAIN_NAMES])


def delay_bounds(c: Config, drawn: bool) -> tuple[float, float]:
    """The longest tau1 and tau2 a member can have: the configured delays, or with ``drawn``
    the top of a Monte-Carlo delay range where ``montecarlo.tau1``/``tau2`` set one."""
    mc = c.montecarlo
    return tuple(
        float(max(rng) if drawn and rng is not None else tau)  # type: ignore[return-value]  # two delays
        for tau, rng in ((c.plant.tau1, mc.tau1), (c.plant.tau2, mc.tau2))
    )


def auto_step(c: Config) -> bool:
    """``sim.dt=auto``: the step is chosen per member."""
    return isinstance(c.sim.dt, str) and c.sim.dt == "auto"


def settings_from(c: Config) -> SimSettings:
    """The batch-wide settings; the delay buffer holds every delay the member may have. With
    ``sim.dt=auto`` the settings' step is the accuracy step ``sim.dt_max``: a member's own step
    replaces it (:class:`StepControl`)."""
    s = c.sim
    longest = max(delay_bounds(c, drawn=c.montecarlo.draw is not None))
    return SimSettings(
        dt=float(s.dt_max if auto_step(c) else s.dt),
        t_end=float(s.t_end),
        settle=None if s.settle is None else float(s.settle),
        save_every=float(s.save_every),
        tau_max=float(s.tau_max if s.tau_max is not None else longest),
        divergence_threshold=float(s.divergence_threshold),
        switching=s.switching,
    )


def step_control_from(c: Config, verify_default: bool = False) -> StepControl:
    """How each member's step is chosen and its verdict checked: ``sim.dt`` (auto or a number),
    ``sim.verify`` (null: ``verify_default``, the verb's) and the refinement keys."""
    s = c.sim
    verify = verify_default if s.verify is None else bool(s.verify)
    # auto steps are grid / m: they divide save_every (and the baseline's sampling interval)
    grid = min(s.save_every, c.controller.sample_time) if c.controller.kind == "difference" else s.save_every
    return StepControl(
        auto=auto_step(c),
        dt_max=float(s.dt_max),
        grid=float(grid),
        safety=float(s.stability_safety),
        verify=verify,
        refine_factor=s.refine_factor,
        refine_levels=s.refine_levels,
        sample_fraction=float(s.verify_fraction),
        rtol=float(s.verify_rtol),
        thin_margin=float(s.thin_margin),
    )


def torque_limit_of(c: Config) -> Float[np.ndarray, " n"]:
    """``plant.torque_limit`` per joint (inf: no limit)."""
    n = robot_of(c).n
    v = c.plant.torque_limit
    return np.full(n, np.inf) if v is None else per_joint("plant.torque_limit", v, n)


PLANT_NUMBERS = ("pert_amp", "pert_freq", "pert_phase", "dist_coef")  # plant.* keys: the example's when null


def plant_numbers(c: Config) -> dict[str, Float[np.ndarray, " k"]]:
    """The ``plant.pert_amp`` ... ``plant.dist_coef`` keys that are set, each checked: one
    finite number per physical parameter (the robot's ``param_names``) or per coefficient."""
    robot = robot_of(c)
    out = {}
    for name in PLANT_NUMBERS:
        v = getattr(c.plant, name)
        if v is None:
            continue
        size = len(getattr(robot, name))
        what = (
            f"{size} numbers, one per parameter {' '.join(robot.plant.param_names)}"
            if name != "dist_coef"
            else f"{size} disturbance coefficients"
        )
        if isinstance(v, (ListConfig, DictConfig)):
            v = OmegaConf.to_container(v)
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (size,) or not np.all(np.isfinite(arr)):
            raise FjtuneError(f"plant.{name}", v, f"must be a list of {what} (null: the example's)")
        out[name] = arr
    return out


def params_from(c: Config) -> SimParams:
    """One member's parameters: the configured plant, or its draw ``montecarlo.draw`` (drawn
    exactly as a sweep's sample with that draw, from ``seed`` and the ``montecarlo`` ranges)."""
    robot = robot_of(c)
    n = robot.n
    j = lambda key, v: per_joint(key, v, n)
    u = c.uncertainty
    plant = robot.plant_params(
        tau=(c.plant.tau1, c.plant.tau2),
        scales=(u.perturbation_scale, u.delayed_term_scale, u.disturbance_scale),
        torque_limit=torque_limit_of(c),
    )
    params = SimParams(
        plant=plant.replace(**{k: host_array(v) for k, v in plant_numbers(c).items()}),
        gains=host_array(gains_of(c)),
        x0=host_array(np.concatenate([j(f"init.{k}", getattr(c.init, k)) for k in ("q1", "q1d", "q2", "q2d")])),
        eta0=host_array(np.concatenate([j("init.eta10", c.init.eta10), j("init.eta20", c.init.eta20)])),
        ref=Reference(
            omega=jnp.asarray(float(c.reference.omega)),
            amplitude=host_array(j("reference.amplitude", c.reference.amplitude)),
            phase=host_array(j("reference.phase", c.reference.phase)),
            offset=host_array(j("reference.offset", c.reference.offset)),
        ),
        sample_time=jnp.asarray(float(c.controller.sample_time)),
    )
    if u.stiffness_scale != 1.0:  # the leaf only where it is set: every other member's pytree is unchanged
        params = params.replace(plant=params.plant.replace(stiffness_scale=jnp.asarray(float(u.stiffness_scale))))
    if c.montecarlo.draw is None:
        return params
    drawn = draw(params, c.montecarlo, c.seed, np.array([c.montecarlo.draw]))
    return jax.tree.map(lambda a: a[0], drawn)


def problem_from(c: Config) -> Problem:
    """The :class:`Problem` of a validated config (numbers made in its ``sim.precision``)."""
    with float64_scope(c.sim.precision):
        return Problem(
            robot=robot_of(c),
            controller=controller_named(c.controller.kind),
            params=params_from(c),
            settings=settings_from(c),
            step=step_control_from(c),
            dtype=np.dtype(c.sim.precision),
        )
