"""The tuner's first stage: gains that stabilise the loop, from a start that does not.

A descent on the tracking error needs a start whose runs stay bounded: from gains that leave the
loop unstable every training draw fails, the cost is flat at the failure penalty and the
gradient is zero. Gains that fit the paper's robots need not stabilise another robot, so this
stage minimises the spectral abscissa of the loop linearised at its start
(:func:`fjtune.theory.linear.linearise`) over the tuner's log-gain box, by a shrinking random
search around the best point so far: the abscissa is not smooth in the gains where two modes
cross, and one batched Jacobian program evaluates a whole population at the cost of one
compilation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float

from ..control import Controller, ObserverController
from ..model.robots import Robot
from ..sim.params import SimParams, SimSettings, broadcast
from ..theory.linear import linearise
from .space import Space


@dataclasses.dataclass(frozen=True)
class Stabilised:
    gains: Float[np.ndarray, "6"]  # the best gains found (the start where it was already stable)
    abscissa: float  # their spectral abscissa [1/s]
    start_abscissa: float
    evaluations: int  # linearisations computed
    reached: bool  # abscissa <= target

    def record(self) -> dict:
        return {
            "start_abscissa": self.start_abscissa,
            "abscissa": self.abscissa,
            "reached": self.reached,
            "evaluations": self.evaluations,
            "gains": [float(g) for g in self.gains],
        }


def abscissae(
    robot: Robot, member: SimParams, gains: Float[np.ndarray, "P 6"], *, controller: Controller, settings: SimSettings
) -> Float[np.ndarray, " P"]:
    """The spectral abscissa of ``member``'s loop (no batch axis) at each row of ``gains``."""
    batch = broadcast(member, len(gains))
    batch = batch.replace(gains=np.asarray(gains, np.asarray(member.gains).dtype))
    out = linearise(robot, batch, controller=controller, settings=settings).abscissa
    return np.where(np.isfinite(out), out, np.inf)


def stabilise(
    robot: Robot,
    member: SimParams,
    space: Space,
    *,
    controller: Controller = ObserverController(),
    settings: SimSettings | None = None,
    target: float = -0.1,
    budget: int = 4096,
    population: int = 256,
    seed: int = 0,
    start_abscissa: float | None = None,
) -> Stabilised:
    """Gains in ``space``'s box whose linearised loop has a spectral abscissa <= ``target``.

    Each round draws ``population`` log-gains around the best point so far (normal, the spread
    a quarter of the box at first, shrunk by 0.7 after a round without progress), clipped into
    the box; frozen gains stay at their start. Stops at the target or after ``budget``
    evaluations. The draws come from ``seed`` alone: the same call gives the same gains.
    ``start_abscissa``: the start's, where the caller has it already (None: computed here)."""
    settings = settings or SimSettings()
    free = list(space.free)
    lo, hi = space.log_box
    best = np.log(space.start[free])
    start = (
        float(abscissae(robot, member, space.start[None], controller=controller, settings=settings)[0])
        if start_abscissa is None
        else float(start_abscissa)
    )
    best_value, used = start, 1
    rng = np.random.default_rng(seed)
    spread = (hi - lo) / 4
    while best_value > target and used + population <= budget:
        trial = np.clip(best + spread * rng.standard_normal((population, len(free))), lo, hi)
        gains = np.broadcast_to(space.start, (population, 6)).copy()
        gains[:, free] = np.exp(trial)
        values = abscissae(robot, member, gains, controller=controller, settings=settings)
        used += population
        i = int(np.argmin(values))
        if values[i] < best_value:
            best, best_value = trial[i], float(values[i])
        else:
            spread = 0.7 * spread
    gains = space.start.copy()
    gains[free] = np.clip(np.exp(best), space.lower[free], space.upper[free])
    return Stabilised(
        gains=gains, abscissa=best_value, start_abscissa=start, evaluations=used, reached=best_value <= target
    )
