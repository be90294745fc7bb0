"""Joint-space inertia M(q) and gravity torque G(q) of a serial chain of revolute joints.

A :class:`Chain` is data: per joint a frame (a URDF-style origin ``xyz``/``rpy`` before the
joint's rotation, or standard Denavit-Hartenberg parameters), a rotation axis, and the mass,
centre of mass and inertia tensor of the link it moves. Every number is a float or a compiled
expression of the parameter vector (a callable ``f(theta) -> array``, theta of shape
``(p, *batch)``), so Monte-Carlo draws may perturb masses and lengths without recompiling.

:func:`chain_dynamics` derives the plant's two functions by forward kinematics and geometric
Jacobians on arrays whose leading axes are the 3-vectors, 3x3 rotations and joints and whose
trailing axes are the batch (products and sums over the small axes written out as elementwise
multiply-adds of slices):
everything stays elementwise on the batch, as the engine needs, and jvp through it (the
Christoffel symbols of :meth:`fjtune.model.plant.Plant.coriolis`) stays elementwise too. The
joints stay array axes, not unrolled scalars: unrolled, a 7-joint arm's M was thousands of
scalar operations that XLA took minutes to compile under the Christoffel jvps.

    M = sum_j m_j Jv_j^T Jv_j + Jw_j^T R_j I_j R_j^T Jw_j
    G = dV/dq = -sum_j m_j Jv_j^T g            (so that M q'' + C q' + G = tau)

:func:`chain_newton_euler` derives what a chain spec's Plant uses instead: the inverse dynamics
M q'' + C q' + G by recursive Newton-Euler, its C q' + G, M column by column and G, on scalars
with constants folded while tracing, so that neither the step nor the feedforward's time
derivatives differentiate M.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import fusion
from . import trig

# A number of the chain: a constant, or a compiled expression of theta (p, *batch) -> (*batch).
Num = float | Callable


@dataclasses.dataclass(frozen=True)
class ChainJoint:
    """One revolute joint and the link it moves.

    Frames: ``F_i = F_{i-1} * Origin(xyz, rpy) * Rot(axis, q_i)`` with the link given in F_i
    (URDF's convention; rpy is URDF's fixed-axis roll-pitch-yaw, R = Rz(y) Ry(p) Rx(r)); or,
    with ``dh = (a, alpha, d, offset)`` (standard DH), ``F_i = F_{i-1} * Rz(q_i + offset) *
    Tz(d) * Tx(a) * Rx(alpha)`` with the link given in the distal frame F_i, as DH tables give
    it (xyz, rpy and axis must then keep their defaults: the joint turns about z).
    ``inertia`` = (ixx, iyy, izz, ixy, ixz, iyz) about the centre of mass, in F_i's axes.
    """

    mass: Num
    com: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)
    inertia: tuple[Num, Num, Num, Num, Num, Num] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    axis: tuple[Num, Num, Num] = (0.0, 0.0, 1.0)
    xyz: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)
    rpy: tuple[Num, Num, Num] = (0.0, 0.0, 0.0)
    dh: tuple[Num, Num, Num, Num] | None = None

    def __post_init__(self):
        for name, size in (("com", 3), ("inertia", 6), ("axis", 3), ("xyz", 3), ("rpy", 3), ("dh", 4)):
            v = getattr(self, name)
            if v is not None and len(v) != size:
                raise ValueError(f"ChainJoint.{name} needs {size} entries, got {len(v)}")
        if self.dh is not None and (
            self.xyz != (0.0, 0.0, 0.0) or self.rpy != (0.0, 0.0, 0.0) or self.axis != (0.0, 0.0, 1.0)
        ):
            raise ValueError("ChainJoint: dh replaces xyz, rpy and axis (the joint turns about z)")
        axis = self.axis
        if all(not callable(a) for a in axis):
            norm = math.sqrt(sum(float(a) ** 2 for a in axis))  # type: ignore[arg-type,misc]  # numbers: checked above
            if not norm > 0.0:
                raise ValueError(f"ChainJoint.axis={axis!r} is not a direction")


@dataclasses.dataclass(frozen=True)
class Chain:
    """Base-to-tip revolute joints and gravity (a vector in the base frame)."""

    joints: tuple[ChainJoint, ...]
    gravity: tuple[Num, Num, Num] = (0.0, 0.0, -9.81)

    @property
    def n(self) -> int:
        return len(self.joints)


# ---- scalar arithmetic with constants folded while tracing --------------------------------
# A scalar is a Python float (a constant) or an array of the batch's shape.


def _const(x) -> bool:
    return isinstance(x, (int, float))


def _value(x, theta):
    """A chain number at theta: a constant stays a Python float."""
    return x(theta) if callable(x) else float(x)


def _array(entries, shape, bs, dtype):
    """Entries (constants or batch arrays) as an array of ``shape + bs``; constants alone stay
    a numpy array with singleton batch axes (broadcast, never materialised per member)."""
    if all(_const(e) for e in entries):
        return np.asarray(entries, dtype=float).reshape(shape + (1,) * len(bs))
    return jnp.stack([jnp.broadcast_to(jnp.asarray(e, dtype), bs) for e in entries]).reshape(shape + bs)


def _sum_over(terms):
    """A sum over a small axis written out term by term: elementwise adds XLA fuses (a reduce
    over a non-minor axis is a slow loop on CPU)."""
    out = None
    for t in terms:
        out = t if out is None else out + t
    return out


def _matmul(A, B):
    """(3, 3, *batch) products, batch last (a batched dot_general is slow on CPU with the
    batch minor)."""
    return _sum_over(A[:, k][:, None] * B[k][None] for k in range(3))


def _matvec(A, v):
    return _sum_over(A[:, k] * v[k][None] for k in range(3))


def _cross(u, v):
    return jnp.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def _sincos(x):
    if _const(x):
        return math.sin(x), math.cos(x)
    return trig.sincos(x)


def _rotation(k, s, c, bs, dtype):
    """Rotation by the angle (sine s, cosine c) about the unit axis k (Rodrigues):
    R = c I + s [k]x + (1 - c) k k^T."""
    kx = ((0.0, -k[2], k[1]), (k[2], 0.0, -k[0]), (-k[1], k[0], 0.0))
    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    kk = tuple(tuple(k[a] * k[b] for b in range(3)) for a in range(3))
    flat = lambda m: [x for row in m for x in row]
    I3, K, KK = (_array(flat(m), (3, 3), bs, dtype) for m in (eye, kx, kk))
    return c * I3 + s * K + (1.0 - c) * KK


def _rpy(rpy, bs, dtype):
    """URDF's R = Rz(y) Ry(p) Rx(r)."""
    (sr, cr), (sp, cp), (sy, cy) = (_sincos(a) for a in rpy)
    z, o = 0.0, 1.0
    Rx = _array([o, z, z, z, cr, -sr, z, sr, cr], (3, 3), bs, dtype)
    Ry = _array([cp, z, sp, z, o, z, -sp, z, cp], (3, 3), bs, dtype)
    Rz = _array([cy, -sy, z, sy, cy, z, z, z, o], (3, 3), bs, dtype)
    return _matmul(Rz, _matmul(Ry, Rx))


