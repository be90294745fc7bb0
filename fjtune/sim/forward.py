"""The compiled forward program: t = 0, the chunked RK4 scan, the measures, and optionally the
trajectory and the closed loop's Jacobian at a few points along the run.

One jitted function per (structure, settings, layout): the plant, the controller, the
settings and the layout flags are static; every number of every member is data, so new gains,
delays, scales, initial states or references never recompile.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import metrics, scan
from .problem import SimParams, SimSettings
from .step import (NONFINITE_BIT, Carry, Constants, Stepper, batch_last, phases, reference_at_zero, reference_table,
                   status_of)


def _select_rows(tree, shared: bool, idx):
    """A table over the distinct reference rows (trailing axis R) as the step wants it: the one
    row with a trailing axis of 1 (it broadcasts), or every member's row (one gather per chunk,
    not per step)."""
    if shared:
        return jax.tree.map(lambda a: a[..., :1], tree)
    return jax.tree.map(lambda a: jnp.take(a, idx, axis=-1), tree)


def jacobian(stepper: Stepper, c: Constants, carry: Carry, ref, theta=None) -> jax.Array:
    """d(dy/dt)/dy of every member at the carry's time, the delayed states and the switching
    signals held: (S, S, B). Column j is the jvp along e_j for the whole batch (members are
    independent columns), the S columns one vmap (one trace). ``ref``: the reference sample at
    that time; ``theta``: theta there (default: from the carry's phases)."""
    if theta is None:
        theta = c.p.plant.theta0 + c.pert * carry.phase[0]
    k = carry.k - 1  # the end read of the last step is at time t
    forces = stepper.delayed_forces(c, stepper.windows(c, carry.buf, k), k)[1]
    y0 = carry.y
    F = lambda rows: stepper.derivative(c, y0.from_rows(rows), theta, ref, forces, carry.modes, carry.z)[0].rows()
    Y = y0.rows()
    basis = jnp.broadcast_to(jnp.eye(Y.shape[0], dtype=Y.dtype)[:, :, None], (Y.shape[0],) + Y.shape)
    return jax.vmap(lambda e: jax.jvp(F, (Y,), (e,))[1], out_axes=1)(basis)


def sample_chunks(n_steps: int, length: int, points: int) -> tuple[int, ...]:
    """The chunks after which the Jacobian is taken: ``points`` of them, evenly along the run,
    the last one included."""
    total = -(-n_steps // length)
    return tuple(sorted({int(round(v)) for v in np.linspace(0, total - 1, points + 1)[1:]})) if points else ()


def _record(stepper: Stepper, carry: Carry, qr) -> dict:
    y = carry.y
    B = y.q1.shape[-1]
    eta = jnp.concatenate(jax.tree.leaves(y.c)) if jax.tree.leaves(y.c) else jnp.zeros((0, B), y.q1.dtype)
    return {"q1": y.q1, "q1d": y.q1d, "q2": y.q2, "q2d": y.q2d, "eta": eta, "u": carry.u,
            "qr": jnp.broadcast_to(qr, y.q1.shape)}


# The static arguments of run and start_jacobians (also for the launches that jit around them).
RUN_STATIC = ("stepper", "shared_delays", "save_stride", "jac_points")
START_STATIC = ("stepper",)


@partial(jax.jit, static_argnames=RUN_STATIC)
def run(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, *, shared_delays: bool,
        save_stride: int = 0, jac_points: int = 0):
    """Simulate the batch ``params`` (leading batch axis B).

    ``ref_rows``: the batch's distinct reference rows (leading axis R; only ``ref`` and
    ``plant.theta0`` are read), ``ref_idx``: each member's row (None: one row for all). ``shared_delays``: every member's delay windows have the same
    offsets (one slice per read). ``save_stride``: record the trajectory every this many steps
    (0: no trajectory). ``jac_points``: Jacobians along the run (:func:`sample_chunks`).

    Returns (metrics: name -> (B,), trajectory: name -> (B, T, k) or None, Jacobians
    (points, B, S, S) or None).
    """
    s, loop = stepper.settings, stepper.loop
    h, n_steps = s.dt, s.n_steps
    p = batch_last(params)
    c = stepper.constants(p, shared_delays)
    shared = ref_idx is None
    ref0 = _select_rows(reference_at_zero(loop, ref_rows), shared, ref_idx)
    carry = stepper.init(c, ref0)
    first = _record(stepper, carry, ref0.qr) if save_stride > 0 else None
    B, S = p.x0.shape[-1], carry.y.rows().shape[0]
    save = save_stride > 0
    length = scan.chunk_length(n_steps, save_stride if save else 1)
    samples = jnp.asarray(sample_chunks(n_steps, length, jac_points), jnp.int32)
    jacs = jnp.zeros((jac_points, S, S, B), p.x0.dtype) if jac_points else None

    def advance(state, steps: int, index):
        carry, jacs = state
        # Re-anchor the perturbation phases exactly at the chunk start.
        carry = dataclasses.replace(carry, phase=phases(c.p, carry.k.astype(p.x0.dtype) * h))
        table = _select_rows(reference_table(loop, ref_rows, carry.k, steps, h), shared, ref_idx)
        refs = (jax.tree.map(lambda a: a[:, 0], table), jax.tree.map(lambda a: a[:, 1], table))  # (half, end)

        def one(state, r):
            return stepper.step(c, *state, r), None

        state = (carry, stepper.windows(c, carry.buf, carry.k))
        if save:
            blocks, tail = divmod(steps, save_stride)

            def block(state, rs):
                state, _ = lax.scan(one, state, rs)
                return state, _record(stepper, state[0], rs[1].qr[-1])

            split = lambda a: a[: blocks * save_stride].reshape((blocks, save_stride) + a.shape[1:])
            state, ys = lax.scan(block, state, jax.tree.map(split, refs))
            if tail:
                state, _ = lax.scan(one, state, jax.tree.map(lambda a: a[blocks * save_stride :], refs))
        else:
            state, _ = lax.scan(one, state, refs)
            ys = None
        carry = state[0]
        if jac_points:
            hit = samples == index
            last = jax.tree.map(lambda a: a[-1], refs[1])
            jacs = lax.cond(jnp.any(hit),
                            lambda: lax.dynamic_update_index_in_dim(jacs, jacobian(stepper, c, carry, last),
                                                                    jnp.argmax(hit), 0),
                            lambda: jacs)
        return (carry, jacs), ys

    (carry, jacs), outs = scan.drive((carry, jacs), n_steps, length, advance)
    status = status_of(carry.flags)
    out = metrics.finish(carry.acc, status)
    stopped = (carry.flags & NONFINITE_BIT) != 0
    out["t_final"] = jnp.where(stopped, (carry.k_stop - 1).astype(p.x0.dtype) * h, n_steps * h)
    traj = None
    if save:
        parts = [jax.tree.map(lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]), ys) for ys in outs if ys is not None]
        traj = jax.tree.map(lambda a, *b: jnp.moveaxis(jnp.concatenate((a[None],) + b), -1, 0), first, *parts)
    if jac_points:
        jacs = jnp.moveaxis(jacs, -1, 1)
    return out, traj, jacs


