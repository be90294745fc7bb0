"""What :func:`fjtune.tune.tune` descends, as one typed object: the search space, the objective,
the hard goals, the optimiser, and how the training runs' gradients are computed.

Each part is a small frozen dataclass checked when built (library errors name the argument,
``optimiser.lr``, ``tuning.gradient``); the config edge (:func:`.from_config.tuning_from`)
builds them from ``tune.*`` and names the config's keys instead.
"""

from __future__ import annotations

import dataclasses

from ..errors import FjtuneError
from .goals import Goals
from .loop import Optimiser
from .objective import Objective
from .sensitivity import GRADIENTS
from .space import Space


@dataclasses.dataclass(frozen=True)
class Tuning:
    space: Space  # the free gains in log space and their box
    objective: Objective  # unnormalised; ``normalize``: scaled by its terms at the start
    goals: Goals = Goals()  # hard limits (none imposed by default)
    optimiser: Optimiser = Optimiser()
    normalize: bool = True  # divide both terms by their training means at the start gains
    gradient: str = "sensitivity"  # a key of fjtune.tune.sensitivity.GRADIENTS
    chunk_size: int | None = None  # training members per compiled call; None: from the memory budget

    def __post_init__(self):
        if self.gradient not in GRADIENTS:
            raise FjtuneError("tuning.gradient", self.gradient, f"must be one of {', '.join(GRADIENTS)}")
        if self.chunk_size is not None and self.chunk_size < 1:
            raise FjtuneError("tuning.chunk_size", self.chunk_size, "must be >= 1 (or null)")

    def replace(self, **kw) -> Tuning:
        return dataclasses.replace(self, **kw)
