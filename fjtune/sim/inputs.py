"""The batch ``fjtune.simulate`` is given, checked before anything is compiled.

A batch whose leaves disagree on the member count, or whose members have another robot's
shapes, would otherwise be broadcast, padded or sliced into something that runs and means
nothing (or fail deep inside the jitted scan). Each leaf is compared with the robot's own
member: one FjtuneError naming the leaf (``params.plant.tau``), its shape or dtype, and the
shape it must have.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from ..errors import FjtuneError
from ..model.plant import PlantParams
from ..model.reference import Reference
from ..model.robots import Robot
from .params import SimParams


@functools.cache
def member_shapes(robot: Robot, stiffness_scale: bool = False) -> SimParams:
    """One member of ``robot`` with each leaf replaced by its shape (what a batch adds an axis to);
    ``stiffness_scale``: with the optional leaf of that name."""
    n = robot.n
    plant = robot.plant_params()
    member = SimParams(
        plant=plant.replace(stiffness_scale=np.ones(())) if stiffness_scale else plant,
        gains=np.zeros(6),  # type: ignore[arg-type]
        x0=np.zeros(4 * n),  # type: ignore[arg-type]
        eta0=np.zeros(2 * n),  # type: ignore[arg-type]  # numpy leaves
        ref=Reference(omega=np.zeros(()), amplitude=np.zeros(n), phase=np.zeros(n), offset=np.zeros(n)),  # type: ignore[arg-type]
        sample_time=np.zeros(()),  # type: ignore[arg-type]
    )  # type: ignore[arg-type]
    return jax.tree.map(np.shape, member)


def check_batch(robot: Robot, params) -> int:
    """The member count B of ``params``; FjtuneError unless every leaf is a real array of shape
    (B, *its shape in one member of ``robot``) with B >= 1 (B from ``params.gains``)."""
    if not isinstance(params, SimParams):
        raise FjtuneError(
            "params",
            type(params).__name__,
            "must be a fjtune.SimParams batch (e.g. problem.batch(n), "
            "fjtune.broadcast(member, n), fjtune.stack(members))",
        )
    optional = isinstance(params.plant, PlantParams) and params.plant.stiffness_scale is not None
    want = jax.tree_util.tree_flatten_with_path(member_shapes(robot, optional), is_leaf=lambda x: isinstance(x, tuple))[
        0
    ]
    got = jax.tree_util.tree_flatten_with_path(params)[0]
    if [p for p, _ in got] != [p for p, _ in want]:
        missing = [jax.tree_util.keystr(p) for p, _ in want if p not in {q for q, _ in got}]
        raise FjtuneError(
            "params",
            "a SimParams with None or extra leaves",
            f"every leaf must be an array; missing: {', '.join(missing) or 'none'}",
        )
    gains = np.shape(params.gains)
    if len(gains) != 2 or gains[1] != 6:
        raise FjtuneError(
            "params.gains",
            f"shape {gains}",
            "must be (B, 6): the six gains of each of B members "
            "(one member: problem.batch(1), or fjtune.broadcast(member, 1))",
        )
    batch = gains[0]
    for (path, leaf), (_, shape) in zip(got, want):
        key, have = f"params{jax.tree_util.keystr(path)}", np.shape(leaf)
        dtype = leaf.dtype if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
        if not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)):
            raise FjtuneError(key, f"dtype {dtype}", "must be real numbers (float or integer)")
        if have != (batch, *shape):
            expect = f"(B, {', '.join(map(str, shape))})" if shape else "(B,)"
            raise FjtuneError(
                key,
                f"shape {have}",
                f"must be {expect} for robot {robot.name}, with B = {batch} "
                "members (params.gains' first axis): every leaf has one row per member",
            )
    if batch < 1:
        raise FjtuneError("params.gains", f"shape {gains}", "an empty batch: give at least one member")
    return int(batch)
