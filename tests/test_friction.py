"""Joint friction (``friction`` in a robot spec): the smooth Coulomb model against the exact
stick-slip solution of a mass under a sinusoidal force, through the real engine; the spec's
checks; sign terms that would make a switching surface attract are refused."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune.control import CONTROLLERS
from fjtune.errors import FjtuneError
from fjtune.model.spec import robot_from_spec

# The mass and its force: m v' = F0 sin(W t) - Fc sgn(v), stuck while |F0 sin(W t)| <= Fc.
MASS, F0, FC, W = 1.0, 1.5, 1.0, math.pi
T_END, DT, SAVE = 4.0, 2e-4, 2e-3
WIDTHS = (1e-2, 1e-3, 1e-4)


def stick_slip(t_end: float, m=MASS, f0=F0, fc=FC, w=W):
    """The exact solution from rest at t = 0 as its phases: a list of (t0, t1, x0, s), s = 0 for
    a stick at x0 and +-1 for a slip from rest at (t0, x0) in that direction. Each slip is in
    closed form; its end (v back to 0) is bracketed on a fine grid and found by bisection."""
    r = fc / f0
    a = math.asin(r)

    def v(t, t0, s):
        return (f0 / w * (math.cos(w * t0) - math.cos(w * t)) - fc * s * (t - t0)) / m

    def x(t, t0, x0, s):
        return (
            x0
            + (
                f0 / w * (math.cos(w * t0) * (t - t0) - (math.sin(w * t) - math.sin(w * t0)) / w)
                - fc * s * (t - t0) ** 2 / 2
            )
            / m
        )

    def breakaway(t):
        """First time >= t at which |F| exceeds Fc (t itself if it already does)."""
        if abs(f0 * math.sin(w * t)) > fc:
            return t
        k = math.floor(w * t / math.pi)
        phase = w * t - k * math.pi
        return ((k + (phase > a)) * math.pi + a) / w

    phases, t, x0 = [], 0.0, 0.0
    while t < t_end:
        tb = breakaway(t)
        if tb > t:
            phases.append((t, min(tb, t_end), x0, 0))
            t = tb
            if t >= t_end:
                break
        s = 1 if math.sin(w * t) > 0 else -1
        step, lo = 1e-4, t + 1e-9
        while s * v(lo + step, t, s) > 0 and lo < t_end:
            lo += step
        hi = lo + step
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if s * v(mid, t, s) > 0 else (lo, mid)
        te = min(lo, t_end)
        phases.append((t, te, x0, s))
        x0, t = x(te, t, x0, s), te

    def at(ts):
        ts = np.asarray(ts, float)
        xs, vs = np.empty_like(ts), np.empty_like(ts)
        for t0, t1, xa, s in phases:
            sel = (ts >= t0) & (ts <= t1)
            for i in np.flatnonzero(sel):
                xs[i] = xa if s == 0 else x(ts[i], t0, xa, s)
                vs[i] = 0.0 if s == 0 else v(ts[i], t0, s)
        return xs, vs

    return phases, at


def test_the_closed_form_is_a_solution():
    """The independent solution itself: sticks and slips alternate, x, v continuous, and
    m v' + Fc sgn(v) = F by finite differences inside each slip."""
    phases, at = stick_slip(T_END)
    kinds = [s for *_, s in phases]
    assert kinds[0] == 0 and {-1, 1} <= set(kinds) and 0 in kinds[1:]
    for t0, t1, _, s in phases:
        if s == 0 or t1 - t0 < 1e-2:
            continue
        tm, h = (t0 + t1) / 2, 1e-5
        _, v = at([tm - h, tm + h])
        acc = (v[1] - v[0]) / (2 * h)
        assert acc * MASS == pytest.approx(F0 * math.sin(W * tm) - FC * s, abs=1e-6)
    ts = np.linspace(0, T_END, 4001)
    xs, vs = at(ts)
    assert np.max(np.abs(np.diff(xs))) < 2e-2 and np.max(np.abs(np.diff(vs))) < 2e-2  # continuous


def mass_spec(side: str = "motor"):
    """A free mass on the motor side (a spring too soft to matter), Coulomb friction of width w."""
    return {
        "name": "coulomb_mass",
        "source": "a test: a mass with Coulomb friction",
        "n": 1,
        "parameters": {"K": 1e-12, "J": MASS, "Fc": FC, "w": 1e-3},
        "joints": {"stiffness": ["K"], "motor_inertia": ["J"], "damping": [0.0]},
        "links": {"inertia": [[1.0]], "gravity": ["0"]},
        "friction": {side: {"coulomb": ["Fc"], "width": ["w"]}},
    }


