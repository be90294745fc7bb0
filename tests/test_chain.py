"""The serial chain's M(q) and G(q) (fjtune.model.chain) against a textbook closed form and
against Pinocchio's CRBA and generalized gravity on URDFs that example-robot-data ships."""

import importlib.metadata
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fjtune.model.chain import Chain, ChainJoint, chain_dynamics
from fjtune.model.plant import solve

# ---- a planar 2-link arm: joints about z, uniform rods along x, gravity along -y -------------
M1, M2, L1, L2, G0 = 2.0, 5.0, 1.0, 0.7, 9.81


def _textbook(q1, q2, m2):
    """Spong, Hutchinson & Vidyasagar, Robot Modeling and Control, sec. 7.4.1 (planar elbow)."""
    lc1, lc2 = L1 / 2, L2 / 2
    I1, I2 = M1 * L1**2 / 12, m2 * L2**2 / 12
    c2 = np.cos(q2)
    m11 = M1 * lc1**2 + m2 * (L1**2 + lc2**2 + 2 * L1 * lc2 * c2) + I1 + I2
    m12 = m2 * (lc2**2 + L1 * lc2 * c2) + I2
    m22 = m2 * lc2**2 + I2 + 0 * c2
    g1 = (M1 * lc1 + m2 * L1) * G0 * np.cos(q1) + m2 * lc2 * G0 * np.cos(q1 + q2)
    g2 = m2 * lc2 * G0 * np.cos(q1 + q2)
    return np.array([[m11, m12], [m12, m22]]), np.array([g1, g2])


def _rods(dh: bool) -> Chain:
    m2 = lambda th: th[0]  # a parameter: the second mass as an expression of theta
    i1 = M1 * L1**2 / 12
    i2 = lambda th: th[0] * L2**2 / 12
    if dh:  # the distal DH frames: each rod's centre is half a length behind its frame
        return Chain(
            (
                ChainJoint(
                    mass=M1, com=(-L1 / 2, 0.0, 0.0), inertia=(0.0, i1, i1, 0.0, 0.0, 0.0), dh=(L1, 0.0, 0.0, 0.0)
                ),
                ChainJoint(
                    mass=m2, com=(-L2 / 2, 0.0, 0.0), inertia=(0.0, i2, i2, 0.0, 0.0, 0.0), dh=(L2, 0.0, 0.0, 0.0)
                ),
            ),
            gravity=(0.0, -G0, 0.0),
        )
    return Chain(
        (
            ChainJoint(mass=M1, com=(L1 / 2, 0.0, 0.0), inertia=(0.0, i1, i1, 0.0, 0.0, 0.0)),
            ChainJoint(mass=m2, com=(L2 / 2, 0.0, 0.0), inertia=(0.0, i2, i2, 0.0, 0.0, 0.0), xyz=(L1, 0.0, 0.0)),
        ),
        gravity=(0.0, -G0, 0.0),
    )


@pytest.mark.parametrize("dh", [False, True], ids=["origin", "dh"])
def test_planar_two_link_matches_the_textbook(dh):
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, (2, 4, 3))  # two batch axes: elementwise on both
    m2 = rng.uniform(4.0, 6.0, (1, 4, 3))
    inertia, gravity = chain_dynamics(_rods(dh))
    M, G = inertia(jnp.asarray(q), jnp.asarray(m2)), gravity(jnp.asarray(q), jnp.asarray(m2))
    Mt, Gt = _textbook(q[0], q[1], m2[0])
    assert M.shape == (2, 2, 4, 3) and G.shape == (2, 4, 3)
    np.testing.assert_allclose(M, Mt, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(G, Gt, rtol=1e-13, atol=1e-12)


def _random_chain(rng, n: int) -> Chain:
    """Tilted axes, rotated origins, full inertia tensors, a mass that is a parameter."""
    joints = []
    for i in range(n):
        A = rng.normal(size=(3, 3))
        I = A @ A.T + np.eye(3)  # noqa: E741  # SPD, the inertia tensor's usual name
        joints.append(
            ChainJoint(
                mass=(lambda th: th[0]) if i == 1 else float(rng.uniform(1, 3)),
                com=tuple(rng.normal(size=3) * 0.3),
                inertia=(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]),
                axis=tuple(rng.normal(size=3)),
                xyz=tuple(rng.normal(size=3) * 0.5),
                rpy=tuple(rng.uniform(-math.pi, math.pi, 3)),
            )
        )
    return Chain(tuple(joints), gravity=(1.0, -2.0, -9.0))


