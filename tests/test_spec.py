"""Robot specs: the safe expression parser, the spec's validation, load_robot, and the paper's
robots as specs."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from fjtune.errors import FjtuneError
from fjtune.model.expr import affine_in, parse
from fjtune.model.spec import load_robot, read_yaml, robot_from_spec

from helpers import assert_refused


def one_link():
    """A small valid spec (a pendulum on an elastic joint)."""
    return {
        "name": "bench",
        "source": "a test",
        "n": 1,
        "parameters": {"m": {"nominal": 1.0, "amp": 0.1, "freq": 1.0}, "l": 0.5, "K": 50.0, "J": 0.2, "B": 0.1},
        "joints": {"stiffness": ["K"], "motor_inertia": ["J"], "damping": ["B"]},
        "links": {"inertia": [["m*l**2"]], "gravity": ["m*9.81*l*sin(q1)"]},
    }


def refused(spec, key: str, contains: str = ""):
    with pytest.raises(FjtuneError) as e:
        robot_from_spec(spec)
    msg = str(e.value)
    assert e.value.key == key and len(msg.splitlines()) == 1 and contains in msg, msg
    return msg


UNSAFE = [
    '__import__("os").system("true")',
    "q1.__class__",
    "(lambda: 1)()",
    "q1[0]",
    "'m'",
    "max(q1, key=m)",
    "open('f')",
    "eval('1')",
    "[q for q in (1,)]",
    "m if q1 else l",
    "q1 < 1",
    "exec",
    "m.real",
    "*q1",
    "{1: 2}",
    "f'{m}'",
    "m @ l",
    "m := 2",
    "not m",
    "m and l",
]


@pytest.mark.parametrize("text", UNSAFE)
def test_unsafe_expressions_are_refused_naming_the_spec_and_the_expression(text):
    spec = one_link()
    spec["links"]["inertia"] = [[text]]
    msg = refused(spec, "robot[bench].links.inertia[0][0]")
    assert repr(text) in msg


def test_names_are_refused_where_they_are_not_allowed():
    for key, place, text, contains in (
        ("joints", "stiffness", "K*q1", "unknown name 'q1'"),  # the joints read parameters only
        ("links", "gravity", "m*g*sin(q1)", "unknown name 'g'"),
        ("links", "gravity", "m*sin(qd1)", "unknown name 'qd1'"),
        ("links", "gravity", "sign(q1)*m", "sign is allowed only inside disturbance"),
    ):
        spec = one_link()
        spec[key][place] = [text]
        refused(spec, f"robot[bench].{key}.{place}[0]", contains)
    spec = one_link()
    spec["delayed"] = {"h1": ["th1"]}  # h1 is delayed by tau1: link states only
    refused(spec, "robot[bench].delayed.h1[0]", "unknown name 'th1'")
    spec = one_link()
    spec["disturbance"] = {"coefficients": {"c1": 1.0}, "d1": ["c1*m"]}  # no parameters in d
    refused(spec, "robot[bench].disturbance.d1[0]", "unknown name 'm'")
    spec["disturbance"]["d1"] = ["c1*sign(q1)"]  # a sign of a position is no switching input
    refused(spec, "robot[bench].disturbance.d1[0]", "only of a velocity name")


def test_bad_specs_one_line_each():
    def case(edit, key, contains):
        spec = one_link()
        edit(spec)
        refused(spec, key, contains)

    case(lambda s: s.update(mass=1), "robot[bench].mass", "unknown key")
    case(lambda s: s["parameters"]["m"].update(ampl=1), "robot[bench].parameters.m.ampl", "unknown key")
    case(lambda s: s["joints"].update(stiffness=["K", "K"]), "robot[bench].joints.stiffness", "list of 1")
    case(lambda s: s["links"].update(inertia=[["m", "0"]]), "robot[bench].links.inertia[0]", "list of 1")
    case(lambda s: s["links"].update(inertia=[["m*l**2*cos(q1)"]]), "robot[bench].links.inertia", "positive definite")
    case(lambda s: s["parameters"].update(K=-5.0), "robot[bench].joints.stiffness[0]", "> 0")
    case(lambda s: s["parameters"].update(K=0), "robot[bench].joints.stiffness[0]", "> 0")
    case(lambda s: s["parameters"].update(J=0.0), "robot[bench].joints.motor_inertia[0]", "> 0")
    case(lambda s: s["parameters"].update(B=-0.1), "robot[bench].joints.damping[0]", ">= 0")
    case(lambda s: s["parameters"].update(q1=1.0), "robot[bench].parameters.q1", "reserved")
    case(lambda s: s.pop("source"), "robot[bench].source", "missing")
    case(lambda s: s.update(n=0), "robot[bench].n", "integer")
    case(lambda s: s["links"].update(chain={}), "robot[bench].links", "not both")
    case(
        lambda s: s.update(controller_model={"parameters": {"mass": 2.0}}),
        "robot[bench].controller_model.parameters.mass",
        "unknown parameter",
    )
    case(
        lambda s: s.update(controller_model={"parameters": {"m": -1.0}}),
        "robot[bench].links.inertia",
        "the controller's model",
    )
    case(
        lambda s: s.update(h_bounds={b: "1" for b in ("B11", "B12", "B21", "B22", "B23")}),
        "robot[bench].h_bounds.B24",
        "missing",
    )
    case(
        lambda s: s.update(h_bounds={b: "q1" for b in ("B11", "B12", "B21", "B22", "B23", "B24")}),
        "robot[bench].h_bounds.B11",
        "unknown name 'q1'",
    )
    case(lambda s: s.update(workspace=[[1.0, -1.0]]), "robot[bench].workspace[0]", "lo < hi")


def test_disturbances_must_be_affine_in_the_switching_inputs():
    spec = one_link()
    spec["disturbance"] = {"coefficients": {"c1": 0.2}, "d1": ["c1*sign(qd1)*sw"]}  # a product of two switches
    refused(spec, "robot[bench].disturbance.d1[0]", "affine")
    spec["disturbance"]["d1"] = ["c1*tanh(sign(qd1))"]
    refused(spec, "robot[bench].disturbance.d1[0]", "affine")
    spec["disturbance"]["d1"] = ["c1*qd1**2*sign(qd1) + (1 - c1)*sw*qd1"]  # affine in the switches, not in qd1
    r = robot_from_spec(spec)
    s, w, v = 1.0, -1.0, 0.7
    got = r.plant.d1(jnp.array([v]), jnp.zeros(1), jnp.array([s]), jnp.zeros(1), w, jnp.array(r.dist_coef))
    assert float(got[0]) == 0.2 * v**2 * s + 0.8 * w * v


def test_affinity_by_sympy():
    names = {"qd1", "sw", "c"}
    p = lambda t: parse(t, "k", names, signs=frozenset({"qd1"}))
    assert affine_in(p("c*qd1*sign(qd1) + sw*(1 - c) + 3"), ["sign(qd1)", "sw"])
    assert not affine_in(p("sign(qd1)**2"), ["sign(qd1)"])
    assert not affine_in(p("abs(sw)"), ["sw"])


def test_expression_values_and_gradient_elementwise_on_batch_axes():
    """An expression of every allowed function against numpy, on (2, 3) arrays, and its gradient
    against a central difference."""
    text = "sqrt(abs(a)) + exp(-b)*tanh(a) - max(a, b, 0.5)/(1 + a**2) + log(2 + cos(b)) * sin(a) + tan(a/9) + min(a, -b)**3"
    e = parse(text, "k", {"a", "b"})
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    expect = (
        np.sqrt(np.abs(a))
        + np.exp(-b) * np.tanh(a)
        - np.maximum(np.maximum(a, b), 0.5) / (1 + a**2)
        + np.log(2 + np.cos(b)) * np.sin(a)
        + np.tan(a / 9)
        + np.minimum(a, -b) ** 3
    )
    with jax.enable_x64(True):
        got = np.asarray(e({"a": jnp.asarray(a), "b": jnp.asarray(b)}))
        np.testing.assert_allclose(got, expect, rtol=1e-14, atol=1e-14)
        f = lambda x: e({"a": x, "b": 0.3})
        x, h = 0.37, 1e-6
        np.testing.assert_allclose(float(jax.grad(f)(x)), (float(f(x + h)) - float(f(x - h))) / (2 * h), rtol=1e-8)
    assert parse("pi/2", "k", ()).value == np.pi / 2 and parse("1e-3", "k", ()).value == 1e-3


def test_load_robot_by_name_and_path_is_cached_per_file_and_mtime(tmp_path):
    assert load_robot("two_link") is load_robot("two_link")
    with pytest.raises(FjtuneError, match="single_link, two_link.*or a path"):
        load_robot("three_link")
    with pytest.raises(FjtuneError, match="no such file"):
        load_robot(str(tmp_path / "nope.yaml"))
    path = tmp_path / "bench.yaml"
    path.write_text(yaml.safe_dump(one_link(), sort_keys=False))
    r = load_robot(str(path))
    assert r.name == "bench" and r.plant.param_names == ("m", "l", "K", "J", "B") and load_robot(str(path)) is r
    spec = one_link()
    spec["parameters"]["l"] = 0.6
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    os.utime(path, ns=(1, 10**18))  # a new mtime, whatever the file system's resolution
    r2 = load_robot(str(path))
    assert r2 is not r and r2.theta0[1] == 0.6
    path.write_text("name: bench\nname: other\n")
    with pytest.raises(FjtuneError, match="once"):
        read_yaml(path, "robot[bench]")


# ---- the paper's robots ---------------------------------------------------------------------


@pytest.mark.parametrize("name", ["single_link", "two_link"])
def test_paper_specs_A6_bounds_bound_their_delayed_terms(name):
    """|H1| <= B11 |x1| + B12 |x2| and |H2| <= B21 |x1| + ... + B24 |x4| (A6) with each B at the
    box's ranges, at random states inside random boxes: the spec's h_bounds against its h1, h2."""
    r = load_robot(name)
    rng = np.random.default_rng(3)
    n = r.n
    with jax.enable_x64(True):
        for _ in range(30):
            ranges = rng.uniform(0.05, 4.0, 4)
            x = [jnp.asarray(rng.uniform(-1, 1, (n, 200)) * m) for m in ranges]
            x[:] = [
                xi * (ranges[i] / np.maximum(np.linalg.norm(np.asarray(xi), axis=0), ranges[i]))
                for i, xi in enumerate(x)
            ]
            b = [float(f(*ranges)) for f in r.h_bounds]
            norm = lambda v: np.linalg.norm(np.asarray(v), axis=0)
            h1, h2 = r.plant.h1(x[0], x[1]), r.plant.h2(*x)
            assert np.all(norm(h1) <= b[0] * norm(x[0]) + b[1] * norm(x[1]) + 1e-12)
            assert np.all(norm(h2) <= sum(b[2 + i] * norm(x[i]) for i in range(4)) + 1e-12)


def test_paper_specs_keep_the_parameter_and_coefficient_order():
    """theta's and dist_coef's order is the specs' order (Monte-Carlo draws, plant.* keys)."""
    assert load_robot("two_link").plant.param_names == ("m1", "m2", "l1", "l2", "g", "K1", "K2", "J1", "J2", "B1", "B2")
    assert load_robot("two_link").dist_coef[:3] == (0.2, 0.25, 0.5) and len(load_robot("two_link").dist_coef) == 14
    assert load_robot("single_link").plant.param_names == ("M", "mgl", "K", "J", "B")
    assert load_robot("single_link").dist_coef == (0.5, 0.2, 0.5, 0.5, 0.5, 0.25, 0.5)


