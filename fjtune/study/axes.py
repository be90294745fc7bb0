"""The config keys a sweep may vary, and how each one sets a batch of parameters.

Only per-member numbers can be swept (changing them never recompiles); keys that are batch-wide
settings (``sim.dt``, ``sim.t_end``, ...) or structure (``plant.robot``) cannot.

``gains.scale`` multiplies all six gains and is applied after the single-gain axes, so a spec
with both ``gains.k2`` and ``gains.scale`` sweeps k2 / k1 (the ratio) and the overall scale. The
experiment's member already has the config's ``gains.scale`` in its gains, so the axis multiplies
on top of it (the factor simulated is gains.scale times the axis value), and a single-gain axis
sets that config key, so the gain simulated is the axis value times gains.scale (see
:func:`fjtune.study.samples.sample_params`); the sample table records the gains simulated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..config import Config
from ..sim.params import GAIN_NAMES, SimParams

Setter = Callable[[SimParams, Float[Array, " B"]], SimParams]


def _gain(j: int) -> Setter:
    return lambda p, v: p.replace(gains=p.gains.at[:, j].set(v))


def _tau(j: int) -> Setter:
    return lambda p, v: p.replace(plant=p.plant.replace(tau=p.plant.tau.at[:, j].set(v)))


def _scale(j: int) -> Setter:
    return lambda p, v: p.replace(plant=p.plant.replace(scales=p.plant.scales.at[:, j].set(v)))


# In the order they are applied (gains.scale after the single gains).
SETTERS: dict[str, Setter] = {
    **{f"gains.{g}": _gain(j) for j, g in enumerate(GAIN_NAMES)},
    "gains.scale": lambda p, v: p.replace(gains=p.gains * v[:, None]),
    "plant.tau1": _tau(0),
    "plant.tau2": _tau(1),
    "uncertainty.perturbation_scale": _scale(0),
    "uncertainty.delayed_term_scale": _scale(1),
    "uncertainty.disturbance_scale": _scale(2),
    "uncertainty.stiffness_scale": lambda p, v: p.replace(plant=p.plant.replace(stiffness_scale=v)),
    "reference.omega": lambda p, v: p.replace(ref=dataclasses.replace(p.ref, omega=v)),
    "controller.sample_time": lambda p, v: p.replace(sample_time=v),
    # the same limit on every joint (a per-joint limit is a config value, not an axis)
    "plant.torque_limit": lambda p, v: p.replace(
        plant=p.plant.replace(torque_limit=jnp.broadcast_to(v[:, None], p.plant.torque_limit.shape))
    ),
}
KEYS = tuple(SETTERS)
SINGLE_GAINS = tuple(f"gains.{g}" for g in GAIN_NAMES)


def set_axes(params: SimParams, values: dict[str, Float[Array, " B"]]) -> SimParams:
    """A batch with each swept key set to its per-member values."""
    for key in KEYS:
        if key in values:
            params = SETTERS[key](params, values[key])
    return params


def with_value(cfg: Config, key: str, value: float) -> Config:
    """The config with one swept key set (to range-check a value with fjtune.config.validate)."""
    section, name = key.split(".")
    if key == "gains.scale":  # on top of the config's own scale
        value = cfg.gains.scale * value
    return dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **{name: value})})
