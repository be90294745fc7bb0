"""The closed loop linearised about its start: does the design stabilise the robot at all?

Theorem 3.1's conditions are sufficient and often far from necessary; before them a user wants
to know whether the gains stabilise the loop locally. The Jacobian here is the one the step
control already takes (:meth:`fjtune.sim.engine.Engine.start_jacobians`): d(dy/dt)/dy of the
whole closed loop (plant and controller states) at t = 0, with the delayed forces H1, H2, the
switching signals and theta held at their start values. It is the linearisation of the
delay-free part of the loop, so it says nothing about stability lost to the delays (a margin
study does, ``python -m fjtune margin``); a positive spectral abscissa means that the loop is
locally unstable even before the delays act.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Complex, Float

from ..control import Controller, ObserverController
from ..model.robots import Robot
from ..sim.engine import Engine
from ..sim.params import SimParams, SimSettings, batch_size


def state_names(n: int, size: int) -> list[str]:
    """Names of the closed loop's state rows (:meth:`fjtune.sim.closed_loop.State.rows`):
    link angle q1, its rate q1d, motor angle q2, its rate q2d per joint, then the controller's."""
    plant = [f"{name}[{i}]" for name in ("q1", "q1d", "q2", "q2d") for i in range(n)]
    return plant + [f"controller[{k}]" for k in range(size - len(plant))]


@dataclasses.dataclass(frozen=True)
class Linearisation:
    """The spectrum of each member's closed loop at its start."""

    eigenvalues: Complex[np.ndarray, "B S"]  # sorted by real part, largest first
    abscissa: Float[np.ndarray, " B"]  # the spectral abscissa: max real part (< 0: locally stable)
    dominant: list[list[tuple[str, float]]]  # per member, the states of the rightmost mode by weight
    names: list[str]  # the state rows' names

    def member(self, i: int = 0) -> dict:
        """Member ``i`` as plain data (check.json)."""
        eig = self.eigenvalues[i]
        return {
            "spectral_abscissa": float(self.abscissa[i]),
            "locally_stable": bool(self.abscissa[i] < 0),
            "rightmost": [[float(e.real), float(e.imag)] for e in eig[:4]],
            "dominant_states": [[name, w] for name, w in self.dominant[i]],
        }


def _dominant(w: Complex[np.ndarray, " S"], v: Complex[np.ndarray, "S S"], names: list[str], top: int) -> list:
    """The states that carry the rightmost mode: its eigenvector's entries by magnitude,
    normalised to sum 1 (the largest ``top``)."""
    mode = np.abs(v[:, int(np.argmax(w.real))])
    weight = mode / mode.sum()
    order = np.argsort(-weight, kind="stable")[:top]
    return [(names[j], round(float(weight[j]), 4)) for j in order]


def linearise(
    robot: Robot,
    params: SimParams,
    *,
    controller: Controller = ObserverController(),
    settings: SimSettings | None = None,
    top: int = 4,
) -> Linearisation:
    """The closed loop of every member of ``params`` (leading batch axis) linearised at t = 0."""
    jac = Engine(robot, controller, settings or SimSettings()).start_jacobians(params, 0)[0]  # (B, S, S)
    B, S = batch_size(params), jac.shape[-1]
    names = state_names(robot.n, S)
    # one decomposition for the spectrum and the modes; a member that failed (non-finite) has neither
    ok = np.all(np.isfinite(jac), axis=(-2, -1))
    eig = np.full((B, S), np.nan + 0j)
    dominant: list[list[tuple[str, float]]] = [[] for _ in range(B)]
    if ok.any():
        w, v = np.linalg.eig(jac[ok])
        eig[ok] = w
        for i, wi, vi in zip(np.flatnonzero(ok), w, v):
            dominant[i] = _dominant(wi, vi, names, top)
    eig = np.take_along_axis(eig, np.argsort(-eig.real, axis=-1, kind="stable"), axis=-1)
    return Linearisation(eigenvalues=eig, abscissa=eig[:, 0].real, dominant=dominant, names=names)
