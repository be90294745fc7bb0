"""Forward sensitivities carried in the scan: d(measures)/d(theta) for a few parameters theta.

DiffTune's forward sensitivity propagation, in the engine's batch-last layout. Alongside the
primal carry each step carries m tangents d carry / d theta_j, one per parameter, stacked on a
leading direction axis: (m, rows, B). A step is ``jax.linearize`` of the buffer-free
:meth:`~fjtune.sim.step.Stepper.advance`, its linear map vmapped over the m directions: the
primal, its trigonometry and its Jacobian pieces are computed once and shared by the m
tangents. The delay buffer's tangent is a buffer of its own, (L, m, 6n, B), read by the same
slices and written by the same in-place ``dynamic_update_slice`` as the primal one (vmapping
the buffer write instead would turn it into a scatter).

theta enters through ``param_fn(p, theta) -> p`` on batch-last parameters: the gains (tuning),
the initial state or the disturbance coefficients, anything the step reads from
``Constants.p``; not the perturbations' amplitudes, frequencies or phases and not the delays,
which the run's constants are built from once (use ``jax.jacfwd`` of :func:`forward.run` for
those). Memory is (1 + m) times the forward run's and does not grow with the horizon.

Carry leaves with no tangent (integers, the held switching signs, the square wave's next
switch, the perturbation phases, counts and maxima) ride along as aux data: the maxima are not
differentiated (the smooth stand-ins are the RMS sums and the p-norm of the torque).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

from . import delay, metrics, scan
from .forward import _select_rows
from .params import SimParams
from .status import Status
from .step import Stepper, batch_last, phases, reference_at_zero, reference_table, status_of

# Carry fields whose derivative is zero (held signs, the next square-wave switch, the phases)
# or not wanted (maxima, counts).
_NO_TANGENT = frozenset({"modes", "next_switch", "phase", "max_e", "max_u", "saturated", "peak_x", "count", "count_u"})


def _has_tangent(path, a) -> bool:
    return jnp.issubdtype(a.dtype, jnp.inexact) and not _NO_TANGENT & {getattr(k, "name", None) for k in path}


def _split(tree) -> tuple[list, list]:
    """(leaves with a tangent, other leaves): what is differentiated and what rides along."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [a for k, a in leaves if _has_tangent(k, a)], [a for k, a in leaves if not _has_tangent(k, a)]


