"""``fjtune.simulate``: a batch of parameters in, per-member verdicts, measures (and
trajectories) out, as arrays.

The batch is organised before it is compiled and run:

- Steps. With ``StepControl(auto=True)`` (``sim.dt=auto``) each member's step is the accuracy
  step ``dt_max`` unless its stiffness (:mod:`.stability`) needs a smaller one; members are
  grouped by step, so one stiff member does not slow the rest. An explicit step is used as
  given, and a member it leaves outside RK4's stability region is flagged
  (``step_margin < 1``), not silently trusted.
- Delays. Within a group, members are ordered by their delay windows' offsets, so that a chunk
  whose members share them reads the delay buffer by slices (the common case: the delays are
  the experiment's); other chunks gather per member (:mod:`.engine`).
- Chunks are sized to a memory budget (:mod:`.memory`) and padded to one size (one compiled
  program per layout); members never interact, so the numbers do not depend on the chunking.
- Devices. A chunk is split over the devices, except a small group's
  (:func:`.shard.placements`): its cost is the dispatch of the step's kernels, so it runs whole
  on one device, and several such groups run side by side on different devices.
- Verification (``StepControl(verify=True)``, :mod:`.verify`): failed members, members with a
  thin margin and a random sample are re-run at smaller steps, and the verdict is the one two
  steps agree on.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control import Controller, ObserverController, controller_named
from ..errors import FjtuneError
from ..model.robots import Robot
from ..runtime import float64_scope
from . import shard, stability, verify
from .engine import Engine, _take
from .inputs import check_batch
from .memory import member_bytes
from .metrics import Metrics
from .params import SimParams, SimSettings, StepControl, batch_size
from .problem import Problem
from .status import Status


@dataclasses.dataclass(frozen=True)
class SimResult:
    metrics: Metrics  # every member's measures, verdict and step, one (B,) array per field
    t: np.ndarray | None = None  # (T,) save times
    trajectories: dict | None = None  # name -> (B, T, n) arrays


def simulate(
    problem_or_robot: Problem | Robot,
    params: SimParams | None = None,
    *,
    controller: Controller | str | None = None,
    settings: SimSettings | None = None,
    step: StepControl | None = None,
    trajectories: bool = False,
    chunk_size: int | None = None,
    memory_budget_mb: float = 2048.0,
    dtype=None,
    progress: bool = False,
) -> SimResult:
    """Simulate every member of ``params`` (leaves with a leading batch axis).

    The first argument is a :class:`~fjtune.sim.problem.Problem` (``fjtune.load``): its
    robot, controller, settings, step control and precision are used, and ``params`` defaults
    to its member as a batch of one; or a robot, with ``params`` (``ObserverController()``,
    default settings, ``settings.dt`` for every member and float64 unless given). Explicit
    keywords override the problem's; ``controller`` is a :class:`fjtune.control.Controller`
    (``ObserverController()``, ``DifferenceController()``; a name of
    :data:`fjtune.control.CONTROLLERS` is looked up). float64 is computed in float64 even where x64 is off
    (:func:`fjtune.runtime.float64_scope`); the arrays returned are numpy.

    Returns per-member measures as a :class:`~fjtune.sim.metrics.Metrics` (``rms_error,
    ultimate_bound, peak_torque, rms_torque, smooth_peak, saturated_fraction, peak_state,
    status, t_final``) and the numerics behind each verdict: ``dt`` (the step that decided it),
    ``step_margin`` (how far that step sits inside RK4's stability region along the run: < 1 is
    outside), ``stable_step``, ``verified``, ``bound_change`` (relative change of the ultimate
    bound under refinement, nan if not re-run); with ``trajectories=True`` also the states
    every ``settings.save_every``.

    ``step`` chooses the step (``StepControl(auto=True)``: per member, from its stiffness;
    ``auto=False``: ``settings.dt`` for everyone) and whether verdicts are verified by refinement.
    """
    if isinstance(problem_or_robot, Problem):
        pr = problem_or_robot
        robot, params = pr.robot, pr.batch(1) if params is None else params
        controller, settings = controller or pr.controller, settings or pr.settings
        step = pr.step if step is None else step
        dtype = pr.dtype if dtype is None else dtype
    else:
        robot = problem_or_robot
        if params is None:
            raise FjtuneError("params", None, "required when the first argument is a robot (or pass a fjtune.Problem)")
        controller, settings = controller or ObserverController(), settings or SimSettings()
        step = StepControl(auto=False) if step is None else step
        dtype = jnp.float64 if dtype is None else dtype
    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:  # type: ignore[attr-defined]  # a config option
        with float64_scope(dtype):
            return simulate(
                robot,
                params,
                controller=controller,
                settings=settings,
                step=step,
                trajectories=trajectories,
                chunk_size=chunk_size,
                memory_budget_mb=memory_budget_mb,
                dtype=dtype,
                progress=progress,
            )
    if isinstance(controller, str):  # a name, for convenience: the one lookup outside the config
        controller = controller_named(controller)
    check_batch(robot, params)
    # host numpy from here on: ordering, chunking and padding the batch are numpy work, not
    # eager JAX ops (each of which would be a small compile)
    params = jax.tree.map(lambda a: np.asarray(a, dtype), params)
    engine = Engine(robot, controller, settings, chunk_size, memory_budget_mb, progress)
    B = batch_size(params)
    stable0 = engine.start_stiffness(params, step.jac_points)
    if step.auto:
        dts = auto_dt(step, settings, stable0)
    else:
        dts = np.full(B, settings.dt)
    run = lambda idx, d, save=False: _run_by_step(engine, _take(params, idx), d, save, step.jac_points, stable0[idx])
    everyone = np.arange(B)
    met, traj = run(everyone, dts, trajectories)
    if step.auto:  # the state along the run can stiffen the loop: once more where it did
        dts2 = auto_dt(step, settings, met["stable_step"])
        redo = np.flatnonzero(dts2 < dts)
        if len(redo):
            m2, t2 = run(redo, dts2[redo], trajectories)
            for k, v in m2.items():
                met[k][redo] = v
            if trajectories:
                for k, v in t2.items():
                    traj[k][redo] = v
    if step.verify:
        met = verify.refine(lambda idx, d: run(idx, d)[0], params, met, step)
    else:
        met["verified"] = np.zeros(B, bool)
        met["bound_change"] = np.full(B, np.nan)
    t = np.arange(traj["q1"].shape[1]) * settings.save_every if trajectories else None
    return SimResult(metrics=Metrics(**met), t=t, trajectories=traj)


def auto_dt(step: StepControl, settings: SimSettings, stable: np.ndarray) -> np.ndarray:
    """Each member's auto step from its stable step: :func:`stability.step_for` with the step
    control's accuracy step and safety, on the ladder below ``step.grid`` (else save_every)."""
    return stability.step_for(stable, step.dt_max, step.grid or settings.save_every, step.safety)