@dataclasses.dataclass(frozen=True)
class OpenLoop:
    """u = F0 qr(t): with the reference qr = sin(W t), the sinusoidal force, open loop."""

    def continuous_size(self, n):
        return 0

    def init(self, q1, q2, ref, gains, eta0, sample_time):
        return (), ()

    def step(self, q1, q2, c, z, ref, gains, nom):
        return F0 * ref.qr, ()

    def sample(self, k, dt, q1, q2, z, sample_time):
        return z


def test_smooth_coulomb_friction_converges_to_the_exact_stick_slip_solution(tmp_path, monkeypatch):
    import yaml

    monkeypatch.setitem(CONTROLLERS, "open_loop", OpenLoop())
    path = tmp_path / "coulomb_mass.yaml"
    path.write_text(yaml.safe_dump(mass_spec()))
    problem = fjtune.load(
        "quanser_flexible_joint",
        f"plant.robot={path}",
        "plant.tau1=0.001",
        "plant.tau2=0.001",
        "controller.kind=open_loop",
        f"reference.omega={W}",
        "reference.amplitude=[1.0]",
        f"sim.t_end={T_END}",
        f"sim.dt={DT}",
        f"sim.save_every={SAVE}",
        "sim.verify=false",
    )
    params = problem.batch(len(WIDTHS))
    theta0 = np.array(params.plant.theta0)
    theta0[:, problem.robot.plant.param_names.index("w")] = WIDTHS
    params = dataclasses.replace(params, plant=params.plant.replace(theta0=jnp.asarray(theta0)))
    out = fjtune.simulate(problem, params, trajectories=True)
    # The step control sees the friction: at rest its slope Fc / width is a mode of rate
    # Fc / (m width), and RK4's real stability interval ends at -2.7852935634.
    np.testing.assert_allclose(out.metrics.stable_step, 2.7852935634 * MASS * np.array(WIDTHS) / FC, rtol=1e-6)
    assert np.all(out.metrics.step_margin > 1)
    _, at = stick_slip(T_END)
    x_ref, v_ref = at(out.t)
    ex = np.max(np.abs(out.trajectories["q2"][:, :, 0] - x_ref), axis=1)
    ev = np.max(np.abs(out.trajectories["q2d"][:, :, 0] - v_ref), axis=1)
    print("widths", WIDTHS, "max |x error|", ex, "max |v error|", ev)
    # O(width): each tenfold smaller width cuts both errors at least fivefold
    assert np.all(ex[1:] < ex[:-1] / 5) and np.all(ev[1:] < ev[:-1] / 5), (ex, ev)
    assert ex[-1] < 5e-4 and ev[-1] < 1e-3, (ex, ev)


def test_link_side_friction_enters_the_link_equation():
    """On the link side the friction is subtracted from d1: q1'' = (K (q2 - q1) - Fc tanh(q1'/w) - Fv q1') / M."""
    spec = mass_spec("link")
    spec["friction"]["link"]["viscous"] = [0.3]
    spec["parameters"]["K"] = 2.0
    pl = robot_from_spec(spec).plant
    r = robot_from_spec(spec)
    p = r.plant_params()
    th = jnp.asarray(r.theta0)
    q1, q1d, q2, q2d = (jnp.array([v]) for v in (0.1, 4e-4, 0.3, -0.2))
    a1, a2 = pl.accelerations(th, q1, q1d, q2, q2d, jnp.zeros(1), 0.0, 0.0, (1.0, 1.0, 1.0), p)
    want = 2.0 * (0.3 - 0.1) - FC * math.tanh(4e-4 / 1e-3) - 0.3 * 4e-4
    assert float(a1[0]) == pytest.approx(want, rel=1e-14)
    assert float(a2[0]) == pytest.approx(-2.0 * (0.3 - 0.1) / MASS, rel=1e-14)  # no friction on the motor


def refused(spec, key, contains=""):
    with pytest.raises(FjtuneError) as e:
        robot_from_spec(spec)
    assert e.value.key == key and contains in str(e.value) and len(str(e.value).splitlines()) == 1, str(e.value)


def test_friction_keys_are_checked():
    s = mass_spec()
    del s["friction"]["motor"]["width"]
    refused(s, "robot[coulomb_mass].friction.motor.width", "velocity scale")
    s = mass_spec()
    s["parameters"]["w"] = 0.0
    refused(s, "robot[coulomb_mass].friction.motor.width[0]", "> 0")
    s = mass_spec()
    s["parameters"]["Fc"] = -1.0
    refused(s, "robot[coulomb_mass].friction.motor.coulomb[0]", ">= 0")
    s = mass_spec()
    s["friction"]["motor"]["coulomb"] = ["qd1"]
    refused(s, "robot[coulomb_mass].friction.motor.coulomb[0]", "unknown name")
    s = mass_spec()
    s["friction"]["joint"] = s["friction"].pop("motor")
    refused(s, "robot[coulomb_mass].friction.joint", "unknown key")
    s = mass_spec()
    s["friction"]["motor"]["coulomb"] = ["Fc", "Fc"]
    refused(s, "robot[coulomb_mass].friction.motor.coulomb", "list of 1")


