"""A :class:`Robot`: the plant's structure with one robot's numbers.

Robots are data: each is a spec file (``conf/robot/NAME.yaml``, or a user's path) that
:func:`fjtune.model.spec.load_robot` reads; the paper's Examples 4.1 and 4.2 are
``single_link`` and ``two_link``. A Robot pairs the plant's functions with the nominal
parameters, the perturbations (every one written amp * sin(freq t + phase), a cosine as phase
pi/2) and the disturbance coefficients.

``ROBOTS`` (the shipped robots by name), ``SINGLE_LINK`` and ``TWO_LINK`` are looked up
through :func:`~fjtune.model.spec.load_robot` when first read.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ..runtime import host_array
from .plant import Plant, PlantParams


@dataclasses.dataclass(frozen=True)
class Robot:
    name: str
    plant: Plant
    theta0: tuple[float, ...]
    pert_amp: tuple[float, ...]
    pert_freq: tuple[float, ...]
    pert_phase: tuple[float, ...]
    dist_coef: tuple[float, ...]
    source: str = ""  # where the numbers come from
    # The A6 bound functions B11, B12, B21, B22, B23, B24, each of the state ranges
    # (x1max, x2max, x3max, x4max); None: not given, Theorem 3.1 cannot be evaluated.
    h_bounds: tuple[Callable, ...] | None = None
    workspace: tuple[tuple[float, float], ...] | None = None  # joint ranges; None: the circle
    # The controller's own model (feedforward, observer's nominal K0, J0, B0); None: the plant's.
    controller_plant: Plant | None = None
    controller_theta0: tuple[float, ...] | None = None  # its nominal values, for the record
    path: str = ""  # the spec file it was read from

    @property
    def n(self) -> int:
        return self.plant.n

    def plant_params(self, *, tau=(1.0, 2.0), scales=(1.0, 1.0, 1.0), torque_limit=math.inf) -> PlantParams:
        f = lambda v: host_array(np.asarray(v, dtype=float))
        return PlantParams(
            theta0=f(self.theta0),
            pert_amp=f(self.pert_amp),
            pert_freq=f(self.pert_freq),
            pert_phase=f(self.pert_phase),
            dist_coef=f(self.dist_coef),
            tau=f(tau),
            scales=f(scales),
            torque_limit=f(np.broadcast_to(np.asarray(torque_limit, dtype=float), (self.n,))),
        )


def __getattr__(name: str):
    """``ROBOTS``, ``SINGLE_LINK``, ``TWO_LINK``: read from the shipped specs when asked for."""
    from . import spec

    if name == "ROBOTS":
        return spec.ShippedRobots()
    if name in ("SINGLE_LINK", "TWO_LINK"):
        return spec.load_robot(name.lower())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