# ---- the command line ---------------------------------------------------------------------


def test_cli_refuses_a_bad_spec_file_and_an_unknown_robot(tmp_path, capsys):
    spec = one_link()
    spec["links"]["gravity"] = ['__import__("os").system("touch pwned")']
    path = tmp_path / "specs" / "bench.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(spec))
    out = tmp_path / "run"
    out.mkdir()
    base = ["simulate", "+experiment=single_link", "sim.t_end=0.1", f"hydra.run.dir={out / 'x'}"]
    assert_refused([*base, f"plant.robot={path}"], "robot[bench].links.gravity[0]", out, capsys)
    assert_refused([*base, "plant.robot=three_link"], "single_link, two_link, or a path", out, capsys)


def test_check_without_A6_bounds_says_so(tmp_path, capsys):
    """check records the gain-free bounds and the linearisation, and says the theorem is not evaluable."""
    from fjtune.cli import main

    path = tmp_path / "specs" / "bench.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(one_link()))
    out = tmp_path / "run"
    main(["check", "+experiment=single_link", f"plant.robot={path}", f"hydra.run.dir={out}"])
    assert "Theorem 3.1: not evaluable: the spec gives no h_bounds" in capsys.readouterr().out
    rep = json.loads((out / "check.json").read_text())
    assert rep["certified"] is None and rep["theorem31"] == "not evaluable: the spec gives no h_bounds"
    assert rep["bounds"]["lambda_M"] == pytest.approx(1.1 * 0.5**2, rel=1e-12)  # m l^2 at m = 1.1
    assert "spectral_abscissa" in rep["linearisation"]