def test_a_sign_term_opposing_the_motion_is_refused():
    """-c sgn(v) in d1 or d2 makes the surface attract; +c sgn(v) (the paper's) is accepted."""
    s = mass_spec()
    del s["friction"]
    s["disturbance"] = {"coefficients": {"c": 0.2}, "d1": ["0"], "d2": ["-c*sign(thd1)"]}
    refused(s, "robot[coulomb_mass].disturbance.d2[0]", "friction.motor")
    s["disturbance"]["d2"] = ["c*sign(thd1)"]
    s["disturbance"]["d1"] = ["0.1 - c*sign(qd1)"]
    refused(s, "robot[coulomb_mass].disturbance.d1[0]", "friction.link")
    s["disturbance"]["d1"] = ["0.1 + c*sign(qd1)"]
    robot_from_spec(s)
    # two links: the sign of (M^-1 c)_j decides, not that of the coefficient alone
    two = {
        "name": "two",
        "source": "a test",
        "n": 2,
        "parameters": {"K": 10.0},
        "joints": {"stiffness": ["K", "K"], "motor_inertia": [1.0, 1.0], "damping": [0.0, 0.0]},
        "links": {"inertia": [[2.0, 1.9], [1.9, 2.0]], "gravity": ["0", "0"]},
        "disturbance": {"coefficients": {}, "d1": ["0", "sign(qd1)"], "d2": ["0", "0"]},
    }
    refused(two, "robot[two].disturbance.d1[0]", "opposes the motion")  # (M^-1)_01 < 0


def test_the_theorems_disturbance_bounds_include_the_friction():
    """|d| <= a |q'| + c must hold with friction: Fv joins the motor row's q2' column and the
    largest Fc over the time grid (here 1 + 0.2 from its perturbation) its constant."""
    from fjtune.theory.bounds import _friction_bounds

    s = mass_spec()
    s["parameters"]["Fc"] = {"nominal": FC, "amp": 0.2, "freq": 1.0}
    s["friction"]["motor"]["viscous"] = [0.05]
    r = robot_from_spec(s)
    p = r.plant_params()
    theta = r.plant.theta(jnp.linspace(0.0, 2 * math.pi, 65)[:, None], p)  # (T, p)
    rows = np.asarray(_friction_bounds(r.plant, theta))
    np.testing.assert_allclose(rows, [[0.0, 0.0, 0.0], [0.0, 0.05, FC + 0.2]], atol=1e-12)
    v = np.linspace(-1, 1, 201)
    assert np.all(np.abs((FC + 0.2) * np.tanh(v / 1e-3) + 0.05 * v) <= rows[1, 1] * np.abs(v) + rows[1, 2] + 1e-15)


def test_a_monte_carlo_box_that_makes_the_friction_negative_is_refused():
    """Fc = 1 + 0.2 sin(t) reaches 1 - 0.2 X for the largest amplitude factor X: valid iff X <= 5."""
    from types import SimpleNamespace

    from fjtune.sim.uncertainty import check_valid

    s = mass_spec()
    s["parameters"]["Fc"] = {"nominal": FC, "amp": 0.2, "freq": 1.0}
    r = robot_from_spec(s)
    base = SimpleNamespace(plant=r.plant_params())
    check_valid(r, base, SimpleNamespace(amp_factor=[0.5, 4.9]))
    with pytest.raises(FjtuneError) as e:
        check_valid(r, base, SimpleNamespace(amp_factor=[0.5, 5.1]))
    assert e.value.key == "montecarlo.amp_factor" and "friction.motor" in str(e.value) and "-0.02" in str(e.value)


def test_the_example_bench_loads_with_friction_on_both_sides():
    from pathlib import Path

    from fjtune.model.spec import load_robot

    r = load_robot(str(Path(__file__).resolve().parent.parent / "docs" / "examples" / "friction_bench.yaml"))
    th = jnp.asarray(r.theta0)
    np.testing.assert_allclose(np.asarray(r.plant.friction.motor(th)), [[0.01], [0.0], [1e-3]])
    np.testing.assert_allclose(np.asarray(r.plant.friction.link(th)), [[0.002], [0.0], [1e-3]])
