"""How to derive a serial chain's M(q), G(q): the ways measured for n = 2, 3, 7.

    python benchmarks/chain.py [--batch 1024] [--reps 20] [--sympy-limit 120]

Chains: a planar 2-link arm of rods, the planar 3-link arm of conf/robot/planar_3link.yaml (its
nominal numbers), panda (example-robot-data's URDF through fjtune.model.urdf). For each way:

- trace: building the program (Python tracing and lowering to StableHLO; for SymPy also the
  symbolic derivation and lambdify);
- compile: XLA compiling M, G and Plant.coriolis (C from M's jvps, as the engine does) and the
  unrolled solve, jitted together on an (n, batch) batch;
- step: one call of that program (median of ``reps``), the cost the engine's every RK4 stage pays.

Ways: ``newton_euler`` (fjtune.model.chain.chain_newton_euler, what a chain spec's Plant uses: M
column by column and C q' + G by recursive Newton-Euler on scalars with the constant frames
folded; the step is solve(M, -(C q' + G)) as Plant.accelerations computes it), ``kinematics``
(fjtune.model.chain.chain_dynamics: forward kinematics and geometric Jacobians on
joint-axis arrays, batch last), ``energies`` (M = d2T/dqd2 and G = dV/dq by JAX autodiff of the
kinetic and potential energy of a matrix forward kinematics, vmapped over the batch), ``sympy``
(the same Jacobian formula in SymPy, lambdified to JAX; n = 7 is given ``--sympy-limit``
seconds to derive).

``--feedforward``: instead, the reference sample (qr, qr', F0, F0', F0''; F0'' by nested jvps over
t) on an (n, batch) batch of times, as ``reference_table`` computes it per chunk: through
inverse dynamics for ``newton_euler``, through M's Christoffel symbols for ``kinematics``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the energies' reference derivation

import fjtune

fjtune.configure(cache_dir=None)  # every compile measured, none read back

import jax  # noqa: E402  # after configure()
import jax.numpy as jnp  # noqa: E402  # after configure()
import numpy as np  # noqa: E402  # after configure()
from test_chain import _energies  # noqa: E402  # after configure()

from fjtune.model.chain import Chain, ChainJoint, chain_dynamics, chain_newton_euler  # noqa: E402  # after configure()
from fjtune.model.plant import Plant, solve  # noqa: E402  # after configure()
from fjtune.model.reference import Reference, reference_sample  # noqa: E402  # after configure()


def rods(masses, lengths) -> tuple[Chain, np.ndarray]:
    joints = []
    for i, (m, length) in enumerate(zip(masses, lengths)):
        inertia = m * length**2 / 12
        joints.append(
            ChainJoint(
                mass=(lambda th, i=i: th[i]),
                com=(length / 2, 0.0, 0.0),
                inertia=(0.0, inertia, inertia, 0.0, 0.0, 0.0),
                xyz=(lengths[i - 1] if i else 0.0, 0.0, 0.0),
            )
        )
    return Chain(tuple(joints), gravity=(0.0, -9.81, 0.0)), np.asarray(masses, float)


def panda() -> tuple[Chain, np.ndarray]:
    from fjtune.model.urdf import imported_chain, urdf_spec

    dist = importlib.metadata.distribution("example-robot-data")
    path = dist.locate_file("cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf")
    chain, theta = imported_chain(urdf_spec(path, "panda", stiffness=1e4, motor_inertia=0.5, damping=5.0))
    return chain, np.asarray(theta)


CHAINS = {2: lambda: rods([2.0, 5.0], [1.0, 1.0]), 3: lambda: rods([6.0, 4.0, 3.0], [1.0, 1.0, 0.8]), 7: panda}


# ---- the ways ---------------------------------------------------------------------------------


def way_kinematics(chain):
    return chain_dynamics(chain)


def way_energies(chain):
    n = chain.n
    one_M = lambda q, th: jax.hessian(lambda qd: _energies(chain, q, qd, th)[0])(jnp.zeros(n, q.dtype))
    one_G = lambda q, th: jax.grad(lambda qq: _energies(chain, qq, jnp.zeros(n, q.dtype), th)[1])(q)
    return jax.vmap(one_M, in_axes=(-1, -1), out_axes=-1), jax.vmap(one_G, in_axes=(-1, -1), out_axes=-1)


def _sympy_derive(chain, p):
    """M and G of the chain in SymPy (the Jacobian formula), lambdified to JAX."""
    import sympy as sp

    n = chain.n
    q = sp.symbols(f"q1:{n + 1}")
    th = sp.symbols(f"th0:{p}")
    val = lambda x: x(th) if callable(x) else sp.Float(x)

    def rot(axis, a):
        k = sp.Matrix([sp.Float(v) for v in np.asarray(axis, float) / np.linalg.norm(axis)])
        K = sp.Matrix([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return sp.eye(3) + sp.sin(a) * K + (1 - sp.cos(a)) * K * K

    R, pos, Os, Zs, Cs, Rs = sp.eye(3), sp.zeros(3, 1), [], [], [], []
    for i, jt in enumerate(chain.joints):
        r, pitch, y = (sp.Float(v) for v in jt.rpy)
        pos = pos + R * sp.Matrix([sp.Float(v) for v in jt.xyz])
        R = R * rot((0, 0, 1), y) * rot((0, 1, 0), pitch) * rot((1, 0, 0), r)
        Os.append(pos)
        Zs.append(R * sp.Matrix([sp.Float(v) for v in np.asarray(jt.axis, float) / np.linalg.norm(jt.axis)]))
        R = R * rot(jt.axis, q[i])
        Rs.append(R)
        Cs.append(pos + R * sp.Matrix([sp.Float(v) for v in jt.com]))
    M = sp.zeros(n, n)
    G = sp.zeros(n, 1)
    g = sp.Matrix([sp.Float(v) for v in chain.gravity])
    for j, jt in enumerate(chain.joints):
        ixx, iyy, izz, ixy, ixz, iyz = (val(x) for x in jt.inertia)
        Iw = Rs[j] * sp.Matrix([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) * Rs[j].T
        Jv = sp.zeros(3, n)
        Jw = sp.zeros(3, n)
        for a in range(j + 1):
            Jv[:, a] = Zs[a].cross(Cs[j] - Os[a])
            Jw[:, a] = Zs[a]
        m = val(jt.mass)
        M += m * Jv.T * Jv + Jw.T * Iw * Jw
        G -= m * Jv.T * g
    M = M.applyfunc(sp.expand)  # SymPy's own form, as an expression spec would hold it
    fM = sp.lambdify([q, th], M.tolist(), modules="jax")
    fG = sp.lambdify([q, th], list(G), modules="jax")

    def inertia(qa, tha):
        rows = fM(list(qa), list(tha))
        shape = jnp.broadcast_shapes(qa.shape[1:], tha.shape[1:])
        return jnp.stack([jnp.stack([jnp.broadcast_to(x, shape) for x in row]) for row in rows])

    def gravity(qa, tha):
        shape = jnp.broadcast_shapes(qa.shape[1:], tha.shape[1:])
        return jnp.stack([jnp.broadcast_to(x, shape) for x in fG(list(qa), list(tha))])

    return inertia, gravity, sp.count_ops(M) + sp.count_ops(G)


def _sympy_child(n, p, out):
    chain, _ = CHAINS[n]()
    t = time.perf_counter()
    _, _, ops = _sympy_derive(chain, p)
    out.put((time.perf_counter() - t, ops))


# ---- the measure --------------------------------------------------------------------------


def measure(n, way, batch, reps, sympy_limit, feedforward=False):
    chain, theta0 = CHAINS[n]()
    p = len(theta0)
    t0 = time.perf_counter()
    note = ""
    if way == "sympy":
        if n == 7:  # derivation only, in a child process under a time limit
            ctx = mp.get_context("spawn")  # a fork of a process running JAX's threads may deadlock
            q = ctx.Queue()
            child = ctx.Process(target=_sympy_child, args=(n, p, q))
            child.start()
            child.join(sympy_limit)
            if child.is_alive():
                child.terminate()
                return {"trace": f">{sympy_limit} (derivation unfinished)", "compile": "-", "step": "-"}
            derive, ops = q.get()
            return {
                "trace": f"{derive:.1f} (derivation alone, {ops} operations)",
                "compile": "not run",
                "step": "not run",
            }
        inertia, gravity, ops = _sympy_derive(chain, p)
        note = f" ({ops} sympy operations)"
    elif way == "newton_euler":
        inertia, gravity, bias, inverse = chain_newton_euler(chain)
    else:
        inertia, gravity = way_kinematics(chain) if way == "kinematics" else way_energies(chain)
    if way != "newton_euler":
        bias = inverse = None
    plant = Plant(
        n=n,
        param_names=tuple(f"p{i}" for i in range(p)),
        inertia=inertia,
        gravity=gravity,
        stiffness=lambda th: jnp.ones_like(th[:1]),  # K0 qr: the feedforward's last term
        actuator_inertia=None,
        damping=None,
        h1=None,
        h2=None,
        d1=None,
        d2=None,
        bias=bias,
        inverse_dynamics=inverse,
    )

    def step(q, qd, th):
        M = inertia(q, th)
        if bias is not None:
            return solve(M, -bias(q, qd, th))
        r = -sum(plant.coriolis(q, qd, th)[:, j] * qd[j] for j in range(n)) - gravity(q, th)
        return solve(M, r)

    def sample(q, qd, th):  # q: the reference's offsets, qd[0]: the times
        ones = jnp.ones_like(q)
        ref = Reference(omega=jnp.ones_like(qd[0]), amplitude=0.3 * ones, phase=0.5 * ones, offset=q)
        out = reference_sample(plant, ref, th, qd[0])
        return out.F0, out.F0_d, out.F0_dd

    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(-math.pi, math.pi, (n, batch)))
    qd = jnp.asarray(rng.normal(size=(n, batch)))
    th = jnp.asarray(np.repeat(theta0[:, None], batch, axis=1))
    lowered = jax.jit(sample if feedforward else step).lower(q, qd, th)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(q, qd, th))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(compiled(q, qd, th))
        times.append(time.perf_counter() - t)
    return {
        "trace": f"{t1 - t0:.2f}{note}",
        "compile": f"{t2 - t1:.2f}",
        "step": f"{statistics.median(times) * 1e3:.3f} ms ({statistics.median(times) / batch * 1e9:.0f} ns/member)",
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--sympy-limit", type=float, default=120.0)
    ap.add_argument("--ways", default="newton_euler,kinematics,energies,sympy")
    ap.add_argument("--feedforward", action="store_true", help="time the reference sample (F0, F0', F0'')")
    ap.add_argument("--n", default="2,3,7")
    args = ap.parse_args()
    what = (
        "the reference sample (F0, F0', F0'')"
        if args.feedforward
        else "M, G, C (Plant.coriolis; newton_euler: C q' + G) and the unrolled solve"
    )
    print(
        f"# {what}, jitted together on an (n, {args.batch}) batch;"
        f" jax {jax.__version__}, {len(jax.devices())} CPU device(s), float64, no compilation cache"
    )
    print(f"{'n':>2}  {'way':<10}  {'trace s':<40}  {'compile s':<10}  step")
    for n in map(int, args.n.split(",")):
        for way in args.ways.split(","):
            r = measure(n, way, args.batch, args.reps, args.sympy_limit, args.feedforward)
            print(f"{n:>2}  {way:<10}  {r['trace']:<40}  {r['compile']:<10}  {r['step']}", flush=True)


if __name__ == "__main__":
    main()
