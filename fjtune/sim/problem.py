"""A configured problem: what ``fjtune.load`` returns and ``fjtune.simulate`` accepts.

It bundles what one closed loop is: the robot, the controller, one member's numbers, the
batch-wide settings, how each member's step is chosen and the precision to compute in. It holds
no config: the config edge (``fjtune.config.problem_from``) builds it, and everything the
simulation needs is a typed field.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..control import Controller
from ..model.robots import Robot
from ..runtime import float64_scope
from .params import SimParams, SimSettings, StepControl, broadcast


@dataclasses.dataclass(frozen=True)
class Problem:
    robot: Robot
    controller: Controller
    params: SimParams  # one member (no batch axis)
    settings: SimSettings
    step: StepControl = StepControl()  # how each member's step is chosen; verification
    dtype: np.dtype = np.dtype(np.float64)  # the precision the engine computes in (``sim.precision``)

    def batch(self, n: int) -> SimParams:
        """The member repeated ``n`` times (vary leaves with ``replace``), in the problem's precision."""
        with float64_scope(self.dtype):
            return broadcast(self.params, n)