def _unit(k):
    if all(_const(a) for a in k):
        norm = math.sqrt(sum(float(a) ** 2 for a in k))
        return tuple(float(a) / norm for a in k)
    inv = 1.0 / jnp.sqrt(sum(a * a for a in k))
    return tuple(a * inv for a in k)


def _values(xs, theta):
    return tuple(_value(x, theta) for x in xs)


def kinematics(chain: Chain, q, theta):
    """Per joint, in the base frame, stacked on axis 1 (joints) before the batch axes:
    O (3, n) the joints' origins, Z (3, n) their unit axes, C (3, n) the links' centres of mass,
    Iw (3, 3, n) the links' inertia tensors about them, m (n,) their masses."""
    bs, dtype = _batch(q, theta)
    R = _array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], (3, 3), bs, dtype)
    p = _array([0.0, 0.0, 0.0], (3,), bs, dtype)
    O, Z, C, Iw, m = [], [], [], [], []  # noqa: E741  # O: the joint origins, as in the texts
    for i, jt in enumerate(chain.joints):
        s, c = trig.sincos(q[i])
        if jt.dh is None:
            p = p + _matvec(R, _array(_values(jt.xyz, theta), (3,), bs, dtype))
            R = _matmul(R, _rpy(_values(jt.rpy, theta), bs, dtype))
            k = _unit(_values(jt.axis, theta))
            O.append(p)
            Z.append(_matvec(R, _array(k, (3,), bs, dtype)))
            R = _matmul(R, _rotation(k, s, c, bs, dtype))
        else:
            a, alpha, d, offset = _values(jt.dh, theta)
            O.append(p)
            Z.append(R[:, 2])
            if not (_const(offset) and offset == 0.0):
                so, co = _sincos(offset)
                s, c = s * co + c * so, c * co - s * so
            R = _matmul(R, _rotation((0.0, 0.0, 1.0), s, c, bs, dtype))
            p = p + _matvec(R, _array([a, 0.0, d], (3,), bs, dtype))  # Rz Tz(d) Tx(a): both in the rotated frame
            R = _matmul(R, _rpy((alpha, 0.0, 0.0), bs, dtype))
        ixx, iyy, izz, ixy, ixz, iyz = _values(jt.inertia, theta)
        inertia = _array([ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz], (3, 3), bs, dtype)
        C.append(p + _matvec(R, _array(_values(jt.com, theta), (3,), bs, dtype)))
        Iw.append(_matmul(_matmul(R, inertia), jnp.swapaxes(R, 0, 1)))  # R I R^T
        m.append(jnp.broadcast_to(jnp.asarray(_value(jt.mass, theta), dtype), bs))
    stack = lambda xs: jnp.stack([jnp.broadcast_to(x, (3,) + bs) for x in xs], axis=1)
    inertias = jnp.stack([jnp.broadcast_to(x, (3, 3) + bs) for x in Iw], axis=2)
    return stack(O), stack(Z), stack(C), inertias, jnp.stack(m)


