"""A member's memory: the bytes one member of a batch needs at its settings, and the chunk size a
memory budget holds."""

from __future__ import annotations

from ..model.robots import Robot
from .params import SimSettings

_BYTES = 8


def member_bytes(robot: Robot, settings: SimSettings, save: bool) -> int:
    """Rough peak memory of one member: the ring buffer (and its update), scan temporaries and
    the trajectory."""
    buf = 2 * settings.buffer_len * 6 * robot.n * _BYTES
    traj = settings.save_points * (7 * robot.n) * _BYTES if save else 0
    return buf + 2 * traj + 4096


def chunk_size_for(robot: Robot, settings: SimSettings, save: bool, budget_mb: float) -> int:
    return max(1, int(budget_mb * 2**20 // member_bytes(robot, settings, save)))
