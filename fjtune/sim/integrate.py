"""The closed loop as a fixed-step RK4 scan with a delay ring buffer and in-step switching.

One member's run is a ``lax.scan``; a batch is its ``vmap``; :func:`run_batch` is jitted with
only the plant, the controller and :class:`SimSettings` static, so new gains, delays, scales,
initial states or references never recompile.

Discontinuities. The Coulomb terms sgn(q1'), sgn(q2') and the square wave sgn(sin w t) are
held at their value at the start of each step ("modes"). When a velocity changes sign, or the
square wave switches, inside a step, the switching instant theta is located (a Newton solve on
the step's cubic Hermite velocity; exactly for the square wave) and the state is corrected by
the effect of the jump over the rest of the step: velocities by (1 - theta) h Delta, positions
by ((1 - theta) h)^2 / 2 Delta, where Delta is the jump in acceleration (exact because d1, d2
are affine in the switching signals). Blind stepping through the switches converges at first
order; this keeps RK4's accuracy up to terms of order h^2 Delta per switch.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..control.base import Controller, Nominal
from ..model.plant import Plant
from ..model.reference import RefSample, reference_sample
from . import delay, metrics
from .problem import SimParams, SimSettings


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    k: jax.Array  # grid index of the current time t = k dt
    x: jax.Array  # plant state [q1, q1', q2, q2']
    c: jax.Array  # controller's continuous state
    z: object  # controller's discrete state
    fx: jax.Array  # dx/dt at (t, x) with the current modes
    fc: jax.Array  # dc/dt there
    u: jax.Array  # input there
    modes: tuple  # (sgn q1', sgn q2', square wave) held over the step
    next_switch: jax.Array  # time of the square wave's next switch
    buf: delay.DelayBuffer
    acc: metrics.Accumulator
    status: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TimeSample:
    """What depends on time alone: the plant's parameters theta(t) and the reference."""

    theta: jax.Array
    ref: RefSample


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Signatures:
    """A batch's distinct time signatures, as rows of its parameters.

    theta(t) depends on theta0 and the perturbations, the reference sample (F0, F0', F0'' from
    the nominal model) on theta0 and the reference only: a Monte-Carlo batch over perturbations
    has one reference row however many theta rows, and the reference is the expensive part.
    """

    theta: SimParams
    ref: SimParams


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    plant: Plant
    controller: Controller
    settings: SimSettings

    # -- pieces --------------------------------------------------------------------------
    def nominal(self, p: SimParams) -> Nominal:
        th0 = p.plant.theta0
        pl = self.plant
        return Nominal(K0=pl.stiffness(th0), J0=pl.actuator_inertia(th0), B0=pl.damping(th0))

    def time_sample(self, p: SimParams, t) -> TimeSample:
        ref = reference_sample(self.plant, p.ref, p.plant.theta0, t)
        return TimeSample(theta=self.plant.theta(t, p.plant), ref=ref)

    def time_table(self, sigs: Signatures, k0, length: int) -> tuple[jax.Array, RefSample]:
        """theta(t) for every row of ``sigs.theta`` and the reference sample for every row of
        ``sigs.ref``, at t_k + dt/2 and t_k + dt for the steps k0 .. k0+length-1.

        Computed for a whole chunk of steps at once, leading axes (row, 2, length): large
        vectorised kernels instead of trigonometry inside every step.
        """
        h = self.settings.dt
        ks = (k0 + jnp.arange(length)).astype(sigs.ref.x0.dtype)
        times = jnp.stack([(ks + 0.5) * h, (ks + 1.0) * h])
        over_times = lambda f: jax.vmap(jax.vmap(f))(times)
        theta = jax.vmap(lambda q: over_times(lambda t: self.plant.theta(t, q.plant)))(sigs.theta)
        ref = jax.vmap(lambda q: over_times(
            lambda t: reference_sample(self.plant, q.ref, q.plant.theta0, t)))(sigs.ref)
        return theta, ref

    @staticmethod
    def member_samples(table: tuple[jax.Array, RefSample], idx) -> tuple[TimeSample, TimeSample]:
        """One member's (half, end) time samples, (length, ...) each, from :meth:`time_table`;
        ``idx`` is the member's (theta row, reference row) in the signatures."""
        theta, ref = table[0][idx[0]], jax.tree.map(lambda a: a[idx[1]], table[1])
        at = lambda j: TimeSample(theta=theta[j], ref=jax.tree.map(lambda a: a[j], ref))
        return at(0), at(1)

    def delayed(self, buf, p: SimParams, k) -> tuple[tuple, tuple]:
        """((x(t+dt/2-tau1), x(t+dt/2-tau2)), (x(t+dt-tau1), x(t+dt-tau2))) at t = k dt."""
        dt = self.settings.dt
        pos = k + 0.5 - p.plant.tau / dt
        (h1, e1), (h2, e2) = (delay.read_step(buf, pos[j], k, dt) for j in range(2))
        return (h1, h2), (e1, e2)

    def derivatives(self, ts: TimeSample, x, c, z, xd, modes, nom, p: SimParams):
        """(dx/dt, dc/dt, u) of the closed loop."""
        n = self.plant.n
        u, dc = self.controller.step(x[:n], x[2 * n : 3 * n], c, z, ts.ref, p.gains, nom)
        q1dd, q2dd = self.plant.accelerations(ts.theta, x, u, xd[0], xd[1], modes, p.plant)
        dx = jnp.concatenate([x[n : 2 * n], q1dd, x[3 * n :], q2dd])
        return dx, dc, u

    def blind_modes(self, t, x):
        """sgn of the velocities and of sin(w t) at this very point (sgn 0 = 0)."""
        n = self.plant.n
        return (jnp.sign(x[n : 2 * n]), jnp.sign(x[3 * n :]), jnp.sign(jnp.sin(self.plant.square_wave_freq * t)))

    # -- t = 0 ---------------------------------------------------------------------------
    def init(self, p: SimParams) -> Carry:
        s, n = self.settings, self.plant.n
        dtype = p.x0.dtype
        nom = self.nominal(p)
        ts0 = self.time_sample(p, jnp.zeros((), dtype))
        ref0 = ts0.ref
        x0 = p.x0
        c0, z0 = self.controller.init(x0[:n], x0[2 * n : 3 * n], ref0, p.gains, p.eta0, p.sample_time)
        xd = (x0, x0)  # constant history
        zero = jnp.zeros(n, dtype)
        # sgn(0) at t = 0: the sign the velocity takes as it leaves 0 (that of the acceleration
        # computed with sgn(0) = 0); the square wave takes its value on (0, pi/w).
        one = jnp.ones((), dtype)
        a0, _, _ = self.derivatives(ts0, x0, c0, z0, xd, (zero, zero, one), nom, p)
        v0 = jnp.concatenate([x0[n : 2 * n], x0[3 * n :]])
        lean = jnp.concatenate([a0[n : 2 * n], a0[3 * n :]])
        sv = jnp.where(v0 != 0, jnp.sign(v0), jnp.where(lean < 0, -1.0, 1.0)).astype(dtype)
        modes = (sv[:n], sv[n:], one)
        if s.switching == "blind":
            modes = self.blind_modes(0.0, x0)
        fx, fc, u = self.derivatives(ts0, x0, c0, z0, xd, modes, nom, p)
        acc = metrics.update(metrics.start(dtype), x0[:n] - ref0.qr, u, s.settle_time <= 0)
        return Carry(
            k=jnp.zeros((), jnp.int32), x=x0, c=c0, z=z0, fx=fx, fc=fc, u=u, modes=modes,
            next_switch=jnp.asarray(math.pi / self.plant.square_wave_freq, dtype),
            buf=delay.init(x0, fx, s.buffer_len), acc=acc,
            status=jnp.zeros((), jnp.int32),
        )

    # -- one step ------------------------------------------------------------------------
    def step(self, carry: Carry, p: SimParams, half: TimeSample, end: TimeSample) -> Carry:
        """Advance one step of dt; ``half``, ``end``: time samples at t + dt/2 and t + dt."""
        s, n = self.settings, self.plant.n
        h = s.dt
        k = carry.k
        t = k * h
        nom = self.nominal(p)
        x, c, z, modes = carry.x, carry.c, carry.z, carry.modes
        xd_half, xd_end = self.delayed(carry.buf, p, k)

        def f(tt, xx, cc, xd, ts):
            m = self.blind_modes(tt, xx) if s.switching == "blind" else modes
            return self.derivatives(ts, xx, cc, z, xd, m, nom, p)[:2]

        k1x, k1c = carry.fx, carry.fc
        k2x, k2c = f(t + h / 2, x + h / 2 * k1x, c + h / 2 * k1c, xd_half, half)
        k3x, k3c = f(t + h / 2, x + h / 2 * k2x, c + h / 2 * k2c, xd_half, half)
        k4x, k4c = f(t + h, x + h * k3x, c + h * k3c, xd_end, end)
        x_new = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        c_new = c + h / 6 * (k1c + 2 * k2c + 2 * k3c + k4c)

        next_switch = carry.next_switch
        if s.switching == "corrected":
            x_new, modes, next_switch = self.place_switches(t, x, k1x, x_new, k4x, modes, next_switch, end.theta, p)
        k_new = k + 1
        z_new = self.controller.sample(k_new, h, x_new[:n], x_new[2 * n : 3 * n], z, p.sample_time)
        if s.switching == "blind":
            modes = self.blind_modes(t + h, x_new)
        fx, fc, u = self.derivatives(end, x_new, c_new, z_new, xd_end, modes, nom, p)

        # A member that leaves the threshold or turns non-finite stops where it was.
        finite = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(c_new)) & jnp.all(jnp.isfinite(u))
        big = jnp.linalg.norm(x_new) > s.divergence_threshold
        alive = carry.status == metrics.OK
        status = jnp.where(
            alive & ~finite, metrics.NONFINITE, jnp.where(alive & big, metrics.DIVERGED, carry.status)
        )
        take = alive & finite & ~big
        acc = metrics.update(carry.acc, x_new[:n] - end.ref.qr, u, (t + h) >= s.settle_time - 1e-9 * h)
        sel = lambda new, old: jax.tree.map(lambda a, b: jnp.where(take, a, b), new, old)
        new = Carry(
            k=k_new, x=sel(x_new, x), c=sel(c_new, c), z=sel(z_new, z), fx=sel(fx, carry.fx),
            fc=sel(fc, carry.fc), u=sel(u, carry.u), modes=sel(modes, carry.modes),
            next_switch=sel(next_switch, carry.next_switch),
            buf=delay.push(carry.buf, k_new, x_new, fx), acc=sel(acc, carry.acc), status=status,
        )
        return new

    def place_switches(self, t, x, fx0, x1, fx1, modes, next_switch, theta1, p: SimParams):
        """Correct the frozen-mode step for switches inside it; returns (x1, modes, next_switch)."""
        n, h = self.plant.n, self.settings.dt
        vel = lambda a: jnp.concatenate([a[n : 2 * n], a[3 * n :]])
        v0, a0, v1, a1 = vel(x), vel(fx0), vel(x1), vel(fx1)
        mv = jnp.concatenate([modes[0], modes[1]])
        crossed = (v1 * mv) < 0
        theta_v = _hermite_root(v0, h * a0, v1, h * a1)
        sw_crossed = next_switch <= t + h
        theta_sw = jnp.clip((next_switch - t) / h, 0.0, 1.0)
        rest_v = jnp.where(crossed, (1 - theta_v) * h, 0.0)
        rest_sw = jnp.where(sw_crossed, (1 - theta_sw) * h, 0.0)
        dv = -2 * mv  # change of each velocity sign
        dsw = -2 * modes[2]

        def jump(w_v, w_sw):
            dm = ((dv * w_v)[:n], (dv * w_v)[n:], dsw * w_sw)
            return self.plant.switch_jump(theta1, x1, modes, dm, p.plant)

        dq1d, dq2d = jump(rest_v, rest_sw)  # velocity change over the rest of the step
        dq1, dq2 = jump(rest_v**2 / 2, rest_sw**2 / 2)  # its integral: position change
        x1 = x1 + jnp.concatenate([dq1, dq1d, dq2, dq2d])
        mv = jnp.where(crossed, -mv, mv)
        modes = (mv[:n], mv[n:], jnp.where(sw_crossed, -modes[2], modes[2]))
        period = math.pi / self.plant.square_wave_freq
        return x1, modes, jnp.where(sw_crossed, next_switch + period, next_switch)


