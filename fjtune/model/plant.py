"""The n-link flexible-joint plant, eqs. (1)-(2).

    M(t,q1) q1'' + C(t,q1,q1') q1' + G(t,q1) + H1(x(t-tau1)) = K(t)(q2 - q1) + d1
    J(t) q2''    + B(t) q2'        + K(t)(q2 - q1) + H2(x(t-tau2)) = u + d2

Every function here acts elementwise on trailing batch axes (q of shape (n, B), theta of shape
(p, B)): the engine calls them on whole-batch vectors directly.

A :class:`Plant` holds only functions of the physical-parameter vector ``theta``; the numbers
(nominal values, perturbations, delays, scales) travel separately in :class:`PlantParams`, so a
batch may differ in every number without recompiling. C is derived from M by Christoffel
symbols, so property P2 (M' - 2C skew-symmetric at fixed theta) holds by construction.

Disturbances are split into a smooth part and switching signals: ``d1(x, s1, s2, sw, coef)``
takes the signs of the link and actuator velocities and the square wave as explicit inputs and
must be affine in them. The integrator uses this to place each switch inside its step.

Joint friction that opposes the motion (:class:`Friction`) is not a switching input: a Coulomb
term -Fc sgn(v) makes its surface attract (the joint sticks), which the switch placement cannot
follow and a fixed step chatters across. It enters the smooth part of eqs. (1)-(2) as
-Fc tanh(v / width) - Fv v, a function of the state and theta whose stiffness (Fc / width at
rest) the step control sees in the Jacobian like any other.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

# The engine calls the plant's functions on whole batches (trailing axes): q is (n, B), M (n, n, B).
Vector = Float[Array, " n *batch"]
Matrix = Float[Array, "n n *batch"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Every number of one plant instance; all leaves are dynamic (batchable)."""

    theta0: Float[Array, " p"]  # nominal physical parameters (known to the controller)
    pert_amp: Float[Array, " p"]  # theta(t) = theta0 + s_p * amp * sin(freq t + phase)
    pert_freq: Float[Array, " p"]
    pert_phase: Float[Array, " p"]
    dist_coef: Float[Array, " c"]  # coefficients of d1, d2 (robot-specific layout)
    tau: Float[Array, "2"]  # (tau1, tau2)
    scales: Float[Array, "3"]  # perturbation, delayed-term, disturbance scales
    torque_limit: Float[Array, " n"]  # |u_i| that reaches the joint saturates here (inf: no limit)
    # The plant's K is stiffness(theta) times this, the controller's K0 stays stiffness(theta0):
    # a joint softer or stiffer than modelled. None: 1, and no leaf, so batches without it are unchanged.
    stiffness_scale: Float[Array, ""] | None = None

    def replace(self, **kw) -> PlantParams:
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class Friction:
    """Joint friction on the link side (``link``) and the motor side (``motor``), each None or
    ``theta -> (3, n, *batch)``: Coulomb Fc, viscous Fv and the smoothing width w (a velocity).

    The friction torque of a joint moving at v is Fc tanh(v / w) + Fv v; it opposes the motion,
    so it is subtracted from d1 (link) and d2 (motor). It is the plant's own physics, so the
    disturbance scale does not multiply it; its numbers are parameters (perturbed like any).
    """

    link: Callable[[Array], Array] | None = None
    motor: Callable[[Array], Array] | None = None

    @staticmethod
    def torque(coef, v):
        """Fc tanh(v / w) + Fv v of one side's coefficients (3, n, ...) at velocities v (n, ...)."""
        return coef[0] * jnp.tanh(v / coef[2]) + coef[1] * v