def _run_by_step(engine: Engine, params: SimParams, dts: np.ndarray, save: bool, jac_points: int, stable0: np.ndarray):
    """Every member at its own step (``dts``), grouped by step; metrics with ``dt``,
    ``stable_step`` and ``step_margin``: from the Jacobians at the start (``stable0``) and,
    for the members that stayed ok, along the run. Every group is dispatched before the first
    is fetched, small ones side by side (:func:`shard.placements`)."""
    B = batch_size(params)
    groups = [(float(dt), np.flatnonzero(dts == dt)) for dt in np.unique(dts)]
    # bytes while each group runs whole: a chunk of it
    foot = [
        member_bytes(engine.robot, engine.at(dt), save) * engine.chunk_size_at(len(idx), engine.at(dt), save, 1)
        for dt, idx in groups
    ]
    where = shard.placements(groups, foot, engine.memory_budget_mb * 2**20)
    launched = [
        engine.launch(
            params if len(idx) == B else _take(params, idx), dt, save=save, jac_points=jac_points, device=device
        )
        for (dt, idx), device in zip(groups, where)
    ]
    met: dict = {}
    traj: dict = {}
    for (dt, idx), run in zip(groups, launched):
        m, tr, jac = engine.collect(run)
        stable = stable0[idx]
        if jac_points:
            # Along the run only for members that stayed ok: a member that grew without bound
            # has Jacobians of its huge states (a front run's held-out check asked for a step of
            # 1e-24 s); its stiffness is the start's, and verification judges its verdict.
            along = stability.stable_step(stability.eigenvalues(jac))  # inf where not finite
            ok = Status.is_ok(np.asarray(m["status"]))
            stable = np.where(ok, np.minimum(stable, np.min(along, axis=0)), stable)
        m = dict(m, dt=np.full(len(idx), dt), stable_step=stable, step_margin=stable / dt)
        for k, v in m.items():
            met.setdefault(k, np.empty((B,) + v.shape[1:], v.dtype))[idx] = v
        if save:
            for k, v in tr.items():
                traj.setdefault(k, np.empty((B,) + v.shape[1:], v.dtype))[idx] = v
    return met, (traj if save else None)