def _hermite_basis(s):
    """The cubic Hermite basis on [0, 1] at s, (h00, h10, h01, h11), and its derivative."""
    s2, s3 = s * s, s * s * s
    value = (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, 3 * s2 - 2 * s3, s3 - s2)
    slope = (6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 6 * s - 6 * s2, 3 * s2 - 2 * s)
    return value, slope


@partial(jax.custom_jvp, nondiff_argnums=(4,))
def _hermite_root(v0, d0, v1, d1, iters: int = 3):
    """s in [0, 1] where the cubic Hermite through (v0, d0) and (v1, d1) vanishes (Newton)."""
    s = jnp.clip(v0 / jnp.where(v0 == v1, 1.0, v0 - v1), 0.0, 1.0)
    for _ in range(iters):
        (b0, b1, b2, b3), (c0, c1, c2, c3) = _hermite_basis(s)
        val = b0 * v0 + b1 * d0 + b2 * v1 + b3 * d1
        der = c0 * v0 + c1 * d0 + c2 * v1 + c3 * d1
        s = jnp.clip(s - val / jnp.where(der == 0, 1.0, der), 0.0, 1.0)
    return s


@_hermite_root.defjvp
def _hermite_root_jvp(iters, primals, tangents):
    # The implicit function theorem at the root (zero where it is clipped to an end): a small
    # expression, where differentiating through the Newton iterations gives the sensitivity
    # scan a tangent graph that costs more than the rest of its step.
    s = _hermite_root(*primals, iters)
    (b0, b1, b2, b3), (c0, c1, c2, c3) = _hermite_basis(s)
    v0, d0, v1, d1 = primals
    der = c0 * v0 + c1 * d0 + c2 * v1 + c3 * d1
    tv0, td0, tv1, td1 = tangents
    ds = -(b0 * tv0 + b1 * td0 + b2 * tv1 + b3 * td1) / jnp.where(der == 0, 1.0, der)
    return s, jnp.where((s > 0) & (s < 1) & (der != 0), ds, 0.0)


