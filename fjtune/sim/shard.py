"""The batch axis split across devices: a 1-D mesh and a NamedSharding over the members.

With one device everything passes through untouched. With several (GPUs on one host, or every
process's devices after ``jax.distributed.initialize()``), each chunk's members are split evenly
over the devices and the distinct reference rows are replicated; members never interact, so
each device runs its share of the same program and the numbers do not change.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def round_to_devices(size: int) -> int:
    """The chunk size rounded up to a multiple of the device count (an even split)."""
    n = jax.device_count()
    return -(-size // n) * n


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


def place(members, replicated=None):
    """(``members`` split over the devices on their leading axis, ``replicated`` on every device)."""
    if jax.device_count() == 1:
        return members, replicated
    split, rep = _shardings()
    return _put(members, split), (None if replicated is None else _put(replicated, rep))


def fetch(tree):
    """Host numpy copies of a (possibly multi-host) sharded result."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return multihost_utils.process_allgather(tree, tiled=True)