# ---- the controller's own model ------------------------------------------------------------


def _with_controller_model(name, overrides):
    from fjtune.model.spec import robot_dir

    data = read_yaml(robot_dir() / f"{name}.yaml", f"robot[{name}]")
    data["controller_model"] = {"parameters": overrides}
    return robot_from_spec(data)


def test_controller_model_is_the_plant_at_the_controllers_nominal_values():
    """The controller's plant at theta0 is the plant at the controller's values: F0 and K0."""
    from fjtune.model import Reference, reference_sample

    r = _with_controller_model("two_link", {"m2": 4.0, "K1": 90.0})
    assert r.controller_theta0[1] == 4.0 and r.controller_theta0[5] == 90.0 and r.theta0[1] == 5.0
    with jax.enable_x64(True):
        th0, thc = jnp.asarray(r.theta0), jnp.asarray(r.controller_theta0)
        ref = Reference(omega=jnp.asarray(1.0), amplitude=jnp.ones(2), phase=jnp.zeros(2), offset=jnp.zeros(2))
        for t in (0.0, 0.7, 2.1):
            got, want = reference_sample(r.controller_plant, ref, th0, t), reference_sample(r.plant, ref, thc, t)
            plants = reference_sample(r.plant, ref, th0, t)
            for k in ("F0", "F0_d", "F0_dd"):
                np.testing.assert_allclose(getattr(got, k), getattr(want, k), rtol=1e-14, atol=1e-12)
            assert not np.allclose(got.F0_d, plants.F0_d)
        np.testing.assert_array_equal(r.controller_plant.stiffness(th0), [90.0, 100.0])