def start_stepper(stepper: Stepper) -> Stepper:
    """``stepper`` as :func:`start_jacobians` needs it: the run's length, measuring window,
    recording stride and threshold do not enter the Jacobians at the start, so they are set to
    one value, and runs that differ only in them share one compiled program."""
    s = stepper.settings
    return dataclasses.replace(stepper, settings=dataclasses.replace(
        s, t_end=s.dt, settle=None, save_every=s.dt, divergence_threshold=SimSettings.divergence_threshold))


@partial(jax.jit, static_argnames=START_STATIC)
def start_jacobians(stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, times):
    """The Jacobians that choose the step before a run: at t = 0, and with the initial state
    held at the ``times`` (points,) along the run (theta(t) moves the spectrum; the state's
    share is checked by the Jacobians :func:`run` takes along the actual run). (points + 1, B,
    S, S). The times are data, so a run's length never recompiles this (see :func:`start_stepper`)."""
    p = batch_last(params)
    c = stepper.constants(p, True)
    shared = ref_idx is None
    ref0 = _select_rows(reference_at_zero(stepper.loop, ref_rows), shared, ref_idx)
    carry = stepper.init(c, ref0)
    times = jnp.asarray(times, p.x0.dtype)
    thetas = jnp.concatenate([carry.phase[0][None], jax.vmap(lambda t: phases(p, t)[0])(times)])
    thetas = p.plant.theta0 + c.pert * thetas  # (points + 1, P, B): at t = 0 and along the run
    out = jax.lax.map(lambda th: jacobian(stepper, c, carry, ref0, th), thetas)
    return jnp.moveaxis(out, -1, 1)