def _batch(q, theta):
    return jnp.broadcast_shapes(jnp.shape(q)[1:], jnp.shape(theta)[1:]), jnp.result_type(q)


def chain_dynamics(chain: Chain):
    """``(inertia, gravity)`` of the chain with the Plant's signatures: ``inertia(q, theta)`` of
    shape (n, n, *batch), ``gravity(q, theta)`` of shape (n, *batch), for q (n, *batch) and
    theta (p, *batch); G = dV/dq (Pinocchio's generalized gravity)."""
    n = chain.n
    # below[j, a] = 1 where link j moves with joint a (j >= a)
    below = np.tril(np.ones((n, n)))

    def inertia(q, theta):
        O, Z, C, Iw, m = kinematics(chain, q, theta)  # noqa: E741
        nb = q.ndim - 1
        mask = below.reshape(below.shape + (1,) * nb)
        # Jv[:, j, a] = z_a x (c_j - o_a) for j >= a, else 0: (3, link, joint, *batch)
        Jv = _cross(Z[:, None, :], C[:, :, None] - O[:, None, :]) * mask
        mJv = m[None, :, None] * Jv
        # Jw^T Iw Jw: z_a . Iw_j z_b over the links j below both joints
        IZ = _sum_over(Iw[:, k, :, None] * Z[k][None, None] for k in range(3)) * mask  # (3, link, joint)
        return _sum_over(
            mJv[k, j][:, None] * Jv[k, j][None] + Z[k][:, None] * IZ[k, j][None] * mask[j][:, None]
            for k in range(3)
            for j in range(n)
        )

    def gravity(q, theta):
        O, Z, C, _, m = kinematics(chain, q, theta)  # noqa: E741
        bs, dtype = _batch(q, theta)
        g = _array(_values(chain.gravity, theta), (3,), bs, dtype)
        nb = q.ndim - 1
        mask = below.reshape(below.shape + (1,) * nb)
        # G_i = -z_i . ((sum_{j>=i} m_j (c_j - o_i)) x g): the links' first moment about joint i
        arm = _sum_over(m[j] * mask[j][None] * (C[:, j, None] - O) for j in range(n))
        torque = _cross(arm, g[:, None])
        return -_sum_over(Z[k] * torque[k] for k in range(3))

    return inertia, gravity


# ---- recursive Newton-Euler, one scalar at a time ---------------------------------------------
# A scalar is a Python float (a constant, folded while tracing) or an array of the batch's
# shape; a 3-vector is a tuple of three scalars, a rotation a tuple of three rows. Folding zeros
# and ones this way is what keeps a planar arm's angular velocities (0, 0, w) three numbers with
# two of them constants, under every derivative the engine takes.


def _add(a, b):
    if _const(a) and _const(b):
        return float(a) + float(b)
    if _const(a) and a == 0.0:
        return b
    if _const(b) and b == 0.0:
        return a
    return a + b


def _neg(a):
    return -float(a) if _const(a) else -a


def _sub(a, b):
    return _add(a, _neg(b))


def _mul(a, b):
    if _const(a) and _const(b):
        return float(a) * float(b)
    if _const(a):
        return 0.0 if a == 0.0 else b if a == 1.0 else -b if a == -1.0 else a * b
    if _const(b):
        return 0.0 if b == 0.0 else a if b == 1.0 else -a if b == -1.0 else a * b
    return a * b


def _sum(terms):
    out = 0.0
    for t in terms:
        out = _add(out, t)
    return out