def test_a_tilted_chain_matches_autodiff_of_its_energies():
    """Rodrigues' rotations about tilted axes, rpy origins and full inertia tensors: M and G
    equal d2T/dqd2 and dV/dq of a plain matrix forward kinematics (the second derivation the
    benchmark measures), configuration by configuration."""
    rng = np.random.default_rng(5)
    chain = _random_chain(rng, 3)
    q = jnp.asarray(rng.uniform(-3, 3, (3, 3)))
    th = jnp.asarray(rng.uniform(1, 2, (1, 3)))
    inertia, gravity = chain_dynamics(chain)
    M, G = jax.jit(lambda q, th: (inertia(q, th), gravity(q, th)))(q, th)

    @jax.jit
    @jax.vmap
    def reference(qk, tk):  # one configuration: a column of q, of theta
        T = lambda qd: _energies(chain, qk, qd, tk)[0]
        V = lambda qq: _energies(chain, qq, jnp.zeros(3), tk)[1]
        return jax.hessian(T)(jnp.zeros(3)), jax.grad(V)(qk)

    Mr, Gr = reference(q.T, th.T)
    np.testing.assert_allclose(np.moveaxis(M, -1, 0), Mr, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(G.T, Gr, rtol=1e-12, atol=1e-11)


def _rot(axis, a):
    k = jnp.asarray(axis) / jnp.linalg.norm(jnp.asarray(axis))
    K = jnp.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return jnp.eye(3) + jnp.sin(a) * K + (1 - jnp.cos(a)) * K @ K


def _energies(chain, q, qd, th):
    """Kinetic and potential energy of the chain at (q, qd): 4x4-free matrix kinematics, link
    velocities by jvp of the frames along qd."""
    val = lambda x: x(th) if callable(x) else x

    def frames(q):
        R, p, out = jnp.eye(3), jnp.zeros(3), []
        for i, jt in enumerate(chain.joints):
            r, pitch, y = jt.rpy
            p = p + R @ jnp.asarray(jt.xyz)
            R = R @ _rot((0, 0, 1), y) @ _rot((0, 1, 0), pitch) @ _rot((1, 0, 0), r) @ _rot(jt.axis, q[i])
            out.append((R, p + R @ jnp.asarray(jt.com)))
        return out

    now, rates = jax.jvp(frames, (q,), (qd,))
    T = V = 0.0
    for jt, (R, c), (Rdot, v) in zip(chain.joints, now, rates):
        W = R.T @ Rdot
        w = jnp.array([W[2, 1], W[0, 2], W[1, 0]])  # angular velocity in the link frame
        ixx, iyy, izz, ixy, ixz, iyz = (val(x) for x in jt.inertia)
        Ib = jnp.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        m = val(jt.mass)
        T = T + 0.5 * m * v @ v + 0.5 * w @ Ib @ w
        V = V - m * jnp.asarray(chain.gravity) @ c
    return T, V


# ---- URDFs that example-robot-data ships, against Pinocchio --------------------------------
ROBOTS = {  # name -> (URDF under example-robot-data's robots/, what it covers)
    "panda": "panda_description/urdf/panda.urdf",  # 7 joints, fingers (prismatic) locked
    "ur5": "ur_description/urdf/ur5_robot.urdf",  # 6 joints, rpy origins, a fixed tool frame
    "kinova": "kinova_description/robots/kinova.urdf",  # continuous and revolute joints
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum_continuous.urdf",
}


def robot_urdf(name: str):
    """The URDF that example-robot-data installs (skip where the package is missing)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install 'fjtune[test]')")
    path = dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{ROBOTS[name]}")
    assert path.is_file(), path
    return path


def chain_of(spec: dict) -> tuple[Chain, list]:
    """The Chain of an imported spec and its nominal theta (skip without yourdfpy's importer)."""
    pytest.importorskip("yourdfpy")
    from fjtune.model.urdf import imported_chain

    return imported_chain(spec)


def _pinocchio(path, n):
    """Pinocchio's model of the URDF with every joint that is not revolute locked at neutral."""
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(path))
    revolute = lambda j: j.shortname().startswith(("JointModelR", "JointModelRevolute"))
    lock = [i for i in range(1, model.njoints) if not revolute(model.joints[i])]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    assert model.nv == n
    return pin, model


def _pin_q(model, angles):
    """Pinocchio's configuration of joint angles (a continuous joint is (cos, sin))."""
    out = []
    for i in range(1, model.njoints):
        a = angles[model.joints[i].idx_v]
        out += [np.cos(a), np.sin(a)] if model.joints[i].nq == 2 else [a]
    return np.array(out)


def _imported(name):
    """Pinocchio's model of an example-robot-data arm, its data, and fjtune's chain of the same
    URDF with its nominal theta."""
    pytest.importorskip("yourdfpy")
    from fjtune.model.urdf import urdf_spec

    path = robot_urdf(name)
    spec = urdf_spec(path, name, stiffness=100.0, motor_inertia=1.0, damping=0.5)
    pin, model = _pinocchio(path, spec["n"])
    chain, theta0 = chain_of(spec)
    return pin, model, model.createData(), chain, theta0


@pytest.mark.parametrize(
    "name, with_c",
    [
        ("panda", False),
        ("ur5", False),
        ("kinova", False),
        ("double_pendulum", True),
        pytest.param("panda", True, marks=pytest.mark.slow, id="panda-coriolis"),
    ],
)
def test_imported_chain_matches_pinocchio(name, with_c):
    """M (CRBA), G (generalized gravity) and, with_c, C(q, q') q' (RNEA at zero acceleration
    minus G) at random configurations to 1e-10 relative. C comes from M's jvps
    (Plant.coriolis), so this checks that jvp through the chain is right and elementwise; on
    panda its compile takes most of two minutes, so CI checks it on the pendulum (``-m slow``
    runs panda's). The unrolled solve on the arm's M agrees with numpy.linalg.solve."""
    from fjtune.model.plant import Plant

    pin, model, data, chain, theta0 = _imported(name)
    n = chain.n
    inertia, gravity = chain_dynamics(chain)
    plant = Plant(
        n=n,
        param_names=tuple(f"p{i}" for i in range(len(theta0))),
        inertia=inertia,
        gravity=gravity,
        stiffness=None,
        actuator_inertia=None,
        damping=None,
        h1=None,
        h2=None,
        d1=None,
        d2=None,
    )

    @jax.jit
    def derived(q, qd, th, b):
        M = inertia(q, th)
        Cqd = sum(plant.coriolis(q, qd, th)[:, j] * qd[j] for j in range(n)) if with_c else None
        return M, gravity(q, th), Cqd, solve(M, b)

    rng = np.random.default_rng(7)
    k = 4
    q, qd, b = rng.uniform(-math.pi, math.pi, (n, k)), rng.normal(size=(n, k)), rng.normal(size=(n, k))
    th = np.repeat(np.asarray(theta0)[:, None], k, axis=1)
    M, G, Cqd, x = derived(q, qd, th, b)
    for c in range(k):
        qp = _pin_q(model, q[:, c])
        Mp = pin.crba(model, data, qp)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T  # CRBA fills the upper triangle
        Gp = pin.computeGeneralizedGravity(model, data, qp)
        Cp = pin.rnea(model, data, qp, qd[:, c], np.zeros(n)) - Gp
        rel = lambda a, ref: np.abs(a - ref).max() / np.abs(ref).max()
        assert rel(M[:, :, c], Mp) < 1e-10
        assert rel(G[:, c], Gp) < 1e-10
        assert not with_c or rel(Cqd[:, c], Cp) < 1e-10
        assert rel(x[:, c], np.linalg.solve(Mp, b[:, c])) < 1e-10


@pytest.mark.parametrize("name", list(ROBOTS))
def test_newton_euler_matches_pinocchio(name):
    """The chain's Newton-Euler functions (what a chain spec's Plant uses): inverse dynamics
    against Pinocchio's rnea at random (q, q', q''), M against its CRBA, G against its
    generalized gravity and C q' + G against rnea at zero acceleration, to 1e-10 relative."""
    from fjtune.model.chain import chain_newton_euler

    pin, model, data, chain, theta0 = _imported(name)
    n = chain.n
    inertia, gravity, bias, inverse = chain_newton_euler(chain)
    derived = jax.jit(lambda q, qd, qdd, th: (inverse(q, qd, qdd, th), inertia(q, th), gravity(q, th), bias(q, qd, th)))
    rng = np.random.default_rng(11)
    k = 4
    q, qd, qdd = rng.uniform(-math.pi, math.pi, (n, k)), rng.normal(size=(n, k)), rng.normal(size=(n, k))
    tau, M, G, b = derived(q, qd, qdd, np.repeat(np.asarray(theta0)[:, None], k, axis=1))
    rel = lambda a, ref: np.abs(a - ref).max() / np.abs(ref).max()
    for c in range(k):
        qp = _pin_q(model, q[:, c])
        assert rel(tau[:, c], pin.rnea(model, data, qp, qd[:, c], qdd[:, c])) < 1e-10
        Mp = pin.crba(model, data, qp)
        assert rel(M[:, :, c], np.triu(Mp) + np.triu(Mp, 1).T) < 1e-10
        assert rel(G[:, c], pin.computeGeneralizedGravity(model, data, qp)) < 1e-10
        assert rel(b[:, c], pin.rnea(model, data, qp, qd[:, c], np.zeros(n))) < 1e-10
    assert np.array_equal(M, np.swapaxes(M, 0, 1))


def test_newton_euler_bias_and_feedforward_match_the_christoffel_path():
    """A chain spec's Plant takes C q' + G and the feedforward F0 = M0 qr'' + C0 qr' + G0 + K0 qr
    from Newton-Euler; the same Plant without them derives C from M's Christoffel symbols
    (Plant.coriolis), as for expression robots: both agree on planar_3link_chain (relative
    angles, rods as parameters, gravity an expression) at random states, parameters and times.
    F0' and F0'' (jvps over t of the Newton-Euler F0) against central differences of F0 and F0'
    (the Christoffel path's nested jvps take a minute to compile)."""
    import dataclasses
    from pathlib import Path

    import fjtune
    from fjtune.model.plant import matvec
    from fjtune.model.reference import Reference, feedforward, reference_sample

    robot = fjtune.load_robot(str(Path(__file__).parent / "data" / "planar_3link_chain.yaml"))
    plant = robot.plant
    assert plant.bias is not None and plant.inverse_dynamics is not None
    christoffel = dataclasses.replace(plant, bias=None, inverse_dynamics=None)
    rng = np.random.default_rng(2)
    k, n = 5, plant.n
    q, qd = jnp.asarray(rng.uniform(-3, 3, (n, k))), jnp.asarray(rng.normal(size=(n, k)))
    th = jnp.asarray(np.asarray(robot.theta0)[:, None] * rng.uniform(0.9, 1.1, (1, k)))
    col = lambda *v: jnp.broadcast_to(jnp.asarray(v)[:, None], (n, k))  # batch last, as the engine's rows
    ref = Reference(omega=jnp.full(k, 1.3), amplitude=col(0.3, 0.2, 0.4), phase=col(0.0, 1.0, 2.0), offset=q)
    ts, h = jnp.asarray(rng.uniform(0, 5, k)), 1e-4

    @jax.jit
    def both(q, qd, th, ts):
        cq = matvec(christoffel.coriolis(q, qd, th), qd) + plant.gravity(q, th)
        samples = [reference_sample(plant, ref, th, ts + d) for d in (-h, 0.0, h)]
        return plant.bias(q, qd, th), cq, samples, feedforward(christoffel, ref, th)(ts)

    b, cq, (lo, mid, hi), f0 = both(q, qd, th, ts)
    np.testing.assert_allclose(b, cq, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(mid.F0, f0, rtol=1e-12, atol=1e-11)
    for f, d in (("F0_d", "F0"), ("F0_dd", "F0_d")):
        fd = (getattr(hi, d) - getattr(lo, d)) / (2 * h)
        np.testing.assert_allclose(getattr(mid, f), fd, rtol=1e-6, atol=1e-6 * float(np.abs(fd).max()), err_msg=f)
