"""The batch-level RK4 step of the closed loop: whole-batch vectors, per-member physics vmapped.

Layout (batch-last): every state component is a row of a (rows, B) array, the delay buffer is
(L, 6n, B), the step index k is one scalar for the whole batch. The per-member functions of
:class:`~fjtune.sim.closed_loop.ClosedLoop` (and the plant's and controller's under them) act
elementwise on trailing batch axes, so they are called on whole-batch vectors as they are: one
robot's equations, evaluated for every member at once. (``jax.vmap`` over the trailing axis
would move the batch to the front inside the per-member code and make XLA transpose between
layouts.) The RK4 combination, the delay buffer (an in-place ``dynamic_update_slice`` per step,
slices for the reads) and the measures act on the same vectors: XLA fuses a step into a few
wide loops.

Time-only inputs. theta(t) = theta0 + s amp sin(w t + phi) is advanced by rotating the phases'
(sin, cos) by w dt/2 and w dt each step (no trigonometry in the step; exact values are taken
again at every chunk start, so rounding cannot accumulate). The reference sample (qr, F0, F0',
F0'' from the nominal model: nested derivatives, the expensive part) is tabulated per chunk of
steps for the batch's distinct references (:mod:`.scan`) and enters the step as data.

Verdicts (errors as values): a member whose numbers turn non-finite stops accumulating
measures; one that exceeds ``divergence_threshold`` keeps integrating, so a transient that goes
past it and comes back is told from growth without bound (:func:`status_of`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .. import fusion
from ..control.base import Nominal
from ..model.reference import RefSample, reference_sample
from . import delay, metrics
from .closed_loop import ClosedLoop, State, axpy
from .params import SimParams, SimSettings, Span, StepSettings
from .status import Status

# Flag bits of a member's run (reduced to a Status by status_of).
NONFINITE_BIT, OVER_BIT, OVER_IN_WINDOW_BIT = 1, 2, 4
AMBIGUOUS_START_BIT = 8  # not a failure: the start can leave a switching surface more than one way
# From this many joints RK4's stages run as a loop (Stepper.stages).
STAGE_LOOP_JOINTS = 4


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Constants:
    """What one run needs besides its carry, fixed for the whole run (batch-last)."""

    p: SimParams  # every leaf (..., B)
    nom: Nominal  # (n, B) each
    reads1: delay.Reads  # H1's delay
    reads2: delay.Reads  # H2's delay
    pert: Float[Array, "P B"]  # s * amp: theta = theta0 + pert * sin(phase)
    rot: Float[Array, "2 2 P B"]  # [half|full step, cos|sin] of w dt/2 and w dt


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    k: Int[Array, ""]  # grid index of the current time t = k dt (shared)
    y: State  # the plant's q1, q1', q2, q2' and the controller's state, each (rows, B)
    f: State  # dy/dt at (t, y) with the held modes
    u: Float[Array, "n B"]  # commanded torque there
    z: object  # controller's discrete state, leaves (..., B)
    modes: tuple  # (sgn q1', sgn q2', square wave), each (n, B) / (B,), held over the step
    next_switch: Float[Array, " B"]  # time of the square wave's next switch
    phase: Float[Array, "2 P B"]  # (sin, cos) of the perturbations' phases w t + phi at t
    buf: delay.DelayBuffer
    acc: metrics.Accumulator
    flags: Int[Array, " B"]  # NONFINITE_BIT | OVER_BIT | OVER_IN_WINDOW_BIT | AMBIGUOUS_START_BIT
    k_stop: Int[Array, " B"]  # first grid index with a non-finite number (huge if none)


def batch_last(tree):
    """(B, ...) leaves to (..., B)."""
    return jax.tree.map(lambda a: jnp.moveaxis(a, 0, -1), tree)


def phases(p: SimParams, t) -> Float[Array, "2 P B"]:
    """(sin, cos) of w t + phi, exactly (batch-last params)."""
    arg = p.plant.pert_freq * t + p.plant.pert_phase
    return jnp.stack([jnp.sin(arg), jnp.cos(arg)])


@dataclasses.dataclass(frozen=True)
class Stepper:
    """The step of one compiled program, a pytree: the closed loop's structure and the step's
    settings are static (part of the program), the run's :class:`~.problem.Span` is data (a new
    step with the same buffer length, a new length, window or threshold runs the same program);
    the numbers are in :class:`Constants`."""

    loop: ClosedLoop
    settings: StepSettings
    span: Span

    @classmethod
    def of(cls, loop: ClosedLoop, settings: SimSettings) -> Stepper:
        return cls(loop, settings.program(), settings.span())

    @property
    def blind(self) -> bool:
        return self.settings.switching == "blind"

    # -- pieces ----------------------------------------------------------------------------
    def constants(self, p: SimParams, shared_delays: bool, ref_rows: SimParams) -> Constants:
        """Per-run constants of the batch-last params ``p``. ``ref_rows``: the batch's distinct
        reference rows (leading axis), members of the batch replicated on every device: with
        shared delays the windows' one offset is their first row's. (Member 0's would live on
        one device only: an all-reduce in every program split over devices, and XLA:CPU's two
        devices, with many chunks queued, could wait on each other there until it aborted.)"""
        h = self.span.dt
        w = p.plant.pert_freq
        rot = jnp.stack(
            [jnp.stack([jnp.cos(w * h / 2), jnp.sin(w * h / 2)]), jnp.stack([jnp.cos(w * h), jnp.sin(w * h)])]
        )
        tau = p.plant.tau
        anchor = ref_rows.plant.tau[0] if shared_delays else (None, None)
        return Constants(
            p=p,
            nom=self.loop.nominal(p),
            reads1=delay.reads(tau[0], h, anchor[0]),
            reads2=delay.reads(tau[1], h, anchor[1]),
            pert=p.plant.scales[0] * p.plant.pert_amp,
            rot=rot,
        )

    def derivative(self, c: Constants, y: State, theta, ref: RefSample, forces, modes, z):
        """(dy/dt, u) of every member (``ref`` fields (n, B) or (n, 1): shared)."""
        return self.loop.derivative(y, theta, ref, forces[0], forces[1], modes, z, c.nom, c.p)

    def windows(self, c: Constants, buf: delay.DelayBuffer, k):
        """The stored rows the step at t = k dt reads, for both delays (slices or gathers:
        the only part of a step that touches the buffer besides the push)."""
        return delay.window(buf, c.reads1, k), delay.window(buf, c.reads2, k)

    def delayed_forces(self, c: Constants, wins, k):
        """((H1, H2) at t + dt/2, (H1, H2) at t + dt) from the step's :meth:`windows`: once per
        time point, shared by the RK4 stages there."""
        x0 = self.history(c)
        x1h, x1e = delay.combine(wins[0], c.reads1, k, x0, 2)
        x2h, x2e = delay.combine(wins[1], c.reads2, k, x0, 4)
        forces = self.loop.plant.delayed_forces
        return forces(x1h, x2h, c.p.plant), forces(x1e, x2e, c.p.plant)

    def history(self, c: Constants) -> tuple:
        """The constant history before t = 0: (q1, q1', q2, q2') of x0."""
        n, x0 = self.loop.n, c.p.x0
        return tuple(x0[i * n : (i + 1) * n] for i in range(4))

    def stage_modes(self, modes, t, y: State):
        if not self.blind:
            return modes
        s1, s2, sw = self.loop.blind_modes(t, y)
        return s1, s2, jnp.broadcast_to(sw, y.q1.shape[-1:])

    # -- t = 0 -------------------------------------------------------------------------------
    def init(self, c: Constants, ref0: RefSample) -> Carry:
        """The carry at t = 0; ``ref0``: the reference sample at t = 0 (fields (n, B) or (n, 1))."""
        loop, s, p = self.loop, self.settings, c.p
        B = p.x0.shape[-1]
        dtype = p.x0.dtype
        y0, z0 = loop.initial_state(p, ref0)
        x0 = self.history(c)
        forces = loop.plant.delayed_forces(x0[:2], x0, p.plant)  # constant history
        theta0 = p.plant.theta0 + c.pert * jnp.sin(p.plant.pert_phase)
        s1, s2, sw = loop.initial_modes(y0, theta0, ref0, forces[0], forces[1], z0, c.nom, p, blind=self.blind)
        modes = (s1, s2, jnp.broadcast_to(sw, (B,)))
        ambiguous = jnp.zeros(B, bool) if self.blind else loop.ambiguous_start(y0, theta0, ref0, *forces, z0, c.nom, p)
        f0, u0 = self.derivative(c, y0, theta0, ref0, forces, modes, z0)
        acc = metrics.update(
            metrics.start(B, dtype),
            y0.q1 - ref0.qr,
            u0,
            jnp.sqrt(jnp.sum(p.x0 * p.x0, axis=0)),
            jnp.asarray(self.span.settle_time <= 0),
            jnp.ones(B, bool),
            p.plant.torque_limit,
        )
        return Carry(
            k=jnp.zeros((), jnp.int32),
            y=y0,
            f=f0,
            u=u0,
            z=z0,
            modes=modes,
            next_switch=jnp.broadcast_to(loop.first_switch(dtype), (B,)),
            phase=phases(p, jnp.zeros((), dtype)),
            buf=delay.init(y0.x, f0.q1d, f0.q2d, s.buffer_len),
            acc=acc,
            flags=jnp.where(ambiguous, AMBIGUOUS_START_BIT, 0).astype(jnp.int32),
            k_stop=jnp.full(B, jnp.iinfo(jnp.int32).max, jnp.int32),
        )

    # -- one step ----------------------------------------------------------------------------
    def stages(self, F, y: State, t, k1: State, half: tuple, end: tuple) -> tuple[State, State, State]:
        """RK4's stages k2, k3, k4 after ``k1``: ``F(y + a k, t + a, *inputs)`` at a = h/2, h/2,
        h with the inputs at t + h/2 (``half``) and t + h (``end``). For robots of
        :data:`STAGE_LOOP_JOINTS` joints or more they run as one loop over the three, so that
        the closed loop's derivative, most of the step's program there, is compiled once instead
        of three times (docs/performance.md, "RK4's stages as one loop"); below it, inlined,
        which runs a lone member faster."""
        h = self.span.dt
        if self.loop.n < STAGE_LOOP_JOINTS:
            k2 = F(axpy(h / 2, k1, y), t + h / 2, *half)
            k3 = F(axpy(h / 2, k2, y), t + h / 2, *half)
            return k2, k3, F(axpy(h, k3, y), t + h, *end)
        inputs = jax.tree.map(lambda a, b: jnp.stack([a, a, b]), half, end)
        offsets = jnp.stack([h / 2, h / 2, h]).astype(y.q1.dtype)

        def stage(k_prev, x):
            a, inp = x
            k = F(axpy(a, k_prev, y), t + a, *inp)
            return k, k

        _, ks = jax.lax.scan(stage, k1, (offsets, inputs))
        k2, k3, k4 = (jax.tree.map(lambda a, i=i: a[i], ks) for i in range(3))
        return k2, k3, k4

    def step(self, c: Constants, carry: Carry, wins, refs: tuple[RefSample, RefSample]):
        """Advance every member by dt: (the carry at t + dt, the next step's :meth:`windows`).

        ``wins``: this step's windows, fetched by the step before after its write; ``refs``:
        reference samples at t + dt/2 and t + dt. Read at the top of the step instead, the
        reads would not be ordered before the write whenever only a derivative uses them (under
        ``jax.jacfwd``), and XLA would copy the whole buffer every step."""
        new, row = self.advance(c, dataclasses.replace(carry, buf=None), wins, refs)  # type: ignore[arg-type]  # the buffer travels apart
        buf = delay.push_row(carry.buf, new.k, row)
        return dataclasses.replace(new, buf=buf), self.windows(c, buf, new.k)

    def advance(self, c: Constants, carry: Carry, wins, refs: tuple[RefSample, RefSample]):
        """The step without the buffer: (the carry at t + dt with ``buf=None``, the row to
        store for grid point k + 1). ``wins``: :meth:`windows` at this step. Pure in its
        inputs, so the sensitivities differentiate exactly this."""
        loop, s = self.loop, self.settings
        h = self.span.dt
        k, y, z = carry.k, carry.y, carry.z
        t = k.astype(y.q1.dtype) * h
        ref_half, ref_end = refs

        # theta(t + h/2), theta(t + h): rotations of the phases (no trigonometry here)
        sn, cs = carry.phase[0], carry.phase[1]
        (ch, sh), (c1, s1) = c.rot[0], c.rot[1]
        theta0 = c.p.plant.theta0
        s_end, c_end = sn * c1 + cs * s1, cs * c1 - sn * s1
        # Read by nearly every kernel of the step: computed once (XLA would repeat it in each).
        th_half, th_end = fusion.computed_once(
            (theta0 + c.pert * (sn * ch + cs * sh), theta0 + c.pert * s_end), fusion.runtime_one(t)
        )

        f_half, f_end = self.delayed_forces(c, wins, k)
        modes = carry.modes
        # Under the sensitivities each stage's tangents are kept as arrays (the primal's code is
        # unchanged): fused into the later stages' tangent kernels, they were recomputed there.
        one = fusion.runtime_one(t)
        F = lambda yy, tt, th, ref, frc: fusion.tangents_computed_once(
            self.derivative(c, yy, th, ref, frc, self.stage_modes(modes, tt, yy), z)[0], one
        )
        k1 = carry.f
        k2, k3, k4 = self.stages(F, y, t, k1, (th_half, ref_half, f_half), (th_end, ref_end, f_end))
        y_new = jax.tree.map(lambda a, b1, b2, b3, b4: a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4), y, k1, k2, k3, k4)

        next_switch = carry.next_switch
        if s.switching == "corrected":
            y_new, modes, next_switch = loop.place_switches(t, h, y, k1, y_new, k4, modes, next_switch, th_end, c.p)
        k_new = k + 1
        z_new = loop.controller.sample(k_new, h, y_new.q1, y_new.q2, z, c.p.sample_time)
        modes = self.stage_modes(modes, t + h, y_new)
        f_new, u_new = self.derivative(c, y_new, th_end, ref_end, f_end, modes, z_new)

        # Verdicts as values: non-finite members stop accumulating; big ones keep integrating.
        finite = jnp.all(
            jnp.stack([jnp.all(jnp.isfinite(a), axis=0) for a in (*jax.tree.leaves(y_new), u_new)]), axis=0
        )
        x_norm = jnp.sqrt(sum(jnp.sum(a * a, axis=0) for a in y_new.x))
        alive = (carry.flags & NONFINITE_BIT) == 0
        take = alive & finite
        in_window = (t + h) >= self.span.settle_time - 1e-9 * h
        big = take & (x_norm > self.span.threshold)
        flags = (
            carry.flags
            | jnp.where(alive & ~finite, NONFINITE_BIT, 0)
            | jnp.where(big, OVER_BIT, 0)
            | jnp.where(big & in_window, OVER_IN_WINDOW_BIT, 0)
        )
        acc = metrics.update(carry.acc, y_new.q1 - ref_end.qr, u_new, x_norm, in_window, take, c.p.plant.torque_limit)
        new = Carry(
            k=k_new,
            y=y_new,
            f=f_new,
            u=u_new,
            z=z_new,
            modes=modes,
            next_switch=next_switch,
            phase=jnp.stack([s_end, c_end]),
            buf=None,  # type: ignore[arg-type]
            acc=acc,  # type: ignore[arg-type]  # the buffer travels apart
            flags=flags,
            k_stop=jnp.where(alive & ~finite, k_new, carry.k_stop),
        )
        return new, delay.layout(y_new.x, f_new.q1d, f_new.q2d)


jax.tree_util.register_dataclass(Stepper, data_fields=["span"], meta_fields=["loop", "settings"])


def status_of(flags: Int[Array, " B"]) -> Int[Array, " B"]:
    """Status from a run's flags: non-finite after passing the threshold, or above it in the
    settle window, is growth (diverged); non-finite below it is a numerical failure; a
    transient that passed the threshold before the window and came back is ok."""
    nonfinite = (flags & NONFINITE_BIT) != 0
    over = (flags & OVER_BIT) != 0
    grew = (nonfinite & over) | ((flags & OVER_IN_WINDOW_BIT) != 0)
    return jnp.where(grew, Status.DIVERGED, jnp.where(nonfinite, Status.NONFINITE, Status.OK)).astype(jnp.int32)


def _reference_on(loop: ClosedLoop, rows: SimParams, t) -> RefSample:
    """The reference sample of every row at the times ``t`` (T,): fields (n, T, R). The model's
    functions act elementwise on a trailing batch axis, so the (time, row) pairs are one flat
    batch, and a jvp along t with unit tangents gives every pair's own derivatives. (A vmap
    over times and rows computes the same numbers, but re-traces the nested derivatives' large
    program to batch it: most of a program's tracing time.)"""
    T, R = t.shape[0], rows.x0.shape[0]
    flat = lambda a: jnp.broadcast_to(jnp.moveaxis(a, 0, -1)[..., None, :], a.shape[1:] + (T, R)).reshape(
        a.shape[1:] + (T * R,)
    )
    ref, theta0 = jax.tree.map(flat, rows.ref), flat(rows.plant.theta0)
    out = reference_sample(loop.controller_plant, ref, theta0, jnp.broadcast_to(t[:, None], (T, R)).reshape(T * R))
    return jax.tree.map(lambda a: a.reshape(a.shape[:-1] + (T, R)), out)


def reference_table(loop: ClosedLoop, rows: SimParams, k0, length: int, dt: float | Float[Array, ""]) -> RefSample:
    """The reference sample at t_k + dt/2 and t_k + dt for steps k0 .. k0 + length - 1 and every
    row of ``rows`` (leading axis R): fields (length, 2, n, R). Whole-chunk vectorised kernels
    instead of nested derivatives inside every step."""
    ks = (k0 + jnp.arange(length)).astype(rows.x0.dtype)
    times = jnp.stack([(ks + 0.5) * dt, (ks + 1.0) * dt], axis=1)  # (length, 2)
    out = _reference_on(loop, rows, times.reshape(2 * length))  # (n, 2 length, R)
    return jax.tree.map(lambda a: jnp.moveaxis(a.reshape((a.shape[0], length, 2, a.shape[-1])), 0, 2), out)


def reference_at_zero(loop: ClosedLoop, rows: SimParams) -> RefSample:
    """The reference sample at t = 0 for every row: fields (n, R)."""
    return jax.tree.map(lambda a: a[:, 0], _reference_on(loop, rows, jnp.zeros((1,), rows.x0.dtype)))
