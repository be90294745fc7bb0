"""Plants of the uncertainty box simulated in batches: their measures, and directional
derivatives of the measures' smooth stand-ins along random directions, for many starts at once.

Two ways to the derivatives, both one batched run of the engine per iteration:

- ``fd`` (the default): forward differences. Each start's point and its D displaced copies
  z + h v_d are K (D + 1) members of one batch; (f(z + h v_d) - f(z)) / h is the derivative
  along v_d to O(h) (the stand-ins are smooth; h = 1e-4 box units).
- ``jvp``: each start copied into D members, member d given tangent v_d, and one ``jax.jvp``
  of the batched forward run (:func:`fjtune.sim.forward.run`) yields all K D directional
  derivatives exactly (``jax.jacfwd`` or a vmap over the directions would batch the tangents
  and turn the delay buffer's in-place update into a scatter).

A jvp member costs more than the one forward member a forward difference costs per direction,
and a search's iteration took longer by jvp (docs/performance.md, "The worst-case search"):
hence ``fd`` by default; ``jvp`` is kept, and checked against ``fd`` in the tests.

Every run of a search is at one step (``settings.dt``, chosen by the caller from the starts'
stiffness): a difference between two runs at different steps would measure the integrator.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..control import Controller
from ..model.robots import Robot
from ..sim import compiler, forward, shard
from ..sim.engine import Engine, _reference_rows
from ..sim.params import SimParams, SimSettings
from ..sim.status import Status
from ..sim.uncertainty import Box
from .measures import needs_trajectory, stand_in

GRADIENTS = ("fd", "jvp")


@dataclasses.dataclass(frozen=True)
class Values:
    """Per member: the stand-in, the true measure (at the search's step) and the status."""

    smooth: Float[np.ndarray, " B"]
    true: Float[np.ndarray, " B"]
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return Status.is_ok(self.status)


def in_window(settings: SimSettings) -> Float[np.ndarray, " T"]:
    """1 at the saved points inside the settle window [t_s, t_end], as the engine counts them."""
    t = np.arange(settings.save_points) * settings.save_every
    return (t >= settings.settle_time - 1e-9 * settings.dt).astype(float)


@dataclasses.dataclass
class Probe:
    """Simulates plants of ``box`` around ``base`` (one member: gains, reference, nominal
    model) and differentiates the stand-in of ``measure`` along directions in the box."""

    robot: Robot
    controller: Controller
    settings: SimSettings  # its dt is the search's step
    base: SimParams
    box: Box
    measure: str
    power: int = 16
    memory_budget_mb: float = 2048.0
    members_run: int = 0  # forward-run members so far (the budget's unit)
    jvp_members_run: int = 0

    def __post_init__(self):
        self._engine = Engine(self.robot, self.controller, self.settings, memory_budget_mb=self.memory_budget_mb)
        self._window = in_window(self.settings)

    def values(self, z: Float[np.ndarray, "B d"]) -> Values:
        """The plants at ``z``: one batched forward run at the search's step."""
        params = self.box.members(self.base, jnp.asarray(z, self.base.gains.dtype))
        save = needs_trajectory(self.measure)
        met, traj, _ = self._engine.run(params, self.settings.dt, save=save)
        self.members_run += len(z)
        smooth = np.asarray(stand_in(self.measure, met, traj, self._window, self.power))
        return Values(smooth=smooth, true=np.asarray(met[self.measure]), status=np.asarray(met["status"]))

    def differences(self, z: Float[np.ndarray, "K d"], deltas: Float[np.ndarray, "K D d"]):
        """(values at ``z``, values at z + deltas (K, D)): forward differences' runs, one batch."""
        K, D, d = deltas.shape
        pts = np.concatenate([z[:, None, :], z[:, None, :] + deltas], axis=1).reshape(K * (D + 1), d)
        v = self.values(pts)
        shape = lambda a: np.asarray(a).reshape(K, D + 1)
        at = lambda a, s: shape(a)[:, s]
        return (
            Values(at(v.smooth, 0), at(v.true, 0), at(v.status, 0)),
            Values(at(v.smooth, slice(1, None)), at(v.true, slice(1, None)), at(v.status, slice(1, None))),
        )

    def jvp(self, z: Float[np.ndarray, "K d"], directions: Float[np.ndarray, "K D d"]):
        """(values at ``z``, derivatives of the stand-in along each direction (K, D)): one
        ``jax.jvp`` of the batched forward run over K D members (each start copied D times)."""
        K, D, d = directions.shape
        B = K * D
        # one program for every iteration
        size = shard.round_to_devices(1 << (B - 1).bit_length(), at_least=shard.MIN_PER_DEVICE)
        zz = np.resize(np.repeat(z, D, axis=0), (size, d))
        tt = np.resize(directions.reshape(B, d), (size, d))
        dtype = self.base.gains.dtype
        params = self.box.members(self.base, jnp.asarray(zz, dtype))
        rows, idx = _reference_rows(params)
        taus = np.asarray(params.plant.tau)
        shared = bool(np.all(taus == taus[0]))
        stride = self.settings.save_stride if needs_trajectory(self.measure) else 0
        (zp, tp), rows = shard.place((jnp.asarray(zz, dtype), jnp.asarray(tt, dtype)), rows)
        if idx is not None:
            idx = shard.place(idx)[0]
        stepper = self._engine.stepper(self.settings.dt)
        points = self.settings.save_points if stride else 0
        out = shard.fetch(
            _jvp_run(
                stepper,
                self.box,
                self.measure,
                self.power,
                stride,
                points,
                shared,
                self.base,
                rows,
                idx,
                jnp.asarray(self._window, dtype),
                zp,
                tp,
            )
        )
        (smooth, true, status), dsmooth = out
        self.jvp_members_run += B
        cut = lambda a: np.asarray(a)[:B].reshape(K, D)
        center = Values(cut(smooth)[:, 0], cut(true)[:, 0], cut(status)[:, 0])
        return center, cut(dsmooth)


@partial(compiler.top_level, static_argnames=("box", "measure", "power", "stride", "points", "shared"))
def _jvp_run(
    stepper,
    box: Box,
    measure: str,
    power: int,
    stride: int,
    points: int,
    shared: bool,
    base: SimParams,
    rows,
    idx,
    window: Float[Array, " T"],
    z: Float[Array, "B d"],
    tangent: Float[Array, "B d"],
):
    """((stand-in, true measure, status), d stand-in along ``tangent``) of every member."""

    def f(zz):
        met, traj, _ = forward.run(
            stepper, box.members(base, zz), rows, idx, shared_delays=shared, save_stride=stride, save_points=points
        )
        return stand_in(measure, met, traj, window, power), (met[measure], met["status"])

    value, dvalue, (true, status) = jax.jvp(f, (z,), (tangent,), has_aux=True)
    return (value, true, status), dvalue