def _join(like, reals: list, others: list):
    """The tree of ``like`` rebuilt from :func:`_split`'s two lists."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    r, o = iter(reals), iter(others)
    return jax.tree.unflatten(treedef, [next(r) if _has_tangent(k, a) else next(o) for k, a in leaves])


MEASURES = ("rms_error", "rms_torque", "smooth_peak")


def _smooth(acc: metrics.Accumulator) -> dict:
    e, u = metrics.rms(acc)
    return {"rms_error": e, "rms_torque": u, "smooth_peak": metrics.smooth_peak(acc)}


STATIC = ("shared_delays", "param_fn")  # run's static arguments (also for jits around it)


@partial(jax.jit, static_argnames=STATIC)
def run(
    stepper: Stepper, params: SimParams, ref_rows: SimParams, ref_idx, theta, *, shared_delays: bool, param_fn: Callable
):
    """The batch ``params`` (leading axis B) at ``theta`` (m,): (measures, their derivatives).

    measures: ``rms_error, rms_torque, smooth_peak`` (B,), ``peak_torque`` (the true maximum,
    not differentiated) and ``status``; derivatives: ``d_<measure>`` (B, m) for the three
    smooth ones. ``ref_rows``/``ref_idx``: as :func:`fjtune.sim.forward.run`.
    """
    loop, h = stepper.loop, stepper.span.dt
    c0 = stepper.constants(batch_last(params), shared_delays, ref_rows)
    with_theta = lambda th: dataclasses.replace(c0, p=param_fn(c0.p, th))
    m = theta.shape[0]
    basis = jnp.eye(m, dtype=theta.dtype)
    shared = ref_idx is None
    ref0 = _select_rows(reference_at_zero(loop, ref_rows), shared, ref_idx)
    push = lambda f, primals: jax.vmap(lambda *t: jax.jvp(f, primals, t, has_aux=True), out_axes=(None, 0, None))

    # t = 0: eta(0), u(0) and the buffer's first derivative already depend on theta.
    init = lambda th: _split(stepper.init(with_theta(th), ref0))
    reals, treals, others = push(init, (theta,))(basis)
    like = jax.eval_shape(lambda: stepper.init(c0, ref0))
    carry = _join(like, reals, others)
    tcarry = _join(like, treals, [jnp.zeros((m,) + a.shape, a.dtype) for a in others])
    tbuf = delay.DelayBuffer(rows=jnp.moveaxis(tcarry.buf.rows, 0, 1))  # (L, m, 6n, B)
    core_like = jax.eval_shape(lambda: dataclasses.replace(stepper.init(c0, ref0), buf=None))  # type: ignore[arg-type]  # the buffer travels apart
    tcore = _split(dataclasses.replace(tcarry, buf=None))[0]

    # The windows a step reads are fetched at the end of the step before (after the writes) and
    # carried: read inside the step, the primal buffer's reads feeding only tangents would not
    # be ordered before its in-place write, and XLA would copy the whole buffer every step.
    fetch = lambda carry, tbuf: (stepper.windows(c0, carry.buf, carry.k), stepper.windows(c0, tbuf, carry.k))

    def step(state, refs):
        carry, tcore, tbuf, wins, twins = state  # twins: (m, 6n, B) per slot
        core = dataclasses.replace(carry, buf=None)
        creals, cothers = _split(core)

        def f(r, w, th):
            new, row = stepper.advance(with_theta(th), _join(core_like, r, cothers), w, refs)
            nr, no = _split(new)
            return (nr, row), no

        (nr, row), lin, no = jax.linearize(f, creals, wins, theta, has_aux=True)
        # The residuals (the primal's trigonometry and Jacobian pieces) as whole arrays: fused
        # into the tangent kernels instead, XLA recomputed them for every direction (17 % of the
        # CPU time at 256 members).
        leaves, tree = jax.tree.flatten(lin)
        tnr, trow = jax.vmap(jax.tree.unflatten(tree, lax.optimization_barrier(leaves)))(tcore, twins, basis)
        new = _join(core_like, nr, no)
        carry = dataclasses.replace(new, buf=delay.push_row(carry.buf, new.k, row))
        tbuf = delay.push_row(tbuf, new.k, trow)
        return (carry, tnr, tbuf) + fetch(carry, tbuf)

    def begin(state, index):
        carry = state[0]
        carry = dataclasses.replace(carry, phase=phases(c0.p, carry.k.astype(c0.p.x0.dtype) * h))
        table = _select_rows(reference_table(loop, ref_rows, carry.k, scan.TIME_CHUNK, h), shared, ref_idx)
        return (carry,) + state[1:], (jax.tree.map(lambda a: a[:, 0], table), jax.tree.map(lambda a: a[:, 1], table))

    carry, tcore, *_ = scan.drive((carry, tcore, tbuf) + fetch(carry, tbuf), stepper.span.n_steps, begin, step)
    core = dataclasses.replace(carry, buf=None)
    zeros = [jnp.zeros_like(a) for a in _split(core)[1]]  # the tangents of what has none
    tacc = jax.vmap(lambda t: _join(core_like, t, zeros).acc)(tcore)
    vals, dvals = jax.vmap(lambda ta: jax.jvp(_smooth, (carry.acc,), (ta,)), out_axes=(None, 0))(tacc)
    status = status_of(carry.flags)
    ok = Status.is_ok(status)
    out = {name: jnp.where(ok, vals[name], jnp.inf) for name in MEASURES}
    out |= {f"d_{name}": jnp.moveaxis(dvals[name], 0, -1) for name in MEASURES}
    out["peak_torque"] = jnp.where(ok, carry.acc.max_u, jnp.inf)
    out["status"] = status
    return out
