"""The robustness margin (``python -m fjtune margin``, :mod:`fjtune.study.margin`): its bracket
against an independent integration of the linearised loop, bit-for-bit reproducibility, the
replayed failing plant, the stiffness direction's K against K0, bad input.

The known answer. Example 4.1 regulated to q = 0 with perturbations and disturbances off and
the delayed terms scaled by 150: near the origin H1 = q1(t - tau1) cos(q1'(t - tau1)) is
q1(t - tau1) (H2 is of second order), so the loop is the linear delay system
x' = A0 x + A1 x(t - tau1) with the controller's equations (12)-(27) written out below. Its
characteristic quasi-polynomial P0(s) + e^(-s tau1) P1(s) has one crossing of the imaginary axis
(found from |P0(iw)| = |P1(iw)|), so the loop is stable for tau1 below it and unstable above.
Over a finite run a member "fails" when |x| passes the divergence threshold in the settle window,
so the margin the engine finds is the factor where that happens: an independent fine-step RK4
of the linear system (numpy, linear interpolation of the delayed q1, none of the engine's code)
must stay below the threshold at the bracket's "passes" end and pass it at its "fails" end, and
both ends lie above the stability limit.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune.cli import main
from fjtune.config import step_control_from
from fjtune.sim.closed_loop import ClosedLoop
from fjtune.sim.status import Status
from fjtune.study.aggregate import job_rows
from fjtune.study.margin import margin, scaled
from fjtune.verbs.margin import search_of, worst_at

from helpers import assert_refused

BASE_TAU1, SH, T_END, THRESHOLD, Q10 = 0.005, 150.0, 10.0, 1e-3, 1e-6
LINEAR = (
    "reference.amplitude=[0]",
    f"init.q1=[{Q10}]",
    f"uncertainty.delayed_term_scale={SH}",
    f"plant.tau1={BASE_TAU1}",
    f"plant.tau2={BASE_TAU1}",
    "montecarlo.init_offset=0",
    f"sim.t_end={T_END}",
    f"sim.divergence_threshold={THRESHOLD}",
    "sim.progress=false",
)
# Every draw is the same plant (nothing drawn changes it): 4 draws decide at level 0.5, confidence 0.9.
SMALL = (
    "sweep.failure_level=0.5",
    "sweep.confidence=0.9",
    "margin.direction=tau1",
    "margin.draws=4",
    "margin.batch=8",
    "margin.rtol=0.05",
    "margin.max_factor=8",
)
EXPERIMENT = "single_link_nominal"


def linear_loop():
    """(A0, A1) of the linearised loop at the origin, x = [q1, q1', q2, q2', eta1, eta2]."""
    M, mgl, K, J, B = 1.0, 10.0, 100.0, 1.0, 0.9
    k1, k2, k01, k3, k4, k02 = 2.0, 10.0, 20.0, 40.0, 60.0, 80.0
    q1, q1d, q2, q2d, eta1, eta2 = np.eye(6)
    xh2 = eta1 + k01 * q1  # (13), qr = 0 and F0 = 0
    xb3 = q2 + k2 * xh2 / K  # (15)
    xh4 = eta2 + k02 * q2  # (24)
    xb4 = xh4 + k3 * xb3  # (21)
    ff = -k4 * xb4
    u = B * xh4 - K * (q1 - q2) + J * ff  # (27)
    A0, A1 = np.zeros((6, 6)), np.zeros((6, 6))
    A0[0], A0[2] = q1d, q2d
    A0[1] = (K * (q2 - q1) - mgl * q1) / M  # sin q1 ~ q1
    A1[1] = -SH * q1 / M  # H1 ~ q1(t - tau1)
    A0[3] = (u - B * q2d - K * (q2 - q1)) / J
    A0[4] = (k1 * k01 - k01**2) * q1 - k01 * eta1  # (12)
    A0[5] = -k02 * (eta2 + k02 * q2) + ff  # (23)
    return A0, A1


def stability_limit() -> float:
    """The smallest tau1 at which a root of det(s I - A0 - A1 e^(-s tau1)) reaches the imaginary axis."""
    A0, A1 = linear_loop()
    assert np.all(np.linalg.eigvals(A0 + A1).real < 0)  # stable without the delay
    P0 = np.poly(A0)
    P1 = np.poly(A0 + A1) - P0  # A1 has rank one: the determinant is affine in e^(-s tau)

    def modulus2(P):  # |P(iw)|^2 as a polynomial in w
        c = P[::-1]
        re = np.polynomial.Polynomial([c[k] * (1j**k).real for k in range(len(c))])
        im = np.polynomial.Polynomial([c[k] * (1j**k).imag for k in range(len(c))])
        return re * re + im * im

    ws = [w.real for w in (modulus2(P0) - modulus2(P1)).roots() if abs(w.imag) < 1e-9 and w.real > 0]
    assert len(ws) == 1  # one crossing frequency: unstable for every larger delay
    w = ws[0]
    e = -np.polyval(P0, 1j * w) / np.polyval(P1, 1j * w)  # e^(-i w tau)
    return float((-np.angle(e)) % (2 * np.pi) / w)


def linear_peak(tau1: float, h: float = 2.5e-4) -> float:
    """The largest |(q1, q1', q2, q2')| over the settle window [T/2, T] of the linear system,
    classical RK4 at step h, the delayed q1 linearly interpolated, constant history before 0."""
    A0, A1 = linear_loop()
    n, lag = round(T_END / h), tau1 / h
    x = np.zeros(6)
    x[0], x[4] = Q10, -20.0 * Q10  # eta1(0) = -k01 q1(0): xh2(0) = 0
    hist = np.empty(n + 1)
    hist[0] = Q10

    def f(x, k_at):
        back = max(k_at - lag, 0.0)
        i = int(np.floor(back))
        delayed = hist[i] if i >= k else hist[i] + (back - i) * (hist[i + 1] - hist[i])
        return A0 @ x + A1[:, 0] * delayed

    peak = 0.0
    for k in range(n):
        k1 = f(x, k)
        k2 = f(x + h / 2 * k1, k + 0.5)
        k3 = f(x + h / 2 * k2, k + 0.5)
        k4 = f(x + h * k3, k + 1)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        hist[k + 1] = x[0]
        if (k + 1) * h >= T_END / 2:
            peak = max(peak, float(np.linalg.norm(x[:4])))
    return peak


@pytest.fixture(scope="module")
def found():
    cfg = fjtune.config.load_config(EXPERIMENT, *LINEAR, *SMALL)
    problem = fjtune.config.problem_from(cfg)
    return margin(problem, cfg.montecarlo, step_control_from(cfg, verify_default=True), "tau1", search_of(cfg))


@pytest.fixture(scope="module")
def verb_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("margin") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("sys.argv", ["fjtune"])
        main(["margin", f"+experiment={EXPERIMENT}", *LINEAR, *SMALL, f"hydra.run.dir={out}"])
    return out, json.loads((out / "margin.json").read_text())


def test_the_bracket_holds_the_independent_linear_threshold(found):
    b = found.failure
    assert b.reason == "rtol" and b.passes is not None and b.fails is not None
    assert b.fails / b.passes - 1 <= 0.05
    limit = stability_limit() / BASE_TAU1
    assert 1.2 < limit < b.passes  # unstable but too slow to pass the threshold in the run below the bracket
    assert linear_peak(b.passes * BASE_TAU1) < THRESHOLD < linear_peak(b.fails * BASE_TAU1)
    assert found.counts(b.passes)["failures"] == 0 and found.counts(b.fails)["failures"] == 4


def test_the_verb_reproduces_the_library_bit_for_bit(found, verb_run):
    out, rec = verb_run
    assert (out / "margin.png").stat().st_size > 0
    assert rec["margin"]["passes"] == found.failure.passes and rec["margin"]["fails"] == found.failure.fails
    assert [t["factor"] for t in rec["tried"]] == list(found.results)
    for t, f in zip(rec["tried"], found.results):
        c = found.counts(f)
        for k in ("failures", "unresolved", "decision", "verified", "dt_min", "failure_hi", "ultimate_bound_median"):
            assert t[k] == c[k] or (t[k] is None and not np.isfinite(c[k])), (f, k)  # every digit (JSON: inf as null)


# Sequential stopping: 16 draws in 2 looks of 8 at level 0.2, confidence 0.9 (0.95 a look): 8 failures
# of 8 decide "fails" at the first look, a passing factor needs 14 failure-free draws (the second).
LOOKS = ("margin.draws=16", "margin.looks=2", "sweep.failure_level=0.2")


def test_sequential_stopping_saves_draws_and_keeps_the_fixed_verdicts(found):
    over = [o for o in SMALL if o.split("=")[0] not in {k.split("=")[0] for k in LOOKS}]
    cfg = fjtune.config.load_config(EXPERIMENT, *LINEAR, *over, *LOOKS)
    problem = fjtune.config.problem_from(cfg)
    seq = margin(problem, cfg.montecarlo, step_control_from(cfg, verify_default=True), "tau1", search_of(cfg))
    b, fixed = seq.failure, found.failure
    assert (b.passes, b.fails, b.reason) == (fixed.passes, fixed.fails, fixed.reason)
    assert list(seq.results) == list(found.results)  # the same factors, batch by batch
    for f, r in seq.results.items():
        n = len(r["status"])
        assert n == (8 if Status.is_failure(r["status"]).all() else 16), f  # decided fails at look 1
        for k in ("status", "ultimate_bound"):  # the first draws: bit for bit those of the fixed design's batch
            np.testing.assert_array_equal(r[k][:4], found.results[f][k], err_msg=f"{f} {k}")
    assert seq.counts(b.fails)["decision"] == "above" and seq.counts(b.passes)["decision"] == "below"
    assert seq.members == sum(len(r["status"]) for r in seq.results.values()) < 16 * len(seq.results)


def test_the_replayed_failing_plant_fails_with_simulate(verb_run):
    _, rec = verb_run
    replay = rec["replay"]
    assert replay["factor"] == rec["margin"]["fails"] and "sim.verify=true" in replay["overrides"]
    again = fjtune.load(EXPERIMENT, *replay["overrides"])
    assert float(again.params.plant.tau[0]) == pytest.approx(rec["margin"]["fails"] * BASE_TAU1, rel=1e-12)
    res = fjtune.simulate(again)
    assert Status.is_failure(res.metrics.status[0])


def test_the_worst_case_at_the_ends_agrees_with_the_draws(found):
    """The box is the draws' plant up to an initial offset of 1e-9 rad on q1(0) = 1e-6 (the
    perturbations and disturbances are 0; the linear loop's peak scales by 1 +- 0.001), so the
    search's worst plant at the "passes" end must stay bounded (the margin holds against it) and
    the one at the "fails" end must fail."""
    worst = ("worst.budget=18", "worst.first_batch=8", "worst.starts=1", "worst.directions=7")
    cfg = fjtune.config.load_config(EXPERIMENT, *LINEAR, *SMALL, *worst, "montecarlo.init_offset=1e-9")
    passes, fails = (worst_at(cfg, found, f) for f in (found.failure.passes, found.failure.fails))
    assert passes["factor"] == found.failure.passes and fails["factor"] == found.failure.fails
    assert not passes["failed"] and passes["status"] == "ok" and passes["ultimate_bound"] < THRESHOLD
    assert fails["failed"] and fails["members"] <= 18


def test_the_stiffness_direction_softens_the_plant_not_the_controller():
    p = fjtune.load("single_link", "sim.t_end=1").params
    batch = fjtune.broadcast(p, 2)
    soft = scaled(batch, ("uncertainty.stiffness_scale",), jnp.asarray([1.0, 4.0]))
    loop = ClosedLoop(fjtune.load("single_link").robot.plant, None)
    one = jax.tree.map(lambda a: a[1], soft)
    assert float(one.plant.stiffness_scale) == 0.25
    assert np.asarray(loop.nominal(one).K0).tolist() == [100.0]  # the controller's K0 is the model's
    th = jnp.asarray([1.1, 9.0, 104.0, 1.05, 0.8])  # theta(t) at some t
    K_th = th.at[2].multiply(0.25)  # the same plant with its K entry (nominal and perturbation) divided by 4
    args = (
        jnp.asarray([0.3]),
        jnp.asarray([0.2]),
        jnp.asarray([0.1]),
        jnp.asarray([-0.4]),
        jnp.asarray([1.5]),
        jnp.asarray([0.0]),
        jnp.asarray([0.0]),
        (jnp.asarray([1.0]), jnp.asarray([1.0]), jnp.asarray(1.0)),
    )
    plain = one.plant.replace(stiffness_scale=None)
    got = loop.plant.accelerations(th, *args, one.plant)
    want = loop.plant.accelerations(K_th, *args, plain)
    assert all(np.allclose(g, w, rtol=1e-14, atol=0) for g, w in zip(got, want))


BAD = {
    "direction": (["margin.direction=gains.k7"], "margin.direction='gains.k7': must be one of delays, tau1"),
    "nothing to scale": (["margin.direction=perturbation"], "is 0 in this experiment"),
    "start": (["margin.start=0"], "margin.start=0"),
    "budget": (
        ["margin.draws=3", "sweep.failure_level=0.05", "sweep.confidence=0.95"],
        "margin.draws=3: cannot decide any factor: with no failure, 59 draws",
    ),
    "budget with looks": (
        ["margin.draws=64", "margin.looks=4", "sweep.failure_level=0.05", "sweep.confidence=0.95"],
        "margin.draws=64: cannot decide any factor: with no failure, 86 draws in margin.looks=4 looks",
    ),
    "looks": (["margin.looks=5"], "margin.looks=5: must be <= margin.draws=4"),
    # the same delay buffer as the fixture's (the longest delay reachable: 0.056 s), so no new programs
    "fails at 1": ([f"plant.tau1={2.8 * BASE_TAU1}", "margin.stop=4", "margin.max_factor=4"], "the margin is below 1"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys):
    overrides, expected = BAD[case]
    keys = {o.split("=")[0] for o in overrides}
    base = [o for o in (*LINEAR, *SMALL) if o.split("=")[0] not in keys]
    assert_refused(
        ["margin", f"+experiment={EXPERIMENT}", *base, *overrides, f"hydra.run.dir={tmp_path / 'run'}"],
        expected,
        tmp_path,
        capsys,
    )


def test_a_multirun_over_gains_aggregates_the_margins(tmp_path, verb_run):
    _, rec = verb_run
    for i, scale in enumerate(("1", "2")):  # two jobs' directories as Hydra leaves them
        job = tmp_path / str(i)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- +experiment={EXPERIMENT}\n- gains.scale={scale}\n")
        (job / "margin.json").write_text(json.dumps(rec | {"margin": rec["margin"] | {"passes": float(i + 1)}}))
    (tmp_path / "other").mkdir()  # a job of another verb: no row
    rows = job_rows(tmp_path)
    assert [(r["job"], r["gains.scale"], r["passes"]) for r in rows] == [("0", "1", 1.0), ("1", "2", 2.0)]
    assert rows[0]["fails"] == rec["margin"]["fails"] and rows[0]["direction"] == "tau1"
