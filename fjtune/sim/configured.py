"""A configured problem: what ``fjtune.load`` returns and ``fjtune.simulate`` accepts.

It bundles what one configured closed loop is: the robot, the controller, one member's
numbers, the batch-wide settings, and the validated config they were built from (typed
loosely here: the simulation layer does not import the config layer above it).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..control import Controller
from ..model.robots import Robot
from ..runtime import float64_scope
from .problem import SimParams, SimSettings, StepControl, broadcast


@dataclasses.dataclass(frozen=True)
class Problem:
    robot: Robot
    controller: Controller
    params: SimParams  # one member (no batch axis)
    settings: SimSettings
    config: Any  # the validated fjtune.config.Config
    step: StepControl = StepControl()  # how each member's step is chosen; verification

    @property
    def dtype(self) -> np.dtype:
        """The precision the config asks for (``sim.precision``)."""
        return np.dtype(self.config.sim.precision)

    def batch(self, n: int) -> SimParams:
        """The member repeated ``n`` times (vary leaves with ``replace``), in the problem's precision."""
        with float64_scope(self.dtype):
            return broadcast(self.params, n)