def _vadd(u, v):
    return tuple(_add(a, b) for a, b in zip(u, v))


def _vscale(s, u):
    return tuple(_mul(s, a) for a in u)


def _vcross(u, v):
    return (
        _sub(_mul(u[1], v[2]), _mul(u[2], v[1])),
        _sub(_mul(u[2], v[0]), _mul(u[0], v[2])),
        _sub(_mul(u[0], v[1]), _mul(u[1], v[0])),
    )


def _vdot(u, v):
    return _sum(_mul(a, b) for a, b in zip(u, v))


def _mv(R, v):
    """R v."""
    return tuple(_vdot(row, v) for row in R)


def _mtv(R, v):
    """R^T v."""
    return tuple(_sum(_mul(R[k][r], v[k]) for k in range(3)) for r in range(3))


def _mm(A, B):
    return tuple(tuple(_sum(_mul(A[r][k], B[k][c]) for k in range(3)) for c in range(3)) for r in range(3))


_EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_ZERO3 = (0.0, 0.0, 0.0)


def _snap(x):
    """A constant within rounding of 0 or +-1 as exactly that (cos(pi/2) of a URDF's rpy is
    6e-17, not the 0 that lets the products with it fold away)."""
    if _const(x):
        for v in (0.0, 1.0, -1.0):
            if abs(x - v) < 1e-15:
                return v
    return x


def _sc(angle):
    if _const(angle):
        return _snap(math.sin(angle)), _snap(math.cos(angle))
    return trig.sincos(angle)


def _rot_x(a):
    s, c = _sc(a)
    return ((1.0, 0.0, 0.0), (0.0, c, _neg(s)), (0.0, s, c))


def _rot_y(a):
    s, c = _sc(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (_neg(s), 0.0, c))


