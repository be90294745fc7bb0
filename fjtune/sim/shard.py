"""The batch axis split across devices: a 1-D mesh and a NamedSharding over the members.

With one device everything passes through untouched. With several (GPUs on one host, or every
process's devices after :func:`initialize`), each chunk's members are split evenly over the
devices and the distinct reference rows are replicated; members never interact, so each device
runs its share of the same program and the numbers do not change. A small group of members
(at one step) runs whole on one device instead, beside other groups on the others:
:func:`placements` decides which groups, and where.

Several processes (``jax.distributed``) run the same program on the same host data: every
process builds the whole chunk, fills only its own devices' shards (:func:`place`) and gets
every member's results back (:func:`fetch`). What they decide on the host must then agree, or
their shards would belong to different chunks: :func:`agree` hands every process process 0's
decision, :func:`same_everywhere` checks that they run the same thing.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


# Members per device at least: with one, XLA drops the batch axis as degenerate, and the code it
# emits contracts multiply-adds into FMAs elsewhere, so a member alone came out up to 1.7e-14
# (relative) away from the same member beside others (two_link; bit for bit without FMA).
MIN_PER_DEVICE = 2
# Members per device from which XLA:CPU's code for a launch is the same whatever their number
# (AVX2): the closed loop's Jacobians of a two_link member alone in a launch of 2, 4 or 8
# per device had entries 1 ulp away from the same member's among 16 or more per device (81 of
# 160 Jacobians), and with them its stable step, and a two_link_diff draw run at 1 or 2 a device
# had its RMS torque 1 ulp away; 16, 32, 64 and 128 a device agree to the bit.
WIDE_PER_DEVICE = 16


def round_to_devices(size: int, devices: int | None = None, *, at_least: int = WIDE_PER_DEVICE) -> int:
    """The chunk size rounded up to a multiple of the device count (an even split over
    ``devices``, default all), with at least ``at_least`` members on each device (default
    :data:`WIDE_PER_DEVICE`; never fewer than :data:`MIN_PER_DEVICE`)."""
    n = jax.device_count() if devices is None else devices
    return max(-(-size // n), at_least, MIN_PER_DEVICE) * n


def side_by_side() -> bool:
    """Whether a chunk may run whole on one device while others run other chunks: several
    devices, all in this process (across processes every chunk is split over all of them)."""
    return jax.process_count() == 1 and jax.device_count() > 1


# A group of a few dozen members is bound by dispatch, not arithmetic, so splitting it over
# devices buys nothing (docs/performance.md, "Small groups on one device"). So a group of at most
# SMALL_GROUP runs whole on one device, padded to WIDE_PER_DEVICE (16 too;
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
    if not side_by_side():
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


@functools.cache
def _shardings() -> tuple[NamedSharding, NamedSharding]:
    mesh = Mesh(np.asarray(jax.devices()), (AXIS,))
    return NamedSharding(mesh, PartitionSpec(AXIS)), NamedSharding(mesh, PartitionSpec())


def _put(tree, sharding: NamedSharding):
    # From host data on every process: also correct when some devices belong to other hosts
    # (each process fills only its own shards).
    def one(a):
        host = np.asarray(a)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(one, tree)


def place(members, replicated=None, device: int | None = None):
    """(``members`` split over the devices on their leading axis, ``replicated`` on every device);
    with ``device`` (an index into ``jax.devices()``), both whole on that device."""
    if device is not None:
        return jax.device_put((members, replicated), jax.devices()[device])
    if jax.device_count() == 1:
        return members, replicated
    split, rep = _shardings()
    return _put(members, split), (None if replicated is None else _put(replicated, rep))


def fetch(tree):
    """Host numpy copies of a (possibly multi-host) sharded result."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return multihost_utils.process_allgather(tree, tiled=True)


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None) -> None:
    """``jax.distributed.initialize``; before any JAX computation. None leaves a value to JAX's
    detection (SLURM's ``SLURM_*`` variables, Open MPI; ``JAX_COORDINATOR_ADDRESS``,
    ``JAX_COORDINATOR_PORT``). On CPU the processes exchange results over gloo (JAX's default
    ``jax_cpu_collectives_implementation``); each keeps its own CPU device count."""
    from ..errors import FjtuneError

    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    except (ValueError, TypeError, RuntimeError) as e:
        given = {"sweep.coordinator": coordinator, "sweep.num_processes": num_processes, "sweep.process_id": process_id}
        raise FjtuneError(
            "sweep.distributed",
            True,
            f"jax.distributed.initialize failed ({str(e).splitlines()[0]}) "
            f"with {', '.join(f'{k}={v}' for k, v in given.items())}: outside SLURM or Open MPI give "
            "all three (or JAX_COORDINATOR_ADDRESS and the other two)",
        ) from None


def agree(host: np.ndarray) -> np.ndarray:
    """Process 0's copy of a small integer host array, on every process (itself with one)."""
    if jax.process_count() == 1:
        return np.asarray(host)
    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(host, np.int32)))


def same_everywhere(data: bytes) -> bool:
    """Whether every process passed the same bytes (True with one process)."""
    if jax.process_count() == 1:
        return True
    every = np.asarray(multihost_utils.process_allgather(np.frombuffer(data, np.uint8)))
    return bool(np.all(every == every[0]))
