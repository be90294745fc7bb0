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
  the experiment's); other chunks gather per member.
- Chunks are sized to a memory budget and padded to one size (one compiled program per
  layout); members never interact, so the numbers do not depend on the chunking.
- Devices. A chunk is split over the devices, except a small group's (:func:`placements`):
  its cost is the dispatch of the step's kernels, so it runs whole on one device, and several
  such groups run side by side on different devices.
- Verification (``StepControl(verify=True)``, :mod:`.verify`): failed members, members with a
  thin margin and a random sample are re-run at smaller steps, and the verdict is the one two
  steps agree on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..control import Controller, ObserverController, controller_named
from ..errors import FjtuneError
from ..model.robots import Robot
from ..runtime import float64_scope, release_programs_if_crowded
from . import compiler, forward, shard, stability, verify
from .closed_loop import ClosedLoop
from .inputs import check_batch
from .params import SimParams, SimSettings, StepControl, batch_size, padded_chunks
from .problem import Problem
from .status import Status
from .step import Stepper

_BYTES = 8
# Members per CPU device and compiled call: while the step's working set stays in a core's L2
# cache a member-step costs least (docs/performance.md, "The CPU tile"). Larger batches run as
# several calls of this size, dispatched together; accelerators take whole chunks, since their
# cost per kernel is launch, not cache.
CPU_TILE = 128
# Halvings of the configured step whose narrow launches share one compiled program. The step is
# data and only the delay buffer's length is static, so a narrow launch at the configured step,
# at half of it or at a quarter gets the quarter step's buffer and one program between them
# (then the next three halvings, and so on), because compiling a step costs seconds while the
# longer buffer costs a narrow launch only a few per cent (docs/performance.md, "Program
# octaves"). Wide launches, whose programs a sweep's run and its re-runs do not share anyway,
# keep the buffer they need.
PROGRAM_OCTAVES = 3


@dataclasses.dataclass(frozen=True)
class SimResult:
    metrics: dict  # name -> (B,) array; "status" holds Status codes
    t: np.ndarray | None = None  # (T,) save times
    trajectories: dict | None = None  # name -> (B, T, n) arrays


def member_bytes(robot: Robot, settings: SimSettings, save: bool) -> int:
    """Rough peak memory of one member: the ring buffer (and its update), scan temporaries and
    the trajectory."""
    buf = 2 * settings.buffer_len * 6 * robot.n * _BYTES
    traj = settings.save_points * (7 * robot.n) * _BYTES if save else 0
    return buf + 2 * traj + 4096