TIME_CHUNK = 128  # steps whose time samples are computed together


def _record(loop: ClosedLoop, carry: Carry, ts: TimeSample) -> dict:
    n = loop.plant.n
    x = carry.x
    return {
        "q1": x[:n], "q1d": x[n : 2 * n], "q2": x[2 * n : 3 * n], "q2d": x[3 * n :],
        "eta": carry.c, "u": carry.u, "qr": ts.ref.qr,
    }


def run_one(loop: ClosedLoop, p: SimParams, sigs: Signatures, idx, save: bool):
    """One member: (metrics dict, trajectory dict or None).

    ``sigs`` holds the batch's distinct time signatures (what theta(t) and the reference depend
    on) and ``idx`` this member's rows in them: time samples are computed once per signature
    and chunk of steps, not once per member and step.
    """
    s = loop.settings
    stride = s.save_stride if save else 1
    chunk = stride * max(1, TIME_CHUNK // stride)
    n_chunks, rest = divmod(s.n_steps, chunk)

    def advance(cr: Carry, length: int):
        """``length`` steps from cr; records every ``stride`` steps when saving."""
        half, end = loop.member_samples(loop.time_table(sigs, cr.k, length), idx)
        blocks, tail = divmod(length, stride)

        def steps(c0, samples):
            def one(c, hs_es):
                return loop.step(c, p, *hs_es), None

            c1, _ = lax.scan(one, c0, samples)
            return c1, (_record(loop, c1, jax.tree.map(lambda a: a[-1], samples[1])) if save else None)

        split = lambda a: a[: blocks * stride].reshape((blocks, stride) + a.shape[1:])
        cr, ys = lax.scan(steps, cr, jax.tree.map(split, (half, end)))
        if tail:
            cr, _ = steps(cr, jax.tree.map(lambda a: a[blocks * stride :], (half, end)))
        return cr, ys

    carry = loop.init(p)
    ys_all = []
    if n_chunks:
        carry, ys = lax.scan(lambda cr, _: advance(cr, chunk), carry, None, length=n_chunks)
        ys_all.append(jax.tree.map(lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]), ys))
    if rest:
        carry, ys = advance(carry, rest)
        ys_all.append(ys)
    out = metrics.finish(carry.acc, carry.status)
    out["t_final"] = carry.k * s.dt
    traj = None
    if save:
        first = _record(loop, loop.init(p), loop.time_sample(p, jnp.zeros((), p.x0.dtype)))
        traj = jax.tree.map(lambda a, *b: jnp.concatenate((a[None],) + b), first, *ys_all)
    return out, traj