def test_controller_model_equal_to_the_plant_changes_no_bit_and_a_wrong_mass_changes_the_error():
    from fjtune import load
    from fjtune.sim.params import broadcast
    from fjtune.sim.simulate import simulate

    p = load("single_link", "sim.t_end=0.5")
    robots = (
        p.robot,
        _with_controller_model("single_link", {"M": 1.0, "K": 100.0}),
        _with_controller_model("single_link", {"M": 1.5}),
    )
    runs = [
        simulate(r, broadcast(p.params, 1), controller=p.controller, settings=p.settings, trajectories=True)
        for r in robots
    ]
    for k in ("q1", "u"):
        np.testing.assert_array_equal(runs[1].trajectories[k], runs[0].trajectories[k], err_msg=k)
    assert np.abs(np.asarray(runs[2].trajectories["q1"]) - np.asarray(runs[0].trajectories["q1"])).max() > 1e-4
    assert runs[2].metrics.rms_error[0] != runs[0].metrics.rms_error[0]


def test_example_spec_loads_and_its_M_G_are_the_energies_derivatives():
    """docs/examples/planar_two_link.yaml: M = d2T/dqd2 and G = dV/dq of the point masses'
    kinetic and potential energies, by JAX's autodiff of their positions."""
    from helpers import REPO

    r = load_robot(str(REPO / "docs" / "examples" / "planar_two_link.yaml"))
    m1, m2, l1, l2, g = r.theta0[:5]

    def energies(q, qd):
        def coms(q):
            a, b = q[0], q[0] + q[1]
            p1 = jnp.stack([l1 * jnp.sin(a), -l1 * jnp.cos(a)])  # q = 0: hanging down
            p2 = p1 + jnp.stack([l2 * jnp.sin(b), -l2 * jnp.cos(b)])
            return p1, p2

        v1, v2 = jax.jvp(coms, (q,), (qd,))[1]
        T = 0.5 * (m1 * v1 @ v1 + m2 * v2 @ v2)
        p1, p2 = coms(q)
        return T, g * (m1 * p1[1] + m2 * p2[1])

    rng = np.random.default_rng(5)
    with jax.enable_x64(True):
        th = jnp.asarray(r.theta0)
        for q in rng.uniform(-3, 3, (10, 2)):
            q = jnp.asarray(q)
            M = jax.hessian(lambda qd, q=q: energies(q, qd)[0])(jnp.zeros(2))
            G = jax.grad(lambda q: energies(q, jnp.zeros(2))[1])(q)
            np.testing.assert_allclose(r.plant.inertia(q, th), M, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(r.plant.gravity(q, th), G, rtol=1e-13, atol=1e-13)


def test_a_chain_spec_gives_the_expression_specs_M_and_G():
    """links.chain (standard DH, planar, gravity along the links at q = 0) against the example's
    M and G typed as expressions: the same point masses, derived by the chain's kinematics."""
    pytest.importorskip("fjtune.model.chain")
    from helpers import REPO

    data = read_yaml(REPO / "docs" / "examples" / "planar_two_link.yaml", "robot[planar_two_link]")
    data.pop("controller_model")
    data["links"] = {
        "chain": {
            "gravity": ["g", 0.0, 0.0],
            "joints": [
                {"dh": {"a": "l1"}, "link": {"mass": "m1"}},  # a point mass at the distal frame's origin
                {"dh": {"a": "l2"}, "link": {"mass": "m2"}},
            ],
        }
    }
    chain, typed = robot_from_spec(data), load_robot(str(REPO / "docs" / "examples" / "planar_two_link.yaml"))
    rng = np.random.default_rng(7)
    with jax.enable_x64(True):
        q = jnp.asarray(rng.uniform(-3, 3, (2, 16)))
        th = jnp.asarray(np.asarray(typed.theta0)[:, None] * rng.uniform(0.8, 1.2, (len(typed.theta0), 16)))
        for f in ("inertia", "gravity"):
            np.testing.assert_allclose(
                getattr(chain.plant, f)(q, th), getattr(typed.plant, f)(q, th), rtol=1e-12, atol=1e-12, err_msg=f
            )