def _rot_z(a):
    s, c = _sc(a)
    return ((c, _neg(s), 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _rot_axis(k, s, c):
    """Rodrigues' rotation about the unit axis k, as k k^T + c (I - k k^T) + s [k]x with the
    constant parts folded first: about a coordinate axis it is the plain 2-D rotation."""
    kx = ((0.0, _neg(k[2]), k[1]), (k[2], 0.0, _neg(k[0])), (_neg(k[1]), k[0], 0.0))
    rows = []
    for r in range(3):
        row = []
        for col in range(3):
            kk = _mul(k[r], k[col])
            row.append(_add(_add(kk, _mul(c, _sub(_EYE[r][col], kk))), _mul(s, kx[r][col])))
        rows.append(tuple(row))
    return tuple(rows)


def _frames(chain: Chain, theta):
    """Per joint, in the frame B_{i-1} that the previous joint's rotation carries (the base for
    i = 1): the origin p_i and rotation E_i of the frame the joint turns in, its unit axis k_i,
    and the link's mass, centre of mass and inertia about it in B_i = B_{i-1} (p_i, E_i) Rot(k_i, q_i)."""
    out = []
    post = (_ZERO3, _EYE)  # B_{i-1} -> the frame the previous link's numbers and the next origin are given in
    for jt in chain.joints:
        if jt.dh is None:
            xyz = tuple(_snap(x) for x in _values(jt.xyz, theta))
            r, pitch, yaw = _values(jt.rpy, theta)
            pre = (xyz, _mm(_rot_z(yaw), _mm(_rot_y(pitch), _rot_x(r))))
            k = tuple(_snap(x) for x in _unit(_values(jt.axis, theta)))
        else:
            pre = (_ZERO3, _EYE)
            k = (0.0, 0.0, 1.0)
        p0, E0 = post
        p = _vadd(p0, _mv(E0, pre[0]))
        E = _mm(E0, pre[1])
        if jt.dh is not None:
            a, alpha, d, offset = _values(jt.dh, theta)
            E = _mm(E, _rot_z(offset))
            post = ((a, 0.0, d), _rot_x(alpha))  # Tz(d) Tx(a) Rx(alpha) after the joint's rotation
        else:
            post = (_ZERO3, _EYE)
        ixx, iyy, izz, ixy, ixz, iyz = _values(jt.inertia, theta)
        inertia = ((ixx, ixy, ixz), (ixy, iyy, iyz), (ixz, iyz, izz))
        Rp = post[1]
        com = _vadd(post[0], _mv(Rp, _values(jt.com, theta)))
        inertia = _mm(_mm(Rp, inertia), tuple(zip(*Rp)))  # R I R^T
        out.append((p, E, k, _value(jt.mass, theta), com, inertia))
    return out


def _rnea(chain: Chain, q, qd, qdd, theta, gravity: bool = True):
    """tau = M(q) qdd + C(q, qd) qd + G(q) by the recursive Newton-Euler algorithm in the links'
    own frames (Craig's outward-inward form, gravity as an upward acceleration of the base).
    ``qd``, ``qdd``: arrays (n, *batch), or None for zero (folded away while tracing)."""
    n = chain.n
    frames = _frames(chain, theta)
    one = fusion.runtime_one(jax.lax.stop_gradient(q[0]))  # a constant to every derivative: no tangent terms of its own
    g = _values(chain.gravity, theta) if gravity else _ZERO3
    w, wd, a = _ZERO3, _ZERO3, tuple(_neg(x) for x in g)
    fs, ns, rots = [], [], []
    for i, (p, E, k, m, c, inertia) in enumerate(frames):
        s, co = trig.sincos(q[i])
        R = _mm(E, _rot_axis(k, s, co))  # B_i's axes in B_{i-1}
        # the origin's acceleration, then the frame change
        a = _mtv(R, _vadd(a, _vadd(_vcross(wd, p), _vcross(w, _vcross(w, p)))))
        w_in = _mtv(R, w)
        wd = _mtv(R, wd)
        if qd is not None:
            kqd = _vscale(qd[i], k)
            wd = _vadd(wd, _vcross(w_in, kqd))
            w = _vadd(w_in, kqd)
        else:
            w = w_in
        if qdd is not None:
            wd = _vadd(wd, _vscale(qdd[i], k))
        # Each link's motion kept once: XLA would copy it into every later link's kernels.
        w, wd, a = _pinned((w, wd, a), one)
        ac = _vadd(a, _vadd(_vcross(wd, c), _vcross(w, _vcross(w, c))))
        fs.append(_vscale(m, ac))
        ns.append(_vadd(_mv(inertia, wd), _vcross(w, _mv(inertia, w))))
        rots.append((p, R, k, c))
    tau = [None] * n
    F, N = _ZERO3, _ZERO3  # the force and moment the next link exerts, in its own frame
    for i in reversed(range(n)):
        _, _, k, c = rots[i]
        if i + 1 < n:
            p1, R1 = rots[i + 1][0], rots[i + 1][1]
            F1 = _mv(R1, F)
            N = _vadd(_mv(R1, N), _vcross(p1, F1))
            F = F1
        N = _vadd(_vadd(N, ns[i]), _vcross(c, fs[i]))
        F, N = _pinned((_vadd(F, fs[i]), N), one)
        tau[i] = _vdot(k, N)
    return tau


def _pinned(vectors, one):
    """The vectors' non-constant entries :func:`fjtune.fusion.computed_once`."""
    return tuple(tuple(x if _const(x) else fusion.computed_once(x, one) for x in v) for v in vectors)


def _stack(xs, bs, dtype):
    return jnp.stack([jnp.broadcast_to(jnp.asarray(x, dtype), bs) for x in xs])


def chain_newton_euler(chain: Chain):
    """``(inertia, gravity, bias, inverse_dynamics)`` of the chain, every one by Newton-Euler,
    with the Plant's signatures: ``inertia(q, theta)`` (n, n, *batch) column by column (zero
    velocity and gravity, a unit acceleration of one joint; the entries above the diagonal
    mirrored below, so M is symmetric to the bit), ``gravity(q, theta)`` = G (at rest),
    ``bias(q, qd, theta)`` = C qd + G (zero acceleration), ``inverse_dynamics(q, qd, qdd,
    theta)`` = M qdd + C qd + G (Pinocchio's rnea); vectors (n, *batch)."""
    n = chain.n

    def inertia(q, theta):
        bs, dtype = _batch(q, theta)
        cols = [_rnea(chain, q, None, [float(i == j) for i in range(n)], theta, gravity=False) for j in range(n)]
        return jnp.stack([_stack([cols[max(a, b)][min(a, b)] for b in range(n)], bs, dtype) for a in range(n)])

    def gravity(q, theta):
        bs, dtype = _batch(q, theta)
        return _stack(_rnea(chain, q, None, None, theta), bs, dtype)

    def bias(q, qd, theta):
        bs, dtype = _batch(q, theta)
        return _stack(_rnea(chain, q, qd, None, theta), bs, dtype)

    def inverse_dynamics(q, qd, qdd, theta):
        bs, dtype = _batch(q, theta)
        return _stack(_rnea(chain, q, qd, qdd, theta), bs, dtype)

    return inertia, gravity, bias, inverse_dynamics
