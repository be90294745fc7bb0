"""Gain-free bounds of Theorem 3.1 (spec levels P, r, I) and the region R (level R).

Every bound is a supremum of the configured model, computed here, never typed in:
over time on a dense grid of the common period of all perturbations and the reference, and
over configurations q of the robot's workspace ([-pi, pi]^n unless its spec says): a grid, with
each sup's Lipschitz margin, or for many joints samples plus local searches
(:mod:`fjtune.model.workspace`; :func:`bound_methods` says which). Norms are Euclidean for
vectors and induced 2-norms for matrices; K, J, B are diagonal.

The region constants M1, M2, M3 use the mean-value decomposition of eq. (9):
F1 = int_0^1 dF/dxb1, F2 = int_0^1 dF/dxb2 along the segment to the origin (R is star-shaped),
bounded by polynomials in k1 and the radii whose coefficients are functions of t only; so a
batch of gain vectors costs one pass over the time grid each.

The A6 bound functions (B11..B24) are robot-specific: the spec's ``h_bounds`` (:func:`h_bounds_of`);
each maps the state ranges (x1max, x2max, x3max, x4max) to the sup of B_ij over that box.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Callable
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..config import Config, problem_from
from ..errors import FjtuneError
from ..model import workspace
from ..model.plant import Plant
from ..model.reference import feedforward, reference_sample, time_derivatives
from ..model.robots import Robot
from ..model.spec import B_NAMES
from ..sim.params import SimParams

Scalar = Float[Array, ""]

# ---- A6 bound functions (assumption A6, F5) -------------------------------------------------

# Which state ranges each B may use: A6 gives B11(x1), B12(x1,x2), B21(x1), B22(x1,x2); F5 adds
# that B23, B24 must not use x3, x4 (their region extent grows with k2, k3: circular).
B_ALLOWED = {"B11": (0,), "B12": (0, 1), "B21": (0,), "B22": (0, 1), "B23": (0, 1), "B24": (0, 1)}


@dataclasses.dataclass(frozen=True)
class HBounds:
    """|H1| <= B11 |x1| + B12 |x2|, |H2| <= B21 |x1| + B22 |x2| + B23 |x3| + B24 |x4|   (A6).

    Each function takes the ranges (x1max, x2max, x3max, x4max) and returns the sup of B_ij over
    {|x_i| <= x_imax}; so b_ij of the proof is B_ij at the region's ranges.
    """

    B11: Callable[..., Scalar | float]
    B12: Callable[..., Scalar | float]
    B21: Callable[..., Scalar | float]
    B22: Callable[..., Scalar | float]
    B23: Callable[..., Scalar]
    B24: Callable[..., Scalar]

    def __call__(self, ranges: Float[Array, "4"]) -> Float[Array, "6"]:
        return jnp.stack([jnp.asarray(getattr(self, b)(*ranges), float) for b in B_NAMES])


NO_H_BOUNDS = "A6 bound functions not given in the spec: Theorem 3.1 cannot be evaluated"
NOT_EVALUABLE = "not evaluable: the spec gives no h_bounds"  # what every verb records in place of the theorem


def h_bounds_of(robot: Robot) -> HBounds:
    """The robot's A6 bound functions (its spec's ``h_bounds``); FjtuneError if it gives none."""
    if robot.h_bounds is None:
        raise FjtuneError(f"robot[{robot.name}].h_bounds", None, NO_H_BOUNDS)
    return HBounds(*robot.h_bounds)


def theory_unavailable(robot: Robot) -> str | None:
    """Why Theorem 3.1 cannot be evaluated on ``robot`` (:data:`NOT_EVALUABLE`), or None when it can."""
    return NOT_EVALUABLE if robot.h_bounds is None else None


def check_h_bounds(robot: str, hb: HBounds) -> None:
    """Reject a B_ij that depends on a state range it may not use (A6, F5).

    Detected by evaluation: each B at sample ranges, then with every forbidden range moved
    (scaled and shifted); any change is a dependence.
    """
    base = np.array(list(itertools.product((0.1, 1.0, 7.0), repeat=4)))
    for name in B_NAMES:
        f = jax.vmap(lambda r: jnp.asarray(getattr(hb, name)(*r), float))  # noqa: B023 called within the iteration
        ref = np.asarray(f(jnp.asarray(base)))
        forbidden = [i for i in range(4) if i not in B_ALLOWED[name]]
        for i, move in itertools.product(forbidden, (lambda v: 3.0 * v + 1.0, lambda v: 0.25 * v)):
            moved = base.copy()
            moved[:, i] = move(moved[:, i])
            if not np.allclose(np.asarray(f(jnp.asarray(moved))), ref, rtol=1e-12, atol=1e-12):
                uses = ", ".join(f"x{j + 1}" for j in B_ALLOWED[name])
                raise FjtuneError(
                    f"h_bounds[{robot}].{name}",
                    f"depends on x{i + 1}",
                    f"must be a function of {uses} only (A6; F5: B23, B24 using x3, x4 are circular)",
                )


# ---- small-matrix helpers -------------------------------------------------------------------


def sym_eig_range(S: Float[Array, "n n"]) -> tuple[Scalar, Scalar]:
    """(lambda_min, lambda_max) of a symmetric matrix; closed form for n <= 2."""
    n = S.shape[0]
    if n == 1:
        return S[0, 0], S[0, 0]
    if n == 2:
        mid, half = 0.5 * (S[0, 0] + S[1, 1]), 0.5 * (S[0, 0] - S[1, 1])
        rad = jnp.sqrt(half**2 + S[0, 1] ** 2)
        return mid - rad, mid + rad
    w = jacobi_eigvalsh(S)
    return w.min(), w.max()


def jacobi_eigvalsh(S: Float[Array, "n n"], sweeps: int | None = None) -> Float[Array, " n"]:
    """Eigenvalues of a symmetric matrix by cyclic Jacobi rotations (unordered).

    Written out rather than ``jnp.linalg.eigvalsh`` because XLA:CPU's LAPACK call, batched
    inside the sups' ``lax.map``, never finished for n >= 3; Jacobi converges quadratically, so
    a few sweeps reach rounding for the small matrices here (6 for n <= 3, 10 beyond)."""
    n = S.shape[0]
    tiny = jnp.finfo(S.dtype).tiny
    eye = jnp.eye(n, dtype=S.dtype)

    def sweep(_, A):
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq, app, aqq = A[p, q], A[p, p], A[q, q]
                small = jnp.abs(apq) <= tiny
                cot2 = (aqq - app) / (2.0 * jnp.where(small, 1.0, apq))
                t = jnp.sign(cot2) / (jnp.abs(cot2) + jnp.sqrt(cot2 * cot2 + 1.0))
                t = jnp.where(small, 0.0, jnp.where(cot2 == 0, 1.0, t))
                c = 1.0 / jnp.sqrt(t * t + 1.0)
                s = t * c
                R = eye.at[p, p].set(c).at[q, q].set(c).at[p, q].set(s).at[q, p].set(-s)
                A = R.T @ A @ R
        return A

    A = jax.lax.fori_loop(0, sweeps or (6 if n <= 3 else 10), sweep, 0.5 * (S + S.T))
    return jnp.diagonal(A)


def spectral_norm(A: Float[Array, "n n"]) -> Scalar:
    """Induced 2-norm sqrt(lambda_max(A^T A))."""
    return jnp.sqrt(jnp.maximum(sym_eig_range(A.T @ A)[1], 0.0))


def _diag_norm(d: Float[Array, "... n"]) -> Float[Array, "..."]:
    """Induced 2-norm of diag(d)."""
    return jnp.max(jnp.abs(d), axis=-1)


# ---- time grid --------------------------------------------------------------------------------


def common_period(freqs, max_denominator: int = 1000) -> float:
    """Smallest T > 0 with every sin(w t + phi) T-periodic: 2 pi / gcd(w) (w rationalised)."""
    fr = [Fraction(float(w)).limit_denominator(max_denominator) for w in freqs]
    if not fr:
        return 2 * math.pi
    num = math.gcd(*(f.numerator for f in fr))
    den = math.lcm(*(f.denominator for f in fr))
    return 2 * math.pi * den / num


POINTS_PER_FASTEST_PERIOD = 64  # resolution the time grid must give the fastest sinusoid


def frequencies(params: SimParams) -> list[float]:
    """Angular frequencies of the perturbations with nonzero amplitude and of qr."""
    p = params.plant
    moving = np.asarray(p.pert_amp) * float(p.scales[0]) != 0
    freqs = [float(w) for w in np.asarray(p.pert_freq)[moving]]
    if np.any(np.asarray(params.ref.amplitude) != 0):
        freqs.append(float(params.ref.omega))
    return [w for w in freqs if w > 0]


def horizon_of(params: SimParams, horizon: float | None) -> float:
    """The sup-over-time window: ``horizon``, or one common period."""
    return common_period(frequencies(params)) if horizon is None else horizon


def min_time_points(params: SimParams, horizon: float | None) -> int:
    """Grid points that resolve the fastest frequency over the window."""
    fastest = max(frequencies(params), default=0.0)
    return math.ceil(POINTS_PER_FASTEST_PERIOD * horizon_of(params, horizon) * fastest / (2 * math.pi))


def time_grid(params: SimParams, points: int, horizon: float | None) -> Float[Array, " T"]:
    """Dense grid of the window (one common period of the perturbations and qr by default)."""
    return jnp.linspace(0.0, horizon_of(params, horizon), points, endpoint=False)


# ---- the gain-free bounds -----------------------------------------------------------------------

PLANT_NAMES = (
    "lambda_m",
    "lambda_M",
    "lambda_Mdot",
    "lambda_K",
    "lambda_K0inv",
    "lambda_Jinv",
    "lambda_dJB",
    "epsK",
    "epsJ",
    "eps1",
    "eps2",
    "eps3",
    "eps7",
)
REFERENCE_NAMES = ("qr_max", "qr_d_max", "K0inv_F0_max", "K0inv_F0d_max", "K0inv_F0dd_max")
INITIAL_NAMES = ("c1", "c2", "c3", "c4", "c5", "c6", "c7", "c8")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Bounds:
    """Everything of the chain that does not depend on gains or free constants."""

    plant: dict[str, Scalar]  # level P, by the spec's names (PLANT_NAMES)
    reference: dict[str, Scalar]  # level r (REFERENCE_NAMES)
    initial: dict[str, Scalar]  # level I: c1..c8 of R0 (a singleton at the configured state)
    u0: Float[Array, " n"]  # xb1(0) = q1(0) - qr(0)
    v0: Float[Array, " n"]  # q1'(0) - qr'(0), so xb2(0) = v0 + k1 u0
    eta10: Float[Array, " n"]
    e4_0: Scalar  # |e4(0)| = |q2'(0) - eta20|
    M_init: Float[Array, "n n"]  # M(0, q1(0))
    x0_norms: Float[Array, "4"]  # |x1(0)|, ..., |x4(0)|
    tau_bar: Float[Array, "2"]  # delay bounds (F3)
    s_h: Scalar  # scale of H1, H2 (multiplies every B_ij)
    dist: Float[Array, "2 3"]  # |d_i| <= dist[i,0] |q1'| + dist[i,1] |q2'| + dist[i,2]
    # functions of t on the grid, for the gain-dependent sups
    qr_sq: Float[Array, " T"]  # |qr|^2
    qr_d: Float[Array, " T"]  # |qr'|
    qr_dd: Float[Array, " T"]  # |qr''|
    lam_M: Float[Array, " T"]  # sup_q |M|
    dM: Float[Array, " T"]  # sup_q (sum_i |dM/dq_i|^2)^1/2
    gam: Float[Array, " T"]  # sup_q (sum_i |C(q, e_i)|^2)^1/2: |C(q,x)| <= gam |x|
    dgam: Float[Array, " T"]  # sup_q (sum_ij |dC(q, e_j)/dq_i|^2)^1/2
    dG: Float[Array, " T"]  # sup_q |dG/dq|
    dB_J: Float[Array, "T n"]  # dB / J
    dK_J: Float[Array, "T n"]  # dK / J
    q_margin: Float[Array, "7"]  # Lipschitz margins of the LINK_NAMES sups over a q grid (zeros: sampled)
    t_margin: Float[Array, "7"]  # the same over time where they were taken on every k-th time point (zeros: all)
    hb: HBounds | None = dataclasses.field(metadata=dict(static=True))  # None: the spec gives no h_bounds
    link_stride: int = dataclasses.field(default=1, metadata=dict(static=True))  # t_margin's k
    link_periodic: bool = dataclasses.field(default=True, metadata=dict(static=True))  # the grid wraps

    def named(self) -> dict[str, float]:
        """Plant and reference bounds by the spec's names."""
        return {k: float(v) for k, v in {**self.plant, **self.reference}.items()}

    def subsample_time(self, points: int) -> Bounds:
        """The same bounds with the time functions on every k-th grid point (for searches)."""
        stride = max(1, self.qr_sq.shape[0] // points)
        cut = lambda a: a[::stride]
        names = ("qr_sq", "qr_d", "qr_dd", "lam_M", "dM", "gam", "dgam", "dG", "dB_J", "dK_J")
        return dataclasses.replace(self, **{k: cut(getattr(self, k)) for k in names})


LINK_NAMES = ("lambda_m", "lambda_M", "lambda_Mdot", "dM", "gam", "dgam", "dG")  # the q-dependent sups


def _link_values(plant: Plant, theta, theta_dot, q: Float[Array, " n"]) -> Float[Array, "7"]:
    """At one q and time: (lam_min, lam_max, |dM/dt|, dM, gam, dgam, dG) of LINK_NAMES."""
    n = plant.n
    E = jnp.eye(n)

    def coriolis_cols(q):  # (j, n, n): C(q, e_j)
        return jax.vmap(lambda e: plant.coriolis(q, e, theta))(E)

    M = plant.inertia(q, theta)
    lo, hi = sym_eig_range(M)
    Mt = jax.jvp(lambda th: plant.inertia(q, th), (theta,), (theta_dot,))[1]
    dM = jax.jacfwd(plant.inertia)(q, theta)  # [a, b, i]
    C = coriolis_cols(q)
    dC = jax.jacfwd(coriolis_cols)(q)  # [j, a, b, i]
    sq = lambda mats: jnp.sqrt(jnp.sum(jax.vmap(spectral_norm)(mats) ** 2))
    return jnp.stack(
        [
            lo,
            hi,
            spectral_norm(Mt),
            sq(jnp.moveaxis(dM, -1, 0)),
            sq(C),
            sq(jnp.moveaxis(dC, -1, 1).reshape(-1, n, n)),
            spectral_norm(jax.jacfwd(plant.gravity)(q, theta)),
        ]
    )


# Evaluations of the q-dependent quantities (time points x q points) one check may spend: the
# paper's two-link arm (4096 x 17^2) fits; a 3-link grid (17^3) takes every 10th time point.
LINK_EVALUATIONS = 2**21


def link_time_stride(time_points: int, q_points: int) -> int:
    """Take the LINK_NAMES sups on every k-th time point so that they cost at most LINK_EVALUATIONS."""
    return max(1, math.ceil(time_points * q_points / LINK_EVALUATIONS))


def points_per_batch(n: int) -> int:
    """(time, q) points whose LINK_NAMES values one batch evaluates at once: their derivatives'
    intermediates grow as n^4 (about 450 kB a point at n = 7), so that a batch stays near 200 MB."""
    return max(1, 2**20 // n**4)


def _values_over(plant: Plant, theta, theta_dot, qs: Float[Array, "Q n"]) -> Float[Array, "Q 7"]:
    """LINK_NAMES' values at every q point at one time, in batches of :func:`points_per_batch`."""
    one = lambda q: _link_values(plant, theta, theta_dot, q)
    batch = points_per_batch(plant.n)
    return jax.vmap(one)(qs) if qs.shape[0] <= batch else jax.lax.map(one, qs, batch_size=batch)


def _time_batch(n: int, q_count: int) -> int:
    """Time points per batch of the sups: as many as make 2^16 (time, q) points where one time's
    q points fit :func:`points_per_batch` (the 2- and 3-joint grids, measured there: 1.2 GB for
    17^3), else one, its q points then batched by :func:`_values_over`."""
    return max(1, 2**16 // q_count) if q_count <= points_per_batch(n) else 1


def _link_sups(plant: Plant, theta, theta_dot, qs: Float[Array, "Q n"], grid_shape) -> Float[Array, "14"]:
    """Sups over the q points at one time (lam_min's inf), then, when the points are a product
    grid of ``grid_shape``, each one's Lipschitz margin: half the sum over joints of the largest
    change between neighbours (the true sup exceeds the grid's by about that; zeros otherwise)."""
    v = _values_over(plant, theta, theta_dot, qs)
    sups = jnp.concatenate([v[:, :1].min(0), v[:, 1:].max(0)])
    if grid_shape is None:
        return jnp.concatenate([sups, jnp.zeros_like(sups)])
    g = v.reshape(*grid_shape, v.shape[-1])
    steps = [jnp.abs(jnp.diff(g, axis=i)).reshape(-1, v.shape[-1]).max(0) for i in range(len(grid_shape))]
    return jnp.concatenate([sups, 0.5 * sum(steps)])


def _local_extremes(plant: Plant, params: SimParams, ts, where: workspace.QPoints) -> np.ndarray:
    """For sampled q points: per LINK_NAMES quantity, local searches from its worst samples
    (on a coarse subset of the time grid, at the time of each) and their end points."""
    p = params.plant
    tc = ts[:: max(1, len(ts) // 32)]
    theta = jax.vmap(lambda t: plant.theta(t, p))(tc)
    theta_dot = jax.vmap(lambda t: jax.jvp(lambda s: plant.theta(s, p), (t,), (jnp.ones_like(t),))[1])(tc)
    qs = jnp.asarray(where.points)
    vals = jax.jit(
        lambda th, thd: jax.lax.map(
            lambda a: _values_over(plant, a[0], a[1], qs), (th, thd), batch_size=_time_batch(plant.n, qs.shape[0])
        )
    )(theta, theta_dot)  # (Tc, Q, 7)
    starts, aux = [], []
    for j in range(len(LINK_NAMES)):
        flat = np.asarray((1.0 if j == 0 else -1.0) * vals[..., j]).ravel()  # lam_min is an inf, the others sups
        it, iq = np.unravel_index(np.argsort(flat)[: workspace.LOCAL_STARTS], vals.shape[:2])
        starts.append(where.points[iq])
        aux.append((np.asarray(theta)[it], np.asarray(theta_dot)[it], np.full(len(it), j)))
    th, thd, js = (np.concatenate(a) for a in zip(*aux))

    def f(q, a):  # one program for every quantity: the index rides along with the start
        v = _link_values(plant, a[0], a[1], q)[a[2]]
        return jnp.where(a[2] == 0, v, -v)

    return workspace.local_min(f, np.vstack(starts), where.ranges, (th, thd, js))[0]


def _disturbance_bounds(plant: Plant, coef, s_d) -> Float[Array, "2 3"]:
    """d_i affine in the velocities and the switching signals: rows (|dd/dq1'|, |dd/dq2'|, max|d(0)|)."""
    n = plant.n
    z = jnp.zeros(n)
    vertices = jnp.asarray(list(itertools.product((-1.0, 1.0), repeat=2 * n + 1)))

    def row(d):
        lin1 = spectral_norm(jax.jacfwd(lambda v: d(v, z, z, z, 0.0, coef))(z))
        lin2 = spectral_norm(jax.jacfwd(lambda v: d(z, v, z, z, 0.0, coef))(z))
        const = jax.vmap(lambda s: jnp.linalg.norm(d(z, z, s[:n], s[n : 2 * n], s[-1], coef)))(vertices)
        return jnp.stack([lin1, lin2, const.max()])

    return s_d * jnp.stack([row(plant.d1), row(plant.d2)])


def _friction_bounds(plant: Plant, theta) -> Float[Array, "2 3"]:
    """The friction's share of :func:`_disturbance_bounds`' rows over the parameters ``theta``
    (T, p) of the time grid: |Fc tanh(v / w) + Fv v| <= Fc + Fv |v| per joint, so the link
    side adds max Fv to the q1' column and max ||Fc|| to the constant, the motor side likewise."""
    rows = []
    for side, col in ((plant.friction.link, 0), (plant.friction.motor, 1)):  # type: ignore[union-attr]  # called with friction
        row = jnp.zeros(3, theta.dtype)
        if side is not None:
            c = jnp.abs(jax.vmap(side)(theta))  # (T, 3, n): Fc, Fv, width
            row = row.at[col].set(c[:, 1].max()).at[2].set(jnp.linalg.norm(c[:, 0], axis=-1).max())
        rows.append(row)
    return jnp.stack(rows)


def compute_bounds(
    robot: Robot,
    params: SimParams,
    tau_bar,
    *,
    time_points: int = 4096,
    horizon: float | None = None,
    q_points: int = 17,
) -> Bounds:
    """Levels P, r and I of the chain for one configured closed loop (gain-free)."""
    ts = time_grid(params, time_points, horizon)
    where = workspace.q_points(robot.workspace, robot.n, q_points)
    qs, shape = where.points, (q_points,) * robot.n  # the grid's shape, for its Lipschitz margins
    if where.method == "sampled":
        qs = np.vstack([qs, _local_extremes(robot.plant, params, ts, where)])
    hb = None if robot.h_bounds is None else h_bounds_of(robot)
    return _compute_bounds(
        robot.plant,
        hb,
        shape if where.method == "grid" else None,
        link_time_stride(len(ts), len(qs)),
        horizon is None,  # the window is one common period: the time grid wraps
        params,
        jnp.asarray(tau_bar, float),
        ts,
        jnp.asarray(qs),
    )


def link_time_points(T: int, stride: int, periodic: bool) -> np.ndarray:
    """The time points the LINK_NAMES sups are taken on: every ``stride``-th, and the last one
    when the window is not a period (so that no point lies beyond them)."""
    idx = np.arange(0, T, stride)
    return idx if periodic or idx[-1] == T - 1 else np.append(idx, T - 1)


def _on_every_point(coarse: Float[Array, "Tc k"], idx: np.ndarray, T: int, periodic: bool):
    """LINK_NAMES sups taken on the time points ``idx``, onto all ``T``: each point gets the larger
    of the two taken points around it (the inf of lambda_m the smaller; over one period the last
    interval wraps to the first point), and each sup's time margin is half its largest change
    between taken neighbours. Returns (values (T, k), margins (k,))."""
    if len(idx) == T:
        return coarse, jnp.zeros(coarse.shape[-1], coarse.dtype)
    left = np.searchsorted(idx, np.arange(T), side="right") - 1
    right = (left + 1) % len(idx) if periodic else np.minimum(left + 1, len(idx) - 1)
    lo, hi = coarse[left], coarse[right]
    fine = jnp.concatenate([jnp.minimum(lo, hi)[:, :1], jnp.maximum(lo, hi)[:, 1:]], axis=-1)
    ring = jnp.concatenate([coarse, coarse[:1]]) if periodic else coarse
    return fine, 0.5 * jnp.abs(jnp.diff(ring, axis=0)).max(0)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))
def _compute_bounds(
    plant: Plant, hb: HBounds | None, grid_shape, stride: int, periodic: bool, params: SimParams, tau_bar, ts, qs
) -> Bounds:
    p, ref = params.plant, params.ref
    n = plant.n
    th0 = p.theta0
    theta = jax.vmap(lambda t: plant.theta(t, p))(ts)
    theta_dot = jax.vmap(lambda t: jax.jvp(lambda s: plant.theta(s, p), (t,), (jnp.ones_like(t),))[1])(ts)
    K0, J0 = plant.stiffness(th0), plant.actuator_inertia(th0)
    K, J, Bd = (jax.vmap(f)(theta) for f in (plant.stiffness, plant.actuator_inertia, plant.damping))
    dK, dJ, dB = K - K0, J - J0, Bd - plant.damping(th0)

    # reference and feedforward (eq. 10), F of the perturbed plant for eps1
    rs = jax.vmap(lambda t: reference_sample(plant, ref, th0, t))(ts)
    qr_dd = jax.vmap(lambda t: time_derivatives(ref, t, 2)[2])(ts)
    F_pert = jax.vmap(lambda t, th: feedforward(plant, ref, th)(t))(ts, theta)
    K0i = lambda v: v / K0
    vnorm = lambda v: jnp.linalg.norm(v, axis=-1)

    idx = link_time_points(ts.shape[0], stride, periodic)
    link = jax.lax.map(
        lambda a: _link_sups(plant, *a, qs, grid_shape),  # type: ignore[call-arg]  # a: (theta, theta_dot)
        (theta[idx], theta_dot[idx]),
        batch_size=_time_batch(n, qs.shape[0]),
    )
    q_margin = link[:, 7:].max(0)
    link, t_margin = _on_every_point(link[:, :7], idx, ts.shape[0], periodic)
    # -dFd - dK qr + dK K0^-1 F0 = -(F(theta_t) - F(theta0)) + dK K0^-1 F0, F incl. K qr (eq. 10)
    eps1_t = -(F_pert - rs.F0) + dK * K0i(rs.F0)
    # Delta F4 at zero errors (28): xh4 = K0^-1 F0', x1 = qr, x3 = K0^-1 F0
    eps2_t = -(dB / J) * K0i(rs.F0_d) + (dK / J) * (rs.qr - K0i(rs.F0)) - (dJ / J) * K0i(rs.F0_dd)
    plant_b = dict(
        lambda_m=link[:, 0].min(),
        lambda_M=link[:, 1].max(),
        lambda_Mdot=link[:, 2].max(),  # F8: dM/dt at fixed q
        lambda_K=_diag_norm(K).max(),
        lambda_K0inv=_diag_norm(1.0 / K0),
        lambda_Jinv=_diag_norm(1.0 / J).max(),
        lambda_dJB=_diag_norm(Bd / J - plant.damping(th0) / J0).max(),
        epsK=_diag_norm(dK / K0).max(),  # A3
        epsJ=_diag_norm(dJ / J).max(),  # A4
        eps1=vnorm(eps1_t).max(),
        eps2=vnorm(eps2_t).max(),
        eps3=_diag_norm(dK / J).max(),
        eps7=_diag_norm(dB / J).max(),
    )
    reference_b = dict(
        qr_max=vnorm(rs.qr).max(),
        qr_d_max=vnorm(rs.qr_d).max(),
        K0inv_F0_max=vnorm(K0i(rs.F0)).max(),
        K0inv_F0d_max=vnorm(K0i(rs.F0_d)).max(),
        K0inv_F0dd_max=vnorm(K0i(rs.F0_dd)).max(),
    )

    # level I: R0 is the configured initial state; xh2(0) = eta10, xh4(0) = eta20 (F6)
    x0 = params.x0
    q1, q1d, q2, q2d = (x0[i * n : (i + 1) * n] for i in range(4))
    eta10, eta20 = params.eta0[:n], params.eta0[n:]
    r0 = reference_sample(plant, ref, th0, jnp.asarray(0.0))
    u0, v0 = q1 - r0.qr, q1d - r0.qr_d
    norm = jnp.linalg.norm
    initial = dict(
        c1=norm(u0),
        c2=norm(v0),
        c3=norm(eta10),
        c4=norm(q2),
        c5=norm(q2d),
        c6=norm(eta20),
        c7=norm(q2 - K0i(r0.F0)),
        c8=norm(eta20 - K0i(r0.F0_d)),
    )
    dist = _disturbance_bounds(plant, p.dist_coef, p.scales[2])
    if plant.friction is not None:
        dist = dist + _friction_bounds(plant, theta)
    return Bounds(
        plant=plant_b,
        reference=reference_b,
        initial=initial,
        u0=u0,
        v0=v0,
        eta10=eta10,
        e4_0=norm(q2d - eta20),
        M_init=plant.inertia(q1, plant.theta(0.0, p)),
        x0_norms=jnp.stack([norm(q1), norm(q1d), norm(q2), norm(q2d)]),
        tau_bar=tau_bar,
        s_h=p.scales[1],
        dist=dist,
        qr_sq=vnorm(rs.qr) ** 2,
        qr_d=vnorm(rs.qr_d),
        qr_dd=vnorm(qr_dd),
        lam_M=link[:, 1],
        dM=link[:, 3],
        gam=link[:, 4],
        dgam=link[:, 5],
        dG=link[:, 6],
        dB_J=dB / J,
        dK_J=dK / J,
        q_margin=q_margin,
        t_margin=t_margin,
        hb=hb,
        link_stride=stride,
        link_periodic=periodic,
    )


# ---- region R and its constants (level R) ---------------------------------------------------------


def radii(v_max: Scalar, lambda_m: Scalar, alpha1, alpha3, alpha4, alpha5) -> Float[Array, "5"]:
    """Radii of R: |xb1|, |xb2| = |e2|, |xb3|, |xb4|, |e4| (proof of Theorem 3.1, after (43))."""
    return jnp.sqrt(2.0 * v_max / jnp.stack([alpha1, lambda_m, alpha3, alpha4, alpha5]))


def state_ranges(b: Bounds, r: Float[Array, "5"], k1, k2, k3) -> Float[Array, "4"]:
    """(x1max, x2max, x3max, x4max) over R, from x1 = xb1 + qr, x2 = xb2 - k1 xb1 + qr',
    x3 = xb3 + K0^-1 F0 - k2 K0^-1 (xb2 - e2), x4 = e4 + xb4 + K0^-1 F0' - k3 xb3."""
    ref, lKi = b.reference, b.plant["lambda_K0inv"]
    return jnp.stack(
        [
            ref["qr_max"] + r[0],
            r[1] + k1 * r[0] + ref["qr_d_max"],
            r[2] + ref["K0inv_F0_max"] + 2.0 * k2 * lKi * r[1],
            r[4] + r[3] + ref["K0inv_F0d_max"] + k3 * r[2],
        ]
    )


def region_constants(b: Bounds, k1, r1, r2) -> Float[Array, "3"]:
    """(M1, M2, M3) = sups over R of |F1|, |F2|, |C| (eq. 9).

    With u = xb1, v = xb2, a = qr'' + k1^2 u - k1 v, w = qr' - k1 u, x2 = w + v:
    F = M(x1) a + C(x1, x2) w + G(x1), so dF/dv = -k1 M + C(x1, w) and
    dF/du = dM[.] a + k1^2 M + dC[.](x2) w - k1 C(x1, w) - k1 C(x1, x2) + dG.
    """
    a = b.qr_dd + k1**2 * r1 + k1 * r2
    w = b.qr_d + k1 * r1
    x2 = w + r2
    M1 = jnp.max(b.dM * a + k1**2 * b.lam_M + b.dgam * x2 * w + k1 * b.gam * (w + x2) + b.dG)
    M2 = jnp.max(k1 * b.lam_M + b.gam * w)
    M3 = jnp.max(b.gam * x2)
    return jnp.stack([M1, M2, M3])


def b_constants(b: Bounds, ranges: Float[Array, "4"]) -> Float[Array, "6"]:
    """b11, b12, b21, b22, b23, b24: the A6 functions at the region's ranges, times the H scale."""
    if b.hb is None:
        raise FjtuneError("robot.h_bounds", None, NO_H_BOUNDS)
    return b.s_h * b.hb(ranges)


def eps_d(b: Bounds, ranges: Float[Array, "4"]) -> Scalar:
    """Bound on |d1|, |d2| over R (F9: the friction terms make it grow with the gains)."""
    return jnp.max(b.dist[:, 0] * ranges[1] + b.dist[:, 1] * ranges[3] + b.dist[:, 2])


def eps45(b: Bounds, k2) -> Scalar:
    """eps4 = eps5 = k2 lambda_K0inv sup|J^-1 dK| (coefficients of xb2, e2 in Delta F4, F7)."""
    return k2 * b.plant["lambda_K0inv"] * b.plant["eps3"]


def eps6(b: Bounds, k3) -> Scalar:
    """sup_t |k3 J^-1 dB - J^-1 dK| (coefficient of xb3 in Delta F4, F7)."""
    return _diag_norm(k3 * b.dB_J - b.dK_J).max()


# ---- how each bound was found ---------------------------------------------------------------------

Q_FREE_NAMES = ("lambda_K", "lambda_K0inv", "lambda_Jinv", "lambda_dJB", "epsK", "epsJ", "eps1", "eps2", "eps3", "eps7")


def bound_methods(robot: Robot, b: Bounds, q_points: int) -> dict:
    """check.json's account of the bounds: which sups over q are proven (a grid, the true sup at
    most the Lipschitz margin above the value) and which estimated (samples plus local searches),
    and that the rest do not depend on q or are the spec's expressions (A6)."""
    where = workspace.q_points(robot.workspace, robot.n, q_points)
    grid = where.method == "grid"
    margins = dict(zip(LINK_NAMES, (float(m) for m in np.asarray(b.q_margin))))
    over_q = {
        name: {"lipschitz_margin": margins[name]} if grid else {"local_searches": workspace.LOCAL_STARTS}
        for name in LINK_NAMES
    }
    status = "proven" if grid else "estimated"
    T = b.qr_sq.shape[0]
    stride = b.link_stride
    t_margins = dict(zip(LINK_NAMES, (float(m) for m in np.asarray(b.t_margin))))
    over_time = {
        "time_points": T,
        "link_time_points": len(link_time_points(T, stride, b.link_periodic)),
        "link_time_margin": t_margins if stride > 1 else None,
    }
    return {
        "q": where.record(),
        "over_q": over_q,
        "over_time": over_time,
        "proven": [*(LINK_NAMES if grid else ()), *Q_FREE_NAMES, *(B_NAMES if b.hb is not None else ())],
        "estimated": [] if grid else list(LINK_NAMES),
        "note": (
            f"sups over q ({', '.join(LINK_NAMES)}; dM..dG enter M1, M2, M3) {status}: "
            + (
                "on the grid, each true sup at most its lipschitz_margin (half the largest neighbour "
                "changes summed over joints) beyond it"
                if grid
                else "the largest over the samples and local maximisations from the worst of them"
            )
            + "; K, J, B and the feedforward terms do not depend on q; A6 (B11..B24): "
            + ("the spec's h_bounds expressions" if b.hb is not None else NOT_EVALUABLE)
            + (
                "; every sup over time is over the time grid"
                if stride == 1
                else f"; the sups over q on every {stride}th point of the time grid (LINK_EVALUATIONS), each true "
                "sup over time at most its link_time_margin (half the largest change between those points) "
                "beyond it; the others over the whole time grid"
            )
        ),
    }


# ---- from a config --------------------------------------------------------------------------------


def bounds_from_config(cfg: Config) -> Bounds:
    """:class:`Bounds` of a validated config (what sweeps call once): of its member's plant
    (``montecarlo.draw``'s, when it names one), with its delays as tau_bar unless ``check.tau_bar``."""
    problem = problem_from(cfg)
    c = cfg.check
    tau = c.tau_bar if c.tau_bar is not None else np.asarray(problem.params.plant.tau)
    return compute_bounds(
        problem.robot, problem.params, tau, time_points=c.time_grid, horizon=c.horizon, q_points=c.q_grid
    )
