"""``fjtune.simulate``: a batch of parameters in, metrics (and trajectories) out, as arrays.

Long batches run in chunks sized to a memory budget; the last chunk is padded to the chunk
size so one compiled program serves the whole batch, and since members never interact the
numbers do not depend on the chunking.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control import CONTROLLERS
from ..errors import FjtuneError
from ..model.robots import Robot
from ..runtime import float64_scope
from . import shard
from .configured import Problem
from .integrate import ClosedLoop, run_batch, time_signatures
from .problem import SimParams, SimSettings, batch_size, padded_chunks

_BYTES = 8


@dataclasses.dataclass(frozen=True)
class SimResult:
    metrics: dict  # name -> (B,) array; "status" is 0 ok, 1 diverged, 2 non-finite
    t: np.ndarray | None = None  # (T,) save times
    trajectories: dict | None = None  # name -> (B, T, n) arrays


def member_bytes(robot: Robot, settings: SimSettings, save: bool) -> int:
    """Rough peak memory of one member: the ring buffer, scan temporaries and the trajectory."""
    d = 4 * robot.n
    buf = 2 * settings.buffer_len * d * _BYTES * 3  # buffer, its update and the carry copy
    traj = (settings.n_steps // settings.save_stride + 1) * (7 * robot.n) * _BYTES if save else 0
    return buf + 2 * traj


def chunk_size_for(robot: Robot, settings: SimSettings, save: bool, budget_mb: float) -> int:
    return max(1, int(budget_mb * 2**20 // member_bytes(robot, settings, save)))


def simulate(
    problem_or_robot: Problem | Robot,
    params: SimParams | None = None,
    *,
    controller: str | None = None,
    settings: SimSettings | None = None,
    trajectories: bool = False,
    chunk_size: int | None = None,
    memory_budget_mb: float = 2048.0,
    dtype=None,
    progress: bool = False,
) -> SimResult:
    """Simulate every member of ``params`` (leaves with a leading batch axis).

    The first argument is a :class:`~fjtune.sim.configured.Problem` (``fjtune.load``): its
    robot, controller, settings and precision are used, and ``params`` defaults to its member
    as a batch of one; or a robot, with ``params`` (controller "observer", default settings and
    float64 unless given). Explicit keywords override the problem's. float64 is computed in
    float64 even where x64 is off (:func:`fjtune.runtime.float64_scope`); the arrays returned
    are numpy.

    Returns per-member metrics ``rms_error, ultimate_bound, peak_torque, rms_torque, status,
    t_final`` and, with ``trajectories=True``, the states every ``settings.save_every``.
    """
    if isinstance(problem_or_robot, Problem):
        pr = problem_or_robot
        robot, params = pr.robot, pr.batch(1) if params is None else params
        controller, settings = controller or pr.controller, settings or pr.settings
        dtype = pr.dtype if dtype is None else dtype
    else:
        robot = problem_or_robot
        if params is None:
            raise FjtuneError("params", None, "required when the first argument is a robot (or pass a fjtune.Problem)")
        controller, settings = controller or "observer", settings or SimSettings()
        dtype = jnp.float64 if dtype is None else dtype
    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:
        with float64_scope(dtype):
            return simulate(robot, params, controller=controller, settings=settings, trajectories=trajectories,
                            chunk_size=chunk_size, memory_budget_mb=memory_budget_mb, dtype=dtype,
                            progress=progress)
    if controller not in CONTROLLERS:
        raise FjtuneError("controller", controller, f"must be one of {', '.join(CONTROLLERS)}")
    loop = ClosedLoop(robot.plant, CONTROLLERS[controller], settings)
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), params)
    B = batch_size(params)
    size = chunk_size or chunk_size_for(robot, settings, trajectories, memory_budget_mb)
    size = shard.round_to_devices(min(size, B))  # an even split of every chunk over the devices
    chunks = padded_chunks(params, size)
    if progress:
        from tqdm.auto import tqdm

        chunks = tqdm(chunks, unit="chunk", desc=f"simulate {B}")
    pieces = []
    for m, chunk in chunks:
        sigs, idx = time_signatures(chunk)
        out = shard.fetch(run_batch(loop, *shard.place(chunk, sigs, idx), trajectories))
        pieces.append(jax.tree.map(lambda a: a[:m], out))
    mets, trajs = (jax.tree.map(lambda *a: np.concatenate(a), *[p[j] for p in pieces]) for j in (0, 1))
    t = None
    if trajectories:
        t = np.arange(trajs["q1"].shape[1]) * settings.save_every
    return SimResult(metrics=mets, t=t, trajectories=trajs)
