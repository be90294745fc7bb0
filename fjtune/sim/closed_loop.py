"""One member's closed loop: plant (1)-(2) driven by a controller, as per-member functions.

Everything here works on one member's vectors (x is [q1, q1', q2, q2'] of shape (4n,)); the
batch-level step (:mod:`.step`) vmaps these functions over the trailing batch axis, so a batch
runs as whole-batch vector operations while the physics reads as one robot's equations.

Discontinuities. The Coulomb terms sgn(q1'), sgn(q2') and the square wave sgn(sin w t) are
held at their value at the start of each step ("modes"). When a velocity changes sign, or the
square wave switches, inside a step, the switching instant theta is located (a Newton solve on
the step's cubic Hermite velocity; exactly for the square wave) and the state is corrected by
the effect of the jump over the rest of the step: velocities by (1 - theta) h Delta, positions
by ((1 - theta) h)^2 / 2 Delta, where Delta is the jump in acceleration (exact because d1, d2
are affine in the switching signals). Blind stepping through the switches converges at first
order; this keeps RK4's accuracy up to terms of order h^2 Delta per switch.

Torque saturation (``plant.torque_limit``) is continuous in u: a step that enters or leaves
saturation has a kink (not a jump) in the right-hand side inside it, which RK4 integrates with
an O(h^2)-per-crossing error; crossings are not located.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from ..control.base import Controller, Nominal
from ..model.plant import Plant
from ..model.reference import RefSample
from . import hermite
from .problem import SimParams


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """Plant and controller structure (static under jit); numbers come in per member."""

    plant: Plant
    controller: Controller

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def size(self) -> int:
        """Length of the continuous state y = [x, c]: the plant's 4n and the controller's."""
        return 4 * self.n + self.controller.continuous_size(self.n)

    def nominal(self, p: SimParams) -> Nominal:
        th0, pl = p.plant.theta0, self.plant
        return Nominal(K0=pl.stiffness(th0), J0=pl.actuator_inertia(th0), B0=pl.damping(th0))

    def derivative(self, y, theta, ref: RefSample, h1, h2, modes, z, nom: Nominal, p: SimParams):
        """(dy/dt, u) of the closed loop at one time: the controller's u and dc/dt, then the
        plant's (1)-(2) under u. ``h1``, ``h2``: the delayed forces at this time."""
        n = self.n
        x, c = y[: 4 * n], y[4 * n :]
        u, dc = self.controller.step(x[:n], x[2 * n : 3 * n], c, z, ref, p.gains, nom)
        q1dd, q2dd = self.plant.accelerations(theta, x, u, h1, h2, modes, p.plant)
        return jnp.concatenate([x[n : 2 * n], q1dd, x[3 * n :], q2dd, dc]), u

    def blind_modes(self, t, x):
        """sgn of the velocities and of sin(w t) at this very point (sgn 0 = 0)."""
        n = self.n
        return (jnp.sign(x[n : 2 * n]), jnp.sign(x[3 * n :]), jnp.sign(jnp.sin(self.plant.square_wave_freq * t)))

    def initial_state(self, p: SimParams, ref0: RefSample):
        """(y0, z0) at t = 0: the plant's x0 and the controller's initial state."""
        n, x0 = self.n, p.x0
        c0, z0 = self.controller.init(x0[:n], x0[2 * n : 3 * n], ref0, p.gains, p.eta0, p.sample_time)
        return jnp.concatenate([x0, c0]), z0

    def initial_modes(self, y0, theta0, ref0: RefSample, h1, h2, z0, nom: Nominal, p: SimParams, blind: bool):
        """The switching signals held over the first step.

        sgn(0) at t = 0: the sign the velocity takes as it leaves 0 (that of the acceleration
        computed with sgn(0) = 0); the square wave takes its value on (0, pi/w).
        """
        n = self.n
        x0 = y0[: 4 * n]
        if blind:
            return self.blind_modes(0.0, x0)
        one, zero = jnp.ones((), y0.dtype), jnp.zeros(n, y0.dtype)
        a0, _ = self.derivative(y0, theta0, ref0, h1, h2, (zero, zero, one), z0, nom, p)
        v0 = jnp.concatenate([x0[n : 2 * n], x0[3 * n :]])
        lean = jnp.concatenate([a0[n : 2 * n], a0[3 * n : 4 * n]])
        sv = jnp.where(v0 != 0, jnp.sign(v0), jnp.where(lean < 0, -1.0, 1.0)).astype(y0.dtype)
        return sv[:n], sv[n:], one

    def first_switch(self, dtype):
        """Time of the square wave's first switch."""
        return jnp.asarray(math.pi / self.plant.square_wave_freq, dtype)

    def place_switches(self, t, h, x, fx0, x1, fx1, modes, next_switch, theta1, p: SimParams):
        """Correct the frozen-mode step [t, t + h] for switches inside it; returns
        (x1, modes, next_switch). ``fx0``, ``fx1``: dx/dt at both ends with the held modes."""
        n = self.n
        vel = lambda a: jnp.concatenate([a[n : 2 * n], a[3 * n : 4 * n]])
        v0, a0, v1, a1 = vel(x), vel(fx0), vel(x1), vel(fx1)
        mv = jnp.concatenate([modes[0], modes[1]])
        crossed = (v1 * mv) < 0
        theta_v = hermite.root(v0, h * a0, v1, h * a1)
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