@dataclasses.dataclass(frozen=True)
class Plant:
    """Structure of an n-link flexible-joint robot: functions only, hashable, static under jit.

    ``inertia(q, theta) -> M``, ``gravity(q, theta) -> G`` (and optionally ``bias``,
    ``inverse_dynamics``, below); ``stiffness``, ``actuator_inertia``,
    ``damping`` map theta to the diagonals of K, J, B. ``h1(q1, q1d)`` and
    ``h2(q1, q1d, q2, q2d)`` take delayed states. ``d1``, ``d2`` take
    ``(q1d, q2d, s1, s2, sw, coef)``: velocities, velocity signs, square wave, coefficients.
    ``friction``: :class:`Friction` (smooth, in theta) or None.
    """

    n: int
    param_names: tuple[str, ...]
    inertia: Callable[[Vector, Array], Matrix]
    gravity: Callable[[Vector, Array], Vector]
    stiffness: Callable[[Array], Vector]
    actuator_inertia: Callable[[Array], Vector]
    damping: Callable[[Array], Vector]
    h1: Callable[..., Vector]
    h2: Callable[..., Vector]
    d1: Callable[..., Vector]
    d2: Callable[..., Vector]
    square_wave_freq: float = 2.0  # sw = sgn(sin(w t)); switches at t = k pi / w
    friction: Friction | None = None  # joint friction opposing the motion (None: none)
    # Optional faster forms of the link side (a serial chain's recursive Newton-Euler):
    # ``bias(q, q', theta)`` = C(q, q') q' + G(q) and ``inverse_dynamics(q, q', q'', theta)`` =
    # M q'' + C q' + G. None: C q' from M's Christoffel symbols, as for expression robots.
    bias: Callable[[Vector, Vector, Array], Vector] | None = None
    inverse_dynamics: Callable[[Vector, Vector, Vector, Array], Vector] | None = None

    # -- parameters -------------------------------------------------------------------------
    def theta(self, t, p: PlantParams) -> Array:
        """Perturbed physical parameters at time t (assumptions A1, A2)."""
        return p.theta0 + p.scales[0] * p.pert_amp * jnp.sin(p.pert_freq * t + p.pert_phase)

    # -- link side ---------------------------------------------------------------------------
    def coriolis(self, q: Vector, qd: Vector, theta: Array) -> Matrix:
        """C(q, q') from M by Christoffel symbols of the first kind.

        C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) q'_i.

        dM/dq_i by one jvp per joint (not jacfwd): the plant's functions act elementwise on any
        trailing batch axes of q and theta, and a directional derivative keeps that true.
        """
        n = self.n
        M = lambda q_: self.inertia(q_, theta)
        basis = lambda i: jnp.zeros_like(q).at[i].set(1.0)
        dM = [jax.jvp(M, (q,), (basis(i),))[1] for i in range(n)]  # dM[i][a, b] = dM_ab / dq_i
        # Unrolled over the static n: batched tiny dot products are slow on CPU.
        return jnp.stack(
            [
                jnp.stack(
                    [sum(0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i] for i in range(n)) for j in range(n)]
                )
                for k in range(n)
            ]
        )

    def inertia_rate(self, q: Vector, qd: Vector, theta: Array) -> Matrix:
        """dM/dt along q' at fixed theta (the M' of property P2)."""
        return jax.jvp(lambda q_: self.inertia(q_, theta), (q,), (qd,))[1]

    # -- closed-form pieces used by the integrator --------------------------------------------
    def delayed_forces(self, x_tau1, x_tau2, p: PlantParams) -> tuple[Array, Array]:
        """(H1(x(t - tau1)), H2(x(t - tau2))) of eqs. (1)-(2), scaled by the delayed-term scale.

        ``x_tau1`` = (q1, q1') delayed by tau1 (H1 reads no actuator state); ``x_tau2`` =
        (q1, q1', q2, q2') delayed by tau2. Both are computed once per time point: the RK4
        stages at the same time share them.
        """
        s_h = p.scales[1]
        return s_h * self.h1(*x_tau1), s_h * self.h2(*x_tau2)

    def saturate(self, u, p: PlantParams):
        """The torque that reaches the joints: u clipped to +-torque_limit (inf: u itself, exactly)."""
        return jnp.clip(u, -p.torque_limit, p.torque_limit)

    def accelerations(self, th, q1, q1d, q2, q2d, u, h1, h2, modes, p: PlantParams):
        """(q1'', q2'') of eqs. (1)-(2) at the state (q1, q1', q2, q2') under commanded input u.

        ``th`` = theta(t), the parameters at this time; ``h1``, ``h2``: :meth:`delayed_forces`;
        ``modes`` = (s1, s2, sw): the signs used for sgn(q1'), sgn(q2') and sgn(sin w t). The
        actuator sees u saturated at the torque limit (:meth:`saturate`).
        """
        s_d = p.scales[2]
        s1, s2, sw = modes
        M = self.inertia(q1, th)
        K = self.stiffness(th) if p.stiffness_scale is None else self.stiffness(th) * p.stiffness_scale
        spring = K * (q2 - q1)
        d1 = s_d * self.d1(q1d, q2d, s1, s2, sw, p.dist_coef)
        d2 = s_d * self.d2(q1d, q2d, s1, s2, sw, p.dist_coef)
        if self.friction is not None:
            if self.friction.link is not None:
                d1 = d1 - Friction.torque(self.friction.link(th), q1d)
            if self.friction.motor is not None:
                d2 = d2 - Friction.torque(self.friction.motor(th), q2d)
        if self.bias is None:
            q1dd = solve(M, -matvec(self.coriolis(q1, q1d, th), q1d) - self.gravity(q1, th) - h1 + spring + d1)  # (1)
        else:
            q1dd = solve(M, -self.bias(q1, q1d, th) - h1 + spring + d1)  # (1)
        q2dd = (self.saturate(u, p) + d2 - self.damping(th) * q2d - spring - h2) / self.actuator_inertia(th)  # (2)
        return q1dd, q2dd

    def switch_jump(self, th, q1, q1d, q2d, modes, dmodes, p: PlantParams):
        """Change of (q1'', q2'') when the switching inputs move by ``dmodes``.

        Exact because d1, d2 are affine in the switching signals.
        """
        moved = tuple(m + dm for m, dm in zip(modes, dmodes))
        s_d = p.scales[2]
        dd1 = s_d * (self.d1(q1d, q2d, *moved, p.dist_coef) - self.d1(q1d, q2d, *modes, p.dist_coef))
        dd2 = s_d * (self.d2(q1d, q2d, *moved, p.dist_coef) - self.d2(q1d, q2d, *modes, p.dist_coef))
        return solve(self.inertia(q1, th), dd1), dd2 / self.actuator_inertia(th)


def matvec(A: Matrix, v: Vector) -> Vector:
    """A v unrolled over the static size (XLA fuses it; a batched 2x2 dot it does not)."""
    return sum(A[:, j] * v[j] for j in range(v.shape[0]))  # type: ignore[return-value]  # never the empty sum


def solve(A: Matrix, b: Vector) -> Vector:
    """A^-1 b for a small SPD matrix, by Gaussian elimination unrolled over the static size.

    For the 1- and 2-link robots this lowers to a handful of fused elementwise operations,
    where a batched LAPACK call would dominate the step on CPU.
    """
    n = b.shape[0]
    if n == 1:
        return b / A[0, 0]
    rows = [[A[i, j] for j in range(n)] + [b[i]] for i in range(n)]
    for k in range(n):
        piv = rows[k][k]
        for i in range(k + 1, n):
            f = rows[i][k] / piv
            rows[i] = [rows[i][j] - f * rows[k][j] for j in range(n + 1)]
    sol: list = [None] * n
    for i in reversed(range(n)):
        acc = rows[i][n]
        for j in range(i + 1, n):
            acc = acc - rows[i][j] * sol[j]
        sol[i] = acc / rows[i][i]
    return jnp.stack(sol)
