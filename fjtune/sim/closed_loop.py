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
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..control.base import Controller, Nominal
from ..model.plant import Plant
from ..model.reference import RefSample
from . import hermite
from .params import SimParams


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """The continuous state of the closed loop, component by component (no concatenations in
    the step): the plant's q1, q1', q2, q2' (each (n, ...)) and the controller's ``c``. A
    State of derivatives has the same structure."""

    q1: Array
    q1d: Array
    q2: Array
    q2d: Array
    c: Any = ()

    @property
    def x(self) -> tuple[Array, Array, Array, Array]:
        """The plant state (q1, q1', q2, q2')."""
        return self.q1, self.q1d, self.q2, self.q2d

    def rows(self) -> Array:
        """All components stacked, (S, ...): for Jacobians and tables."""
        return jnp.concatenate(jax.tree.leaves(self), axis=0)

    def from_rows(self, rows: Array) -> State:
        """The inverse of :meth:`rows` (self gives the structure)."""
        leaves, treedef = jax.tree.flatten(self)
        cuts = np.cumsum([a.shape[0] for a in leaves])[:-1]
        return jax.tree.unflatten(treedef, jnp.split(rows, cuts, axis=0))


def axpy(a, x: State, y: State) -> State:
    """y + a x, component by component (RK4's combinations)."""
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """Plant and controller structure (static under jit); numbers come in per member."""

    plant: Plant
    controller: Controller
    model: Plant | None = None  # the controller's own model of the plant (None: the plant itself)

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def controller_plant(self) -> Plant:
        """The model the controller's feedforward and nominal K0, J0, B0 come from."""
        return self.plant if self.model is None else self.model

    def nominal(self, p: SimParams) -> Nominal:
        th0, pl = p.plant.theta0, self.controller_plant
        return Nominal(K0=pl.stiffness(th0), J0=pl.actuator_inertia(th0), B0=pl.damping(th0))

    # A nested jit (XLA inlines it): traced once per shape, not once for each RK4 stage, the
    # Jacobians and the start.
    @partial(jax.jit, static_argnums=0)
    def derivative(self, y: State, theta, ref: RefSample, h1, h2, modes, z, nom: Nominal, p: SimParams):
        """(dy/dt, u) of the closed loop at one time: the controller's u and dc/dt (12)-(27),
        then the plant's (1)-(2) under u. ``h1``, ``h2``: the delayed forces at this time."""
        u, dc = self.controller.step(y.q1, y.q2, y.c, z, ref, p.gains, nom)
        q1dd, q2dd = self.plant.accelerations(theta, *y.x, u, h1, h2, modes, p.plant)
        return State(q1=y.q1d, q1d=q1dd, q2=y.q2d, q2d=q2dd, c=dc), u

    def blind_modes(self, t, y: State):
        """sgn of the velocities and of sin(w t) at this very point (sgn 0 = 0)."""
        return jnp.sign(y.q1d), jnp.sign(y.q2d), jnp.sign(jnp.sin(self.plant.square_wave_freq * t))

    def initial_state(self, p: SimParams, ref0: RefSample):
        """(y0, z0) at t = 0: the plant's x0 and the controller's initial state."""
        n, x0 = self.n, p.x0
        q1, q1d, q2, q2d = x0[:n], x0[n : 2 * n], x0[2 * n : 3 * n], x0[3 * n :]
        c0, z0 = self.controller.init(q1, q2, ref0, p.gains, p.eta0, p.sample_time)
        return State(q1=q1, q1d=q1d, q2=q2, q2d=q2d, c=c0), z0

    def initial_modes(self, y0: State, theta0, ref0: RefSample, h1, h2, z0, nom: Nominal, p: SimParams, blind: bool):
        """The switching signals held over the first step.

        sgn(0) at t = 0: the sign the velocity takes as it leaves 0 (that of the acceleration
        computed with sgn(0) = 0); the square wave takes its value on (0, pi/w).
        """
        if blind:
            return self.blind_modes(0.0, y0)
        one, zero = jnp.ones((), y0.q1.dtype), jnp.zeros_like(y0.q1)
        a0, _ = self.derivative(y0, theta0, ref0, h1, h2, (zero, zero, one), z0, nom, p)
        lean = lambda v, a: jnp.where(v != 0, jnp.sign(v), jnp.where(a < 0, -1.0, 1.0)).astype(v.dtype)
        return lean(y0.q1d, a0.q1d), lean(y0.q2d, a0.q2d), one

    def ambiguous_start(self, y0: State, theta0, ref0: RefSample, h1, h2, z0, nom: Nominal, p: SimParams):
        """Members whose start is not unique: some velocity is 0 at t = 0 and the motion can
        leave it either way, the acceleration with that sign held at +1 being > 0 and with -1
        being < 0 (a switching surface that repels, as the paper's sgn terms push along the
        motion). :meth:`initial_modes` then picks one of the consistent directions; another
        solver may pick another, so the member's trajectory is one of several. (B,) bool."""
        one = jnp.ones((), y0.q1.dtype)
        still1, still2 = y0.q1d == 0, y0.q2d == 0

        def held(sign):
            s1 = jnp.where(still1, sign, jnp.sign(y0.q1d)).astype(y0.q1.dtype)
            s2 = jnp.where(still2, sign, jnp.sign(y0.q2d)).astype(y0.q1.dtype)
            return self.derivative(y0, theta0, ref0, h1, h2, (s1, s2, one), z0, nom, p)[0]

        up, down = held(1.0), held(-1.0)
        both = lambda still, a_up, a_down: still & (a_up > 0) & (a_down < 0)
        return jnp.any(both(still1, up.q1d, down.q1d) | both(still2, up.q2d, down.q2d), axis=0)

    def first_switch(self, dtype):
        """Time of the square wave's first switch."""
        return jnp.asarray(math.pi / self.plant.square_wave_freq, dtype)

    def place_switches(
        self, t, h, y0: State, f0: State, y1: State, f1: State, modes, next_switch, theta1, p: SimParams
    ):
        """Correct the frozen-mode step [t, t + h] for switches inside it; returns
        (y1, modes, next_switch). ``f0``, ``f1``: dy/dt at both ends with the held modes."""
        s1, s2, sw = modes

        def crossing(v0, a0, v1, a1, m):
            crossed = (v1 * m) < 0
            theta = hermite.root(v0, h * a0, v1, h * a1)
            return crossed, jnp.where(crossed, (1 - theta) * h, 0.0)

        c1, rest1 = crossing(y0.q1d, f0.q1d, y1.q1d, f1.q1d, s1)
        c2, rest2 = crossing(y0.q2d, f0.q2d, y1.q2d, f1.q2d, s2)
        sw_crossed = next_switch <= t + h
        rest_sw = jnp.where(sw_crossed, (1 - jnp.clip((next_switch - t) / h, 0.0, 1.0)) * h, 0.0)

        def jump(w1, w2, w_sw):  # the sign changes -2 m, weighted by the time left after them
            dm = (-2 * s1 * w1, -2 * s2 * w2, -2 * sw * w_sw)
            return self.plant.switch_jump(theta1, y1.q1, y1.q1d, y1.q2d, modes, dm, p.plant)

        dq1d, dq2d = jump(rest1, rest2, rest_sw)  # velocity change over the rest of the step
        dq1, dq2 = jump(rest1**2 / 2, rest2**2 / 2, rest_sw**2 / 2)  # its integral: position change
        y1 = State(q1=y1.q1 + dq1, q1d=y1.q1d + dq1d, q2=y1.q2 + dq2, q2d=y1.q2d + dq2d, c=y1.c)
        modes = (jnp.where(c1, -s1, s1), jnp.where(c2, -s2, s2), jnp.where(sw_crossed, -sw, sw))
        period = math.pi / self.plant.square_wave_freq
        return y1, modes, jnp.where(sw_crossed, next_switch + period, next_switch)