def chunk_size_for(robot: Robot, settings: SimSettings, save: bool, budget_mb: float) -> int:
    return max(1, int(budget_mb * 2**20 // member_bytes(robot, settings, save)))


def _distinct(rows: list[jax.Array | np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(index of one member per distinct row, each member's row number)."""
    flat = np.concatenate([np.asarray(a).reshape(a.shape[0], -1) for a in rows], axis=1)
    _, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1).astype(np.int32)


def _reference_rows(chunk: SimParams):
    """(the chunk's distinct reference rows, each member's row, or None when there is one):
    the reference sample (F0 and its derivatives) depends on the nominal model and the
    reference only."""
    ref = chunk.ref
    first, idx = _distinct([chunk.plant.theta0, ref.omega[:, None], ref.amplitude, ref.phase, ref.offset])
    rows = jax.tree.map(lambda a: a[first], chunk)
    return rows, (None if len(first) == 1 else idx)


def _delay_keys(params: SimParams, dt: float) -> np.ndarray:
    """Each member's delay-window offsets (both delays) at step dt: members with equal keys read
    the buffer through the same slices."""
    tau = np.asarray(params.plant.tau, float)
    return np.minimum(np.floor(0.5 - tau / dt), -2).astype(np.int64)


def _take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


@dataclasses.dataclass(frozen=True)
class Launched:
    """One :meth:`Engine.launch`: its chunks dispatched, their results not yet fetched."""

    order: np.ndarray  # the members' order in the chunks
    chunks: list  # (real members, the chunk's pending (metrics, trajectory or None, Jacobians or None))


@dataclasses.dataclass(frozen=True)
class Engine:
    """One robot, controller and settings; runs any batch at any step (compiled per layout)."""

    robot: Robot
    controller: Controller
    settings: SimSettings
    chunk_size: int | None = None
    memory_budget_mb: float = 2048.0
    progress: bool = False

    def at(self, dt: float) -> SimSettings:
        """The settings with the step ``dt``."""
        return dataclasses.replace(self.settings, dt=float(dt))

    def program_settings(self, dt: float, per_device: int) -> SimSettings:
        """:meth:`at` for a launch of ``per_device`` members a device: for a narrow launch (at
        most :data:`shard.WIDE_PER_DEVICE`) the delay buffer is as long as the finest step of
        ``dt``'s :data:`PROGRAM_OCTAVES` needs, where the memory budget holds it."""
        s = self.at(dt)
        if per_device > shard.WIDE_PER_DEVICE:
            return s
        octave = math.floor(math.log2(self.settings.dt / dt) + 1e-9)  # halvings below the configured step
        finest = self.settings.dt / 2.0 ** (PROGRAM_OCTAVES * (octave // PROGRAM_OCTAVES) + PROGRAM_OCTAVES - 1)
        length = dataclasses.replace(self.settings, dt=finest).buffer_len
        if length <= s.buffer_len:  # the finest step itself, or a step between the halvings
            return s
        # (length - 4.5) dt rounds up to length - 4 grid points, and the buffer to length
        wide = dataclasses.replace(s, tau_max=(length - 4.5) * dt)
        if member_bytes(self.robot, wide, False) * per_device * jax.device_count() > self.memory_budget_mb * 2**20:
            return s
        return wide

    def stepper(self, dt: float, *, per_device: int | None = None) -> Stepper:
        """The step at ``dt``; with ``per_device``, that of a launch of so many members a device
        (:meth:`program_settings`)."""
        s = self.at(dt) if per_device is None else self.program_settings(dt, per_device)
        return Stepper.of(ClosedLoop(self.robot.plant, self.controller, self.robot.controller_plant), s)

    def launch_stepper(self, dt: float, chunk: SimParams, devices: int) -> Stepper:
        """The step of a launch of ``chunk`` (one of :meth:`_chunks`) split over ``devices``."""
        return self.stepper(dt, per_device=batch_size(chunk) // devices)

    def _chunks(
        self,
        params: SimParams,
        s: SimSettings,
        save: bool,
        devices: int | None = None,
        *,
        at_least: int = shard.WIDE_PER_DEVICE,
    ):
        """(members in order, [(real members, chunk, shared delays)]): members ordered by their
        delay windows so that chunks share them where the batch allows; each chunk split over
        ``devices`` (default all); ``at_least``: as :meth:`chunk_size_at`."""
        B = batch_size(params)
        keys = _delay_keys(params, s.dt)
        order = np.lexsort(keys.T[::-1])
        need = member_bytes(self.robot, s, save) / 2**20
        if need > self.memory_budget_mb:  # one member alone: refuse before XLA tries the allocation
            raise FjtuneError(
                "sim.memory_budget_mb",
                self.memory_budget_mb,
                f"one member at step {s.dt:.3g} s needs {need:.0f} MiB (its delay buffer holds "
                f"{s.buffer_len} grid points); allow more, or a larger step (lower gains)",
            )
        size = self.chunk_size_at(B, s, save, devices, at_least=at_least)
        out = []
        for start, (m, chunk) in zip(range(0, B, size), padded_chunks(_take(params, order), size)):
            k = keys[order[start : start + m]]
            out.append((m, chunk, bool(np.all(k == k[0]))))
        return order, out

    def chunk_size_at(
        self, B: int, s: SimSettings, save: bool, devices: int | None = None, *, at_least: int = shard.WIDE_PER_DEVICE
    ) -> int:
        """Members per chunk for a batch of ``B`` at settings ``s``, split over ``devices``
        (default all): the chunk size or the memory budget's, at most a tile per CPU device, and
        for a batch smaller than that the batch padded to a power of two (the groups by step and
        the verification's re-runs come in many sizes, and each size would compile its own
        program); ``at_least`` members a device where the budget allows (steps of microseconds
        have buffers of millions of rows): by default :data:`shard.WIDE_PER_DEVICE`, the bits of
        wider launches, which also pads a group whole on one device (its cost is dispatch: see
        :func:`placements`). The tuner's sensitivities ask for :data:`shard.MIN_PER_DEVICE`: one
        chunking for a whole tuning run, derivatives that agree across chunkings to rounding
        only, and no padding of its few training members to a wide launch, which cost time
        (docs/performance.md, "The sensitivities' chunks")."""
        budget = chunk_size_for(self.robot, s, save, self.memory_budget_mb)
        size = self.chunk_size or budget
        n = devices or jax.device_count()
        wide = min(at_least, max(1, budget // n))
        if jax.default_backend() == "cpu":
            size = min(size, CPU_TILE * n)
            wide = min(wide, CPU_TILE)
        pad = 1 << (B - 1).bit_length()
        return shard.round_to_devices(min(size, pad), devices, at_least=wide)

    def run(self, params: SimParams, dt: float, *, save: bool = False, jac_points: int = 0):
        """Every member of ``params`` at step ``dt``: (metrics (B,), trajectories (B, T, k) or
        None, Jacobians (points, B, S, S) or None), in the members' order."""
        device = placements([(dt, np.arange(batch_size(params)))])[0]
        return self.collect(self.launch(params, dt, save=save, jac_points=jac_points, device=device))

    def launch(
        self, params: SimParams, dt: float, *, save: bool = False, jac_points: int = 0, device: int | None = None
    ) -> Launched:
        """:meth:`run` without waiting for it: every chunk dispatched, split over the devices or
        whole on ``device`` (an index into ``jax.devices()``); :meth:`collect` fetches them."""
        release_programs_if_crowded()  # before this run compiles: a long job's programs pile up
        s = self.at(dt)
        stride = s.save_stride if save else 0
        order, chunks = self._chunks(params, s, save, None if device is None else 1)
        st = self.launch_stepper(dt, chunks[0][1], 1 if device is not None else jax.device_count())
        if self.progress and len(chunks) > 1:
            from tqdm.auto import tqdm

            chunks = tqdm(chunks, unit="chunk", desc=f"simulate {batch_size(params)} (dt={dt:.3g})")
        work = batch_size(params) * s.n_steps  # the launch's member-steps choose its compile effort
        launched = []  # every chunk dispatched before any result is fetched (JAX runs them in order)
        for m, chunk, shared in chunks:
            rows, idx = _reference_rows(chunk)
            placed, rows = shard.place(chunk, rows, device)
            if idx is not None:
                idx = shard.place(idx, device=device)[0]
            met, traj, held = _run(
                st,
                placed,
                rows,
                idx,
                shared_delays=shared,
                save_stride=stride,
                save_points=s.save_points if save else 0,
                jac_points=jac_points,
                work=work,
            )
            launched.append(
                (m, (met, traj, None if held is None else [_held_jacobian(st.loop, placed, h) for h in held]))
            )
        return Launched(order, launched)

    @staticmethod
    def collect(run: Launched):
        """:meth:`launch`'s results, fetched, as :meth:`run` returns them."""
        pieces = []
        for m, out in run.chunks:
            met, traj, jac = shard.fetch(out)
            pieces.append(
                (
                    jax.tree.map(lambda a: np.asarray(a)[:m], met),  # noqa: B023 called within the iteration
                    None if traj is None else jax.tree.map(lambda a: np.asarray(a)[:m], traj),  # noqa: B023 called within the iteration
                    None if jac is None else np.asarray(jac)[:, :m],
                )
            )
        inverse = np.argsort(run.order)
        met = jax.tree.map(lambda *a: np.concatenate(a)[inverse], *[p[0] for p in pieces])
        traj = (
            None
            if pieces[0][1] is None
            else jax.tree.map(lambda *a: np.concatenate(a)[inverse], *[p[1] for p in pieces])
        )
        jac = None if pieces[0][2] is None else np.concatenate([p[2] for p in pieces], axis=1)[:, inverse]
        return met, traj, jac

    def start_jacobians(self, params: SimParams, points: int) -> np.ndarray:
        """The closed loop's Jacobians at t = 0 and at ``points`` times along the run with theta
        there (:func:`forward.start_jacobians`), every member: (points + 1, B, S, S) on the host."""
        st = self.stepper(self.settings.dt)
        times = np.linspace(0.0, self.settings.t_end, points + 1)[1:]
        B = batch_size(params)
        # at least WIDE_PER_DEVICE per device (the Jacobians' bits; no buffer here, so no budget)
        size = shard.round_to_devices(min(self.chunk_size or 4096, 1 << (B - 1).bit_length()))
        out = []
        for m, chunk in padded_chunks(params, size):
            rows, idx = _reference_rows(chunk)
            placed, rows = shard.place(chunk, rows)
            if idx is not None:
                idx = shard.place(idx)[0]
            out.append(np.asarray(shard.fetch(_start_jacobians(st, placed, rows, idx, times)))[:, :m])
        return np.concatenate(out, axis=1)

    def start_stiffness(self, params: SimParams, points: int) -> np.ndarray:
        """Each member's stable step from the Jacobians at the start (:meth:`start_jacobians`)."""
        return np.min(stability.stable_step(stability.eigenvalues(self.start_jacobians(params, points))), axis=0)


# The engine's launches (compile options only at the top level: see .compiler).
_run = compiler.program("forward", forward.run, static_argnames=forward.RUN_STATIC, what="the closed loop's step")
# No time loop in them: their compile time is what they cost, so they always compile quickly.
_points_program = compiler.program("start_points", forward.start_points)
_jacobian_program = compiler.program("jacobian", forward.held_jacobian, static_argnames="loop")


def _start_points(*args, **kwargs):
    return _points_program(*args, work=0.0, **kwargs)


def _held_jacobian(*args, **kwargs):
    return _jacobian_program(*args, work=0.0, **kwargs)


def _start_jacobians(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, times) -> list:
    """:func:`forward.start_jacobians` through the engine's launches: points + 1 arrays (B, S, S)
    (``np.asarray`` of the fetched list stacks them)."""
    helds = _start_points(stepper, params, ref_rows, ref_idx, times)
    return [_held_jacobian(stepper.loop, params, h) for h in helds]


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

    Returns per-member ``rms_error, ultimate_bound, peak_torque, rms_torque, smooth_peak,
    saturated_fraction, peak_state, status, t_final`` and the numerics behind each verdict:
    ``dt`` (the step that decided it), ``step_margin`` (how far that step sits inside RK4's
    stability region along the run: < 1 is outside), ``stable_step``, ``verified``,
    ``bound_change`` (relative change of the ultimate bound under refinement, nan if not
    re-run); with ``trajectories=True`` also the states every ``settings.save_every``.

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
    return SimResult(metrics=met, t=t, trajectories=traj)


def auto_dt(step: StepControl, settings: SimSettings, stable: np.ndarray) -> np.ndarray:
    """Each member's auto step from its stable step: :func:`stability.step_for` with the step
    control's accuracy step and safety, on the ladder below ``step.grid`` (else save_every)."""
    return stability.step_for(stable, step.dt_max, step.grid or settings.save_every, step.safety)


def _run_by_step(engine: Engine, params: SimParams, dts: np.ndarray, save: bool, jac_points: int, stable0: np.ndarray):
    """Every member at its own step (``dts``), grouped by step; metrics with ``dt``,
    ``stable_step`` and ``step_margin``: from the Jacobians at the start (``stable0``) and,
    for the members that stayed ok, along the run. Every group is dispatched before the first
    is fetched, small ones side by side (:func:`placements`)."""
    B = batch_size(params)
    groups = [(float(dt), np.flatnonzero(dts == dt)) for dt in np.unique(dts)]
    # bytes while each group runs whole: a chunk of it
    foot = [
        member_bytes(engine.robot, engine.at(dt), save) * engine.chunk_size_at(len(idx), engine.at(dt), save, 1)
        for dt, idx in groups
    ]
    where = placements(groups, foot, engine.memory_budget_mb * 2**20)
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


# A group of a few dozen members is bound by dispatch, not arithmetic, so splitting it over
# devices buys nothing (docs/performance.md, "Small groups on one device"). So a group of at most
# SMALL_GROUP runs whole on one device, padded to shard.WIDE_PER_DEVICE (16 too;
# Engine.chunk_size_at): one placement and one size, so one compiled program per step for every
# small group (a lone member, verification's re-runs of a few), and the bits of larger chunks
# (split 2 per device, the paper's two_link case with its trajectory saved had an RMS error 1 ulp
# away from the same member among 40: tests/test_stability.py); and where a call has several
# groups of at most SIDE_BY_SIDE_MAX (members at different steps), those run whole too, the
# devices running them at the same time.
SMALL_GROUP = 16
SIDE_BY_SIDE_MAX = 64


def placements(
    groups: list[tuple[float, np.ndarray]], footprint: Sequence[float] | None = None, budget: float = np.inf
) -> list[int | None]:
    """For each (step, members) group, the device it runs whole on, or None (split over all
    devices): small groups (:data:`SMALL_GROUP`; with two or more, up to
    :data:`SIDE_BY_SIDE_MAX`) go to the least loaded device, the most steps first (the load
    is steps: their cost is dispatch). ``footprint``: each group's bytes while it runs; groups
    on different devices run at once, so a group that would take their sum past ``budget`` (or
    past the largest group's own footprint, if more) queues behind the largest on its device."""
    out: list[int | None] = [None] * len(groups)
    if not shard.side_by_side():
        return out
    size = [len(idx) for _, idx in groups]
    whole = [i for i, n in enumerate(size) if n <= SMALL_GROUP]
    beside = [i for i, n in enumerate(size) if SMALL_GROUP < n <= SIDE_BY_SIDE_MAX]
    if len(whole) + len(beside) >= 2:
        whole += beside
    foot = np.zeros(len(groups)) if footprint is None else np.asarray(footprint, float)
    limit = max(budget, float(foot.max(initial=0.0)))
    load, peak = np.zeros(jax.device_count()), np.zeros(jax.device_count())
    for i in sorted(whole, key=lambda i: groups[i][0]):  # the smallest step has the most steps
        d = int(np.argmin(load))
        if peak.sum() - peak[d] + max(peak[d], foot[i]) > limit:
            d = int(np.argmax(peak))
        out[i] = d
        load[d] += 1.0 / groups[i][0]
        peak[d] = max(peak[d], foot[i])
    return out