def _distinct(params: SimParams, parts: list) -> tuple[SimParams, np.ndarray]:
    """(one member per distinct row of ``parts``, padded to a power of two or to the batch
    size, whichever is smaller, so that batches share compiled programs; each member's row)."""
    rows = np.concatenate([np.asarray(a).reshape(a.shape[0], -1) for a in parts], axis=1)
    _, first, idx = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    size = min(1 << (len(first) - 1).bit_length(), len(rows))
    first = np.concatenate([first, np.full(size - len(first), first[0])])
    return jax.tree.map(lambda a: a[first], params), idx.reshape(-1).astype(np.int32)


def time_signatures(params: SimParams) -> tuple[Signatures, np.ndarray]:
    """(the batch's :class:`Signatures`, each member's (theta row, reference row)): a host-side
    dedupe, so that time samples are computed once per signature and chunk of steps."""
    pl, ref = params.plant, params.ref
    theta, i_theta = _distinct(params, [pl.theta0, pl.pert_amp * pl.scales[:, :1], pl.pert_freq, pl.pert_phase])
    refs, i_ref = _distinct(params, [pl.theta0, ref.omega[:, None], ref.amplitude, ref.phase, ref.offset])
    return Signatures(theta=theta, ref=refs), np.stack([i_theta, i_ref], axis=1)


@partial(jax.jit, static_argnums=(0, 4))
def run_batch(loop: ClosedLoop, params: SimParams, sigs: Signatures, idx, save: bool):
    """vmap of :func:`run_one` over the leading axis of ``params`` and ``idx``."""
    return jax.vmap(lambda p, i: run_one(loop, p, sigs, i, save))(params, idx)
