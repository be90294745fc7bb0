"""The training runs of the tuner, kept honest about the integrator.

As the gains move, the closed loop stiffens, and a training run at a fixed step can fail for
the integrator's sake, not the controller's. So before each evaluation the training members'
stiffness at the current gains sets the step (the largest grid/m step with every member's
margin >= 1/safety, as ``sim.dt=auto`` does), and every member that fails at that step is
re-run forward at step/refine_factor: a failure that does not repeat there is numerical; the
member then counts with its measures from the finer run and no gradient, and only failures
confirmed at both steps pay the failure penalty.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..control import Controller
from ..model.robots import Robot
from ..sim import stability
from ..sim.engine import Engine, _take
from ..sim.params import SimParams, SimSettings, StepControl, with_gains
from ..sim.status import Status
from .sensitivity import Sensitivity, sensitivity_fn


@dataclasses.dataclass
class Trainer:
    """theta -> (Sensitivity of the training batch, what the numerics did) at a stable step."""

    robot: Robot
    controller: Controller
    settings: SimSettings  # the training runs' (their dt: the accuracy step)
    step: StepControl
    train: SimParams  # the training batch; its gains supply the frozen ones
    free: tuple[int, ...]
    gains_of: Callable  # theta -> all six gains
    chunk_size: int
    gradient: str = "sensitivity"

    def __post_init__(self) -> None:
        self._fns: dict[float, Callable] = {}
        self._engine = Engine(self.robot, self.controller, self.settings, chunk_size=self.chunk_size)

    def step_at(self, gains) -> float:
        """The training step for ``gains``: the accuracy step unless some member's stability
        needs a smaller one (one step for the batch: one program per step)."""
        stable = self._engine.start_stiffness(with_gains(self.train, gains), self.step.jac_points)
        grid = self.step.grid or self.settings.save_every
        return float(np.min(stability.step_for(stable, self.settings.dt, grid, self.step.safety)))

    def _fn(self, dt: float):
        if dt not in self._fns:  # steps within a few halvings of the accuracy step share a program
            self._fns[dt] = sensitivity_fn(
                self.robot,
                self.controller,
                self.settings,
                self.train,
                self.free,
                self.chunk_size,
                gradient=self.gradient,
                dt=dt,
            )
        return self._fns[dt]

    def __call__(self, theta) -> tuple[Sensitivity, dict]:
        gains = np.asarray(self.gains_of(theta))
        dt = self.step_at(gains)
        return self._verified(self._fn(dt)(theta), gains, dt)

    def forward(self, theta) -> tuple[Sensitivity, dict]:
        """The same evaluation without the derivatives (zero): one forward run of the batch at
        the same step with the same verification of failures, what a gradient-free search pays
        for the tuner's objective at ``theta``."""
        gains = np.asarray(self.gains_of(theta))
        dt = self.step_at(gains)
        met, _, _ = self._engine.run(with_gains(self.train, gains), dt)
        zero = np.zeros((len(met["status"]), len(self.free)))
        s = Sensitivity(
            rms_error=met["rms_error"],
            rms_torque=met["rms_torque"],
            smooth_peak=met["smooth_peak"],
            peak_torque=met["peak_torque"],
            ok=Status.is_ok(met["status"]),
            d_rms_error=zero,  # type: ignore[arg-type]  # numpy leaves
            d_rms_torque=zero,  # type: ignore[arg-type]
            d_smooth_peak=zero,  # type: ignore[arg-type]
        )  # type: ignore[arg-type]
        return self._verified(s, gains, dt)

    def _verified(self, s: Sensitivity, gains, dt: float) -> tuple[Sensitivity, dict]:
        """``s`` with its failures re-run at dt/refine_factor: those that do not repeat are numerical."""
        failed = np.flatnonzero(~np.asarray(s.ok))
        numerical = np.zeros(0, int)
        if len(failed):
            finer, _, _ = self._engine.run(with_gains(_take(self.train, failed), gains), dt / self.step.refine_factor)
            numerical = failed[Status.is_ok(finer["status"])]
            if len(numerical):
                keep = Status.is_ok(finer["status"])
                s = _with_refined(s, numerical, {k: np.asarray(v)[keep] for k, v in finer.items()})
        info = {"dt": dt, "failures": int(len(failed) - len(numerical)), "numerical_failures": int(len(numerical))}
        return s, info


def _with_refined(s: Sensitivity, idx: np.ndarray, finer: dict) -> Sensitivity:
    """``s`` with members ``idx`` ok, their measures from the finer run and no gradient."""
    put = lambda a, v: _set(a, idx, v)
    return Sensitivity(
        rms_error=put(s.rms_error, finer["rms_error"]),
        rms_torque=put(s.rms_torque, finer["rms_torque"]),
        smooth_peak=put(s.smooth_peak, finer["smooth_peak"]),
        peak_torque=put(s.peak_torque, finer["peak_torque"]),
        ok=put(s.ok, True),
        d_rms_error=put(s.d_rms_error, 0.0),
        d_rms_torque=put(s.d_rms_torque, 0.0),
        d_smooth_peak=put(s.d_smooth_peak, 0.0),
    )


def _set(a, idx, v):
    out = np.array(a, copy=True)
    out[idx] = v
    return out
