"""The compiled forward program: t = 0, the chunked RK4 scan, the measures, and optionally the
trajectory and the points along the run where the closed loop's Jacobian is taken (by
:func:`held_jacobian`, a program of its own: it has no step in it, so one compilation serves
the start and the runs at every step).

One jitted function per (structure, step settings, layout): the plant, the controller, the
step settings and the layout flags are static; every number of every member is data, so new
gains, delays, scales, initial states or references never recompile, and neither do the run's
step (where the buffer's length is the same), length, measuring window and threshold (the
stepper's span).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array

from ..control.base import Nominal
from ..model.reference import RefSample
from . import metrics, scan
from .closed_loop import ClosedLoop, State
from .params import SimParams
from .step import (
    AMBIGUOUS_START_BIT,
    NONFINITE_BIT,
    Carry,
    Constants,
    Stepper,
    batch_last,
    phases,
    reference_at_zero,
    reference_table,
    status_of,
)


def _select_rows(tree, shared: bool, idx):
    """A table over the distinct reference rows (trailing axis R) as the step wants it: the one
    row with a trailing axis of 1 (it broadcasts), or every member's row (one gather per chunk,
    not per step)."""
    if shared:
        return jax.tree.map(lambda a: a[..., :1], tree)
    return jax.tree.map(lambda a: jnp.take(a, idx, axis=-1), tree)


def start(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, shared_delays: bool):
    """(the batch batch-last, its constants, the reference at t = 0, the carry at t = 0): where
    the forward run and the start's Jacobians begin."""
    p = batch_last(params)
    c = stepper.constants(p, shared_delays, ref_rows)
    ref0 = _select_rows(reference_at_zero(stepper.loop, ref_rows), ref_idx is None, ref_idx)
    return p, c, ref0, stepper.init(c, ref0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Held:
    """What the closed loop's Jacobian at one time needs besides the batch's own numbers: the
    state there, and the delayed forces, switching signals, discrete state, theta and reference
    held at their values there (batch-last, like the carry)."""

    y: State
    forces: tuple  # (H1, H2) at that time, from the delay buffer's end reads
    theta: Array
    modes: tuple
    z: Any
    ref: RefSample


def held_at(stepper: Stepper, c: Constants, carry: Carry, ref, theta=None) -> Held:
    """:class:`Held` at the carry's time. ``ref``: the reference sample there; ``theta``: theta
    there (default: from the carry's phases)."""
    if theta is None:
        theta = c.p.plant.theta0 + c.pert * carry.phase[0]
    k = carry.k - 1  # the end read of the last step is at time t
    forces = stepper.delayed_forces(c, stepper.windows(c, carry.buf, k), k)[1]
    return Held(y=carry.y, forces=forces, theta=theta, modes=carry.modes, z=carry.z, ref=ref)


def held_derivative(loop: ClosedLoop, p: SimParams, nom: Nominal, held: Held):
    """(F, Y): dy/dt as a function of the state's stacked rows (S, B), everything else held
    (``held``), and the held state's own rows Y. ``p``: the batch batch-last, ``nom`` its
    nominal model. No step in it: one program serves the Jacobians of runs at every step."""
    y0 = held.y
    F = lambda rows: loop.derivative(
        y0.from_rows(rows), held.theta, held.ref, held.forces[0], held.forces[1], held.modes, held.z, nom, p
    )[0].rows()
    return F, y0.rows()


def jacobian(loop: ClosedLoop, p: SimParams, nom: Nominal, held: Held) -> jax.Array:
    """d(dy/dt)/dy of every member at a :class:`Held` point: (S, S, B). Column j is the jvp
    along e_j for the whole batch (members are independent columns). The S columns are a loop,
    not a vmap: XLA compiled the vmapped columns differently for a batch on one device and one
    split over two, and some entries came out 1 ulp apart (AMD EPYC); the loop's columns are
    the same on both, at a small cost per start (docs/determinism.md)."""
    F, Y = held_derivative(loop, p, nom, held)
    basis = jnp.broadcast_to(jnp.eye(Y.shape[0], dtype=Y.dtype)[:, :, None], (Y.shape[0],) + Y.shape)
    return jnp.moveaxis(lax.map(lambda e: jax.jvp(F, (Y,), (e,))[1], basis), 0, 1)


def sample_chunks(n_steps, points: int) -> jax.Array:
    """The chunks after which the Jacobian is taken: ``points`` of them, evenly along the run
    (chunk round(j (C - 1) / points) of C for j = 1..points, halves to even), the last one
    included; a short run may name a chunk twice (its later slots stay zero)."""
    last = scan.n_chunks(n_steps) - 1
    q, r = jnp.divmod(jnp.arange(1, points + 1, dtype=jnp.int32) * last, points)
    return q + ((2 * r > points) | ((2 * r == points) & (q % 2 == 1))).astype(jnp.int32)


def _record(carry: Carry, qr) -> dict:
    y = carry.y
    B = y.q1.shape[-1]
    eta = jnp.concatenate(jax.tree.leaves(y.c)) if jax.tree.leaves(y.c) else jnp.zeros((0, B), y.q1.dtype)
    return {
        "q1": y.q1,
        "q1d": y.q1d,
        "q2": y.q2,
        "q2d": y.q2d,
        "eta": eta,
        "u": carry.u,
        "qr": jnp.broadcast_to(qr, y.q1.shape),
    }


# The static arguments of run and start_jacobians (also for the launches that jit around them):
# the stepper is a pytree whose structure is static and whose span is data.
RUN_STATIC = ("shared_delays", "save_stride", "save_points", "jac_points")


@partial(jax.jit, static_argnames=RUN_STATIC)
def run(
    stepper: Stepper,
    params: SimParams,
    ref_rows: SimParams,
    ref_idx,
    *,
    shared_delays: bool,
    save_stride: int = 0,
    save_points: int = 0,
    jac_points: int = 0,
):
    """Simulate the batch ``params`` (leading batch axis B) over ``stepper.span``.

    ``ref_rows``: the batch's distinct reference rows (leading axis R; only ``ref`` and
    ``plant.theta0`` are read), ``ref_idx``: each member's row (None: one row for all).
    ``shared_delays``: every member's delay windows have the same offsets (one slice per read).
    ``save_stride``: record the trajectory every this many steps (0: no trajectory), at
    ``save_points`` points (``SimSettings.save_points``: static, it is the output's shape).
    ``jac_points``: points along the run for the Jacobians (:func:`sample_chunks`).

    Returns (metrics: name -> (B,), trajectory: name -> (B, T, k) or None, the held points
    (``jac_points`` :class:`Held`, for :func:`held_jacobian`) or None).
    """
    loop, h, n_steps = stepper.loop, stepper.span.dt, stepper.span.n_steps
    p, c, ref0, carry = start(stepper, params, ref_rows, ref_idx, shared_delays)
    shared = ref_idx is None
    save = save_stride > 0
    # Row k // stride of the records at each recorded step; the other steps write a spare last row.
    records = (
        jax.tree.map(lambda a: jnp.zeros((save_points + 1,) + a.shape, a.dtype).at[0].set(a), _record(carry, ref0.qr))
        if save
        else None
    )
    samples = sample_chunks(n_steps, jac_points)
    # The points the Jacobians are taken at (by held_jacobian, a program without the step in it)
    helds = (
        jax.tree.map(lambda a: jnp.zeros((jac_points,) + a.shape, a.dtype), held_at(stepper, c, carry, ref0))
        if jac_points
        else None
    )

    def begin(state, index):
        carry = state[0]
        # Re-anchor the perturbation phases exactly at the chunk start.
        carry = dataclasses.replace(carry, phase=phases(c.p, carry.k.astype(p.x0.dtype) * h))
        table = _select_rows(reference_table(loop, ref_rows, carry.k, scan.TIME_CHUNK, h), shared, ref_idx)
        refs = (jax.tree.map(lambda a: a[:, 0], table), jax.tree.map(lambda a: a[:, 1], table))  # (half, end)
        return (carry,) + state[1:], refs

    def step(state, refs):
        carry, wins, records, helds = state
        carry, wins = stepper.step(c, carry, wins, refs)
        if save:
            row = jnp.where(carry.k % save_stride == 0, carry.k // save_stride, save_points)
            records = jax.tree.map(
                lambda r, a: lax.dynamic_update_index_in_dim(r, a, row, 0), records, _record(carry, refs[1].qr)
            )
        return carry, wins, records, helds

    def end(state, index, refs):
        carry, wins, records, helds = state
        hit = samples == index
        # The reference at the carry's time: the end sample of the chunk's last step.
        last = jax.tree.map(
            lambda a: lax.dynamic_index_in_dim(a, carry.k - 1 - index * scan.TIME_CHUNK, 0, False), refs[1]
        )
        put = lambda: jax.tree.map(
            lambda r, a: lax.dynamic_update_index_in_dim(r, a, jnp.argmax(hit), 0),
            helds,
            held_at(stepper, c, carry, last),
        )
        return carry, wins, records, lax.cond(jnp.any(hit), put, lambda: helds)

    state = (carry, stepper.windows(c, carry.buf, carry.k), records, helds)
    carry, _, records, helds = scan.drive(state, n_steps, begin, step, end if jac_points else None)
    status = status_of(carry.flags)
    out = metrics.finish(carry.acc, status)
    out["ambiguous_start"] = (carry.flags & AMBIGUOUS_START_BIT) != 0
    stopped = (carry.flags & NONFINITE_BIT) != 0
    out["t_final"] = jnp.where(stopped, (carry.k_stop - 1).astype(p.x0.dtype) * h, n_steps.astype(p.x0.dtype) * h)
    traj = jax.tree.map(lambda a: jnp.moveaxis(a[:save_points], -1, 0), records) if save else None
    return out, traj, (None if helds is None else tuple(jax.tree.map(lambda a: a[j], helds) for j in range(jac_points)))  # noqa: B023 called within the iteration


@partial(jax.jit, static_argnames="loop")
def held_jacobian(loop: ClosedLoop, params: SimParams, held: Held) -> jax.Array:
    """The closed loop's Jacobian at one held point (:func:`run`'s or :func:`start_points`'):
    (B, S, S). The step is not in this program, so the start and the runs at every step (auto
    steps, verification's refinements) share one compilation of it."""
    p = batch_last(params)
    return jnp.moveaxis(jacobian(loop, p, loop.nominal(p), held), -1, 0)


@jax.jit
def start_points(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, times) -> tuple[Held, ...]:
    """The points that choose the step before a run: t = 0, and the initial state held at the
    ``times`` (points,) along the run with theta there (theta(t) moves the spectrum; the state's
    share is checked by the points :func:`run` takes along the actual run). points + 1 of them,
    for :func:`held_jacobian`. The times and the stepper's span are data: a run's length never
    recompiles this."""
    p, c, ref0, carry = start(stepper, params, ref_rows, ref_idx, True)
    times = jnp.asarray(times, p.x0.dtype)
    at_zero = held_at(stepper, c, carry, ref0)
    along = [p.plant.theta0 + c.pert * phases(p, times[j])[0] for j in range(times.shape[0])]
    return (at_zero, *(dataclasses.replace(at_zero, theta=th) for th in along))


def start_jacobians(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, times) -> jax.Array:
    """The Jacobians at :func:`start_points`: (points + 1, B, S, S)."""
    helds = start_points(stepper, params, ref_rows, ref_idx, times)
    return jnp.stack([held_jacobian(stepper.loop, params, h) for h in helds])
