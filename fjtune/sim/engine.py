"""The engine: one robot, controller and settings running any batch at any step, its members
ordered by delay windows, chunked to the memory budget and launched as compiled programs (the
closed loop's run and its Jacobians at the start)."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from ..control import Controller
from ..errors import FjtuneError
from ..model.robots import Robot
from ..runtime import release_programs_if_crowded
from . import compiler, forward, shard, stability
from .closed_loop import ClosedLoop
from .memory import chunk_size_for, member_bytes
from .params import SimParams, SimSettings, batch_size, padded_chunks
from .step import Stepper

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
        :func:`shard.placements`). The tuner's sensitivities ask for
        :data:`shard.MIN_PER_DEVICE`: one chunking for a whole tuning run, derivatives that agree
        across chunkings to rounding only, and no padding of its few training members to a wide
        launch, which cost time (docs/performance.md, "The sensitivities' chunks")."""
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
        device = shard.placements([(dt, np.arange(batch_size(params)))])[0]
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
