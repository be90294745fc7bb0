"""Theorem 3.1 check (fjtune.theory): bounds, chain, k02 interval, certification, bad input.

Independent sources: the chain's formulas (docs/theorem.md) re-evaluated here in plain NumPy
from Example 4.1's closed forms (docs/model.md; F0 and its derivatives worked by hand, not
fjtune's autodiff), brute force on grids of their own, checked in turn against the numbers
docs/theorem.md quotes; numpy.roots for the k02 quadratic; closed-form F12 values worked by hand.
Tests named ``regression_pin`` compare fjtune with itself (values it produced or a wrapper with
what it wraps): they catch changes, not errors.
"""

import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
from beartype import beartype
from jaxtyping import jaxtyped

import fjtune
from fjtune.errors import FjtuneError
from fjtune.theory import (
    CONSTANT_NAMES,
    ChainLevels,
    HBounds,
    bounds_from_config,
    certify,
    check_h_bounds,
    evaluate,
    k02_interval,
    sequential_gains,
)
from fjtune.verbs.check import main as run
from fjtune.verbs.check import validate

from helpers import run_cli

PAPER_GAINS = np.array([2.0, 10.0, 20.0, 40.0, 60.0, 80.0])  # Example 4.1
# A certified point of Example 4.1 (printed deltas), found by check.mode=min_gains_joint (seed 0):
# fjtune's own output, so "it is certified" is a regression pin; the hand chain below checks it.
CERTIFIED_GAINS = np.array([5.14816, 57.7425, 264.927, 660.357, 756141.0, 713695.0])
CERTIFIED_CONSTANTS = np.array(
    [
        200.384,
        6.74676e-08,
        37.2241,
        6095.46,
        44.1661,
        0.000690226,
        837.191,
        124.776,
        0.000205517,
        1.08736,
        8.48379,
        3.37189e-06,
        89.5087,
        0.120171,
        9.35977e-05,
        155.746,
        123.618,
        0.0138569,
        3.91688e-07,
        1.31246e-06,
        0.0422748,
        29885.5,
    ]
)


def compose(experiment: str, *overrides: str):
    """A validated Config as ``python -m fjtune check`` composes it (the verb's validate too)."""
    cfg = fjtune.config.load_config(experiment, *overrides)
    validate(cfg)
    return cfg


@pytest.fixture(scope="module")
def single_link():
    cfg = compose("single_link")
    return cfg, bounds_from_config(cfg)


def constants_of(cfg) -> np.ndarray:
    return np.array([getattr(cfg.check.constants, n) for n in CONSTANT_NAMES])


# Hand evaluations of the same formulas on the same samples agree with fjtune to rounding: at most
# 7.1e-15 relative (eps0 at the certified point; O 2.2e-16, Q 3.9e-15, mu 2.2e-16, F12 and the
# two-link eigenvalue bounds 0 to 3.3e-16). A 4x margin over that would be a few ulp, which any
# reordering of a sum breaks; 1e-13 is a rounding floor that still catches any wrong term.
FORMULA_RTOL = 1e-13


# ---- level P: Example 4.1 by brute force from the model's closed forms --------------------------

SPEC_41 = dict(
    lambda_m=0.8,
    lambda_M=1.2,
    lambda_Mdot=0.4,
    lambda_K=105,
    lambda_K0inv=0.01,
    lambda_Jinv=1.25,
    lambda_dJB=0.3164,
    epsK=0.05,
    epsJ=0.25,
    eps1=0.9905,
    eps2=0.6484,
    eps3=6.177,
    eps7=0.1078,
    qr_max=1,
    qr_d_max=1,
    K0inv_F0_max=1.0741,
    K0inv_F0d_max=1.09,
    K0inv_F0dd_max=1.044,
)


def example41(t: np.ndarray) -> dict[str, np.ndarray]:
    """Example 4.1 (model.md) at times t, qr = sin t, in closed form: the perturbed plant, F0 of
    eq. (10) with F0', F0'' differentiated by hand, and the spec's level-P integrands."""
    s, c = np.sin(t), np.cos(t)
    M, Md = 1 + 0.2 * np.sin(2 * t), 0.4 * np.cos(2 * t)
    dmgl, dK = np.sin(t / 2), 5 * np.cos(t / 2)
    dJ, dB = 0.2 * np.sin(t / 5), 0.1 * np.cos(t / 10)
    J, B = 1 + dJ, 0.9 + dB
    F0 = -s + 10 * np.sin(s) + 100 * s  # M0 qr'' + mgl0 sin qr + K0 qr
    F0d = 99 * c + 10 * np.cos(s) * c
    F0dd = -99 * s - 10 * np.sin(s) * c**2 - 10 * np.cos(s) * s
    dFd = (M - 1) * (-s) + dmgl * np.sin(s)  # perturbed minus nominal M qr'' + mgl sin qr
    return dict(
        M=M,
        Md=Md,
        mgl=10 + dmgl,
        K=100 + dK,
        dK=dK,
        J=J,
        dJ=dJ,
        B=B,
        dB=dB,
        qr=s,
        qr_d=c,
        F0=F0,
        F0d=F0d,
        F0dd=F0dd,
        eps1=-dFd - dK * s + dK * F0 / 100,  # -dFd - dK qr + dK K0^-1 F0
        eps2=-(dB / J) * F0d / 100 + (dK / J) * (s - F0 / 100) - (dJ / J) * F0dd / 100,  # Delta F4
    )


def example41_sups(t: np.ndarray) -> dict[str, float]:
    """Levels P and r of docs/theorem.md §1 as plain maxima over the samples t."""
    f = example41(t)
    sup = lambda v: float(np.abs(v).max())
    return dict(
        lambda_m=float(f["M"].min()),
        lambda_M=sup(f["M"]),
        lambda_Mdot=sup(f["Md"]),
        lambda_K=sup(f["K"]),
        lambda_K0inv=1 / 100,
        lambda_Jinv=sup(1 / f["J"]),
        lambda_dJB=sup(f["B"] / f["J"] - 0.9 / 1.0),
        epsK=sup(f["dK"] / 100),
        epsJ=sup(f["dJ"] / f["J"]),
        eps1=sup(f["eps1"]),
        eps2=sup(f["eps2"]),
        eps3=sup(f["dK"] / f["J"]),
        eps7=sup(f["dB"] / f["J"]),
        qr_max=sup(f["qr"]),
        qr_d_max=sup(f["qr_d"]),
        K0inv_F0_max=sup(f["F0"] / 100),
        K0inv_F0d_max=sup(f["F0d"] / 100),
        K0inv_F0dd_max=sup(f["F0dd"] / 100),
    )


# Brute force: 400,001 points on the closed common period [0, 20 pi] (spacing 1.6e-4; it agrees
# with 2,000,001 points to 2e-9). fjtune samples 4096 points of the period, so its sups lie below
# the true ones by its grid's sampling error: measured at most 1.2e-5 relative (eps2; eps3 5.9e-6,
# eps1 1.7e-6, eps7 4.4e-7, lambda_dJB 1.7e-7, the rest 0 or 2e-16).
BRUTE_POINTS = 400_001
PLANT_RTOL = 5e-5  # measured 1.2e-5


def test_example41_plant_and_reference_bounds_match_a_brute_force_evaluation(single_link):
    _, b = single_link
    got = b.named()
    brute = example41_sups(np.linspace(0.0, 20 * np.pi, BRUTE_POINTS))
    assert set(brute) == set(SPEC_41) <= set(got)
    for name, quoted in SPEC_41.items():
        # the brute force implements the spec: it rounds to each quoted number's last digit
        decimals = len(str(quoted).partition(".")[2])
        assert abs(brute[name] - quoted) <= 0.5 * 10.0**-decimals * (1 + 1e-9), (name, brute[name], quoted)
        assert got[name] == pytest.approx(brute[name], rel=PLANT_RTOL, abs=0), name
        assert got[name] <= brute[name] * (1 + 1e-8), name  # a sup on a subgrid: not above the sup
    # level I by hand: q1(0) - qr(0) = 0.5, q1'(0) - qr'(0) = -1, c8 = |eta20 - F0'(0)/100| = 109/100
    assert [float(b.initial[f"c{i}"]) for i in range(1, 9)] == pytest.approx(
        [0.5, 1, 0, 0, 0, 0, 0, 1.09], rel=FORMULA_RTOL, abs=1e-15
    )  # measured 0


# ---- level O: the chain against a hand evaluation of the spec's formulas ----------------------


def hand_chain(k, c, delta_mode: str, T: int) -> dict:
    """Levels V to (46) of spec §1 for Example 4.1, from the model's formulas in plain NumPy:
    O1..O6, the Q diagonal, lambda_q, eps0, epsd and mu (NaN unless every Q entry is > 0)."""
    k1, k2, k01, k3, k4, k02 = k
    al1, al5, be2, be3, be4, be6 = c[:6]
    a = dict(zip(range(1, 16), c[6:21]))
    rho = c[21]
    t = np.linspace(0, 20 * np.pi, T, endpoint=False)  # common period of Example 4.1
    M, mgl = 1 + 0.2 * np.sin(2 * t), 10 + np.sin(t / 2)
    dK, dJ, dB = 5 * np.cos(t / 2), 0.2 * np.sin(t / 5), 0.1 * np.cos(t / 10)
    J = 1 + dJ
    lm, lM, lMdot, lK, lKi = 0.8, 1.2, 0.4, 105.0, 0.01
    lJi, ldJB = 1.25, np.abs((0.9 + dB) / J - 0.9).max()
    epsK, epsJ, eps3, eps7 = 0.05, np.abs(dJ / J).max(), np.abs(dK / J).max(), np.abs(dB / J).max()
    al2, al3, al4, al6 = be2 / k1**2, be3 / k2**2, be4 / (k2 * k3) ** 2, be6 / (k2 * k3) ** 2
    # level V, R0 at q1 = 0.5 (others 0), qr(0) = 0, qr'(0) = 1: xb2(0) = e2(0) = -1 + 0.5 k1
    c1, c3, c7, c8 = 0.5, 0.0, 0.0, 1.09
    V = (
        al1 * c1**2 / 2
        + (-1 + 0.5 * k1) ** 2
        + be3 * (c7 + c3 * lKi) ** 2 / 2
        + be4 * (c8 + c7 + c3 * lKi) ** 2 / 2
        + al2 / 2 * 1.0 * 0.5**2
    )  # V_P(0): tau1 B11^2 x1(0)^2
    r1, r2, r3, r4, r5 = np.sqrt(2 * V / np.array([al1, lm, al3, al4, al5]))
    x1m, x2m = 1 + r1, r2 + k1 * r1 + 1
    M1, M2, M3 = (M * k1**2 + mgl).max(), lM * k1, 0.0
    b11, b12, b21, b22 = 1.0, 0.0, 0.0, 0.0
    b23, b24 = 1.2 * x2m**2, (1.0 if x1m >= np.pi / 2 else np.sin(x1m))
    eps4 = eps5 = k2 * lKi * eps3
    eps6 = np.abs(k3 * dB / J - dK / J).max()
    tight = delta_mode == "tight"
    f1, f23, f3, f2 = (1 / k1**2, 1 / (k2 * k3) ** 2, 1 / k3**2, 1 / k2**2) if tight else (1, 1, 1, 1)
    d11 = be2 * ((b11**2 + b21**2) * f1 + 2 * b12**2 + 2 * b22**2)
    d12 = 2 * be2 * (b12**2 + b22**2) * f1
    d21, d22 = 2 * be6 * b23**2 * f23, 4 * be6 * b23**2 * lKi**2 * f3
    d23 = d22
    d31, d32, d33 = 4 * be6 * b24**2 * f23, 4 * be6 * b24**2 * f23, 2 * be6 * b24**2 * f2
    O1 = a[1] + a[2] + a[3] + d11
    O2 = (
        M2
        + (al1 + M1 + lK) ** 2 / (4 * a[1])
        + a[4]
        + a[5]
        + a[6]
        + a[13]
        + 1 / (2 * rho**2)
        + 2 / al2
        + d12
        + d22
        + lMdot / 2
    )
    O3 = (
        (1 + epsK) * k2
        + M3
        + (M1 + lK) ** 2 / (4 * a[2])
        + (M2 + M3) ** 2 / (4 * a[4])
        + a[7]
        + a[8]
        + a[9]
        + a[14]
        + 1 / (2 * rho**2)
        + 2 / al2
        + d23
        + lMdot / 2
    )
    O4 = lK**2 / (4 * a[5]) + (lK + al3 * lKi * k01 * k2) ** 2 / (4 * a[7]) + a[10] + a[11] + d21 + d33
    O5 = (al4 * lKi * k01 * k2 * k3) ** 2 / (4 * a[8]) + (al3 + al4 * k3**2) ** 2 / (4 * a[10]) + al4 * k3 + a[12] + d32
    O6 = (
        al5**2 * (eps3**2 / (4 * a[3]) + eps4**2 / (4 * a[6]) + eps5**2 / (4 * a[9]))
        + (al3 + al5 * eps6) ** 2 / (4 * a[11])
        + al5 * ldJB
        + (al4 * k02 + al4 * k3 + al5 * epsJ * k4 + al5 * eps7) ** 2 / (4 * a[12])
        + al5**2 * a[15]
        + al5**2 * lJi**2 / (4 * rho**2)
        + (1 / al2 + 1 / al6) * al5**2 * lJi**2
        + d31
    )
    O = np.array([O1, O2, O3, O4, O5, O6])  # noqa: E741 the paper's symbol
    # (45), (46): Q, eps0 (with the sups over t of d10, d20, d30, F10), epsd over R (F9), mu
    f = example41(t)
    x4m = r5 + r4 + np.abs(f["F0d"]).max() / 100 + k3 * r3
    d10 = be2 * ((b11**2 + b21**2) * f1 * (f["qr"] ** 2).max() + (b12**2 + b22**2) * (f["qr_d"] ** 2).max())
    d20 = be6 * b23**2 * (np.abs(f["F0"]).max() / 100) ** 2 * f23
    d30 = be6 * b24**2 * (np.abs(f["F0d"]).max() / 100) ** 2 * f23
    eps1, eps2 = np.abs(f["eps1"]).max(), np.abs(f["eps2"]).max()
    eps0 = eps1**2 / (4 * a[13]) + eps1**2 / (4 * a[14]) + eps2**2 / (4 * a[15]) + d10 + d20 + d30
    # |d1| <= 0.5|q1'| + 0.2 + 1, |d2| <= 0.5|q1'| + 0.5|q2'| + 0.25 + 0.5 (model.md)
    epsd = max(0.5 * x2m + 1.2, 0.5 * x2m + 0.5 * x4m + 0.75)
    coef = np.array([al1, 1 - epsK, lm, al3, al4, al5])
    Q = coef * np.asarray(k, float) - O
    lam_q = Q.min()
    mu = np.sqrt((eps0 + 2 * rho**2 * epsd**2) / lam_q) if lam_q > 0 else np.nan
    return dict(
        O=O, coef=coef, Q=Q, ratios=coef * np.asarray(k, float) / O, lambda_q=lam_q, eps0=eps0, eps_d=epsd, mu=mu
    )


def hand_O(k, c, delta_mode: str, T: int) -> np.ndarray:
    return hand_chain(k, c, delta_mode, T)["O"]


@pytest.mark.parametrize("delta_mode", ["printed", "tight"])
def test_O1_to_O6_match_a_hand_evaluation(single_link, delta_mode):
    cfg, b = single_link
    for k, c in ((PAPER_GAINS, constants_of(cfg)), (CERTIFIED_GAINS, CERTIFIED_CONSTANTS)):
        out = evaluate(b, jnp.asarray(k), jnp.asarray(c), delta_mode=delta_mode)
        expected = hand_O(k, c, delta_mode, cfg.check.time_grid)
        np.testing.assert_allclose(np.asarray(out.O), expected, rtol=FORMULA_RTOL)  # measured 2.2e-16


# ---- F1: the k02 interval ----------------------------------------------------------------------


def test_k02_interval_is_the_quadratics_roots():
    al4, al5, a12, cc, rest = 2e-4, 0.5, 0.03, 0.02, 0.1
    lo, hi = np.asarray(k02_interval(al4, al5, a12, cc, rest))
    # alpha5 k - rest - (alpha4 k + cc)^2 / (4 a12) = 0
    roots = np.sort(np.roots([-(al4**2) / (4 * a12), al5 - al4 * cc / (2 * a12), -rest - cc**2 / (4 * a12)]))
    # np.roots agrees with a 50-digit evaluation to 2.2e-16; fjtune's (B - s)/2A loses digits to
    # cancellation on the lower root when the interval is this wide: measured 1.7e-11 (upper 2e-16)
    np.testing.assert_allclose(lo, roots[0], rtol=6e-11)
    np.testing.assert_allclose(hi, roots[1], rtol=FORMULA_RTOL)
    slack = lambda k: al5 * k - rest - (al4 * k + cc) ** 2 / (4 * a12)
    assert slack(0.5 * (lo + hi)) > 0 > max(slack(0.9 * lo), slack(1.1 * hi))
    # empty unless a12 alpha5^2/alpha4^2 - alpha5 cc/alpha4 > O6_rest (spec F1)
    big_rest = a12 * al5**2 / al4**2 - al5 * cc / al4
    assert np.isnan(np.asarray(k02_interval(al4, al5, a12, cc, 1.01 * big_rest))).all()
    assert np.isfinite(np.asarray(k02_interval(al4, al5, a12, cc, 0.99 * big_rest))).all()


# ---- certification -------------------------------------------------------------------------------


def test_regression_pin_certified_point_of_min_gains_joint(single_link):
    """fjtune against itself: the point min_gains_joint found stays certified, lambda_q is Q's
    minimum, certify (batched) agrees with evaluate. The hand check is the next test."""
    _, b = single_link
    out = evaluate(b, jnp.asarray(CERTIFIED_GAINS), jnp.asarray(CERTIFIED_CONSTANTS))
    assert isinstance(out, ChainLevels) and bool(out.certified)
    # the record's shape annotations hold (checked through a subclass: ChainLevels stays unchecked)
    levels = {f.name: getattr(out, f.name) for f in dataclasses.fields(ChainLevels)}
    jaxtyped(typechecker=beartype)(type("CheckedLevels", (ChainLevels,), {}))(**levels)
    Q = np.asarray(out.Q)
    assert float(out.lambda_q) == Q.min() and Q.min() > 0
    assert np.all(np.asarray(out.ratios) > 1)
    assert np.isfinite(float(out.mu)) and float(out.mu) > 0
    lo, hi = np.asarray(out.k02_interval)
    assert lo < CERTIFIED_GAINS[5] < hi
    assert np.all(np.asarray(out.necessary_actual) > np.asarray(out.necessary_required))
    batch = jnp.asarray([CERTIFIED_GAINS, CERTIFIED_GAINS * np.array([1, 0.95, 1, 1, 1, 1])])
    res = certify(b, batch, jnp.asarray(CERTIFIED_CONSTANTS))
    assert np.asarray(res["certified"]).tolist() == [True, False]
    assert float(res["mu"][0]) == pytest.approx(float(out.mu), rel=FORMULA_RTOL)  # measured 0
    assert np.isnan(float(res["mu"][1]))


@pytest.mark.parametrize("delta_mode", ["printed", "tight"])
def test_certification_lambda_q_eps0_and_mu_match_a_hand_evaluation(single_link, delta_mode):
    """(45)-(46) by hand (hand_chain): Q, lambda_q, eps0, epsd, mu and the verdict, at the
    certified point, at 5 % less k2 (F12: not upward closed, and here not downward either) and
    at the paper's gains."""
    cfg, b = single_link
    points = [
        (CERTIFIED_GAINS, CERTIFIED_CONSTANTS, True),
        (CERTIFIED_GAINS * np.array([1, 0.95, 1, 1, 1, 1]), CERTIFIED_CONSTANTS, False),
        (PAPER_GAINS, constants_of(cfg), False),
    ]
    for k, c, certified in points:
        hand = hand_chain(k, c, delta_mode, cfg.check.time_grid)
        out = evaluate(b, jnp.asarray(k), jnp.asarray(c), delta_mode=delta_mode)
        assert bool(hand["Q"].min() > 0) is certified and min(k[0], k[1], k[3], k[1] * k[3]) > 1
        assert bool(out.certified) is certified
        # measured: Q 3.9e-15, lambda_q 4.4e-16, eps0 7.1e-15, epsd 0, mu 2.2e-16 (both modes)
        np.testing.assert_allclose(out.Q, hand["Q"], rtol=FORMULA_RTOL)
        np.testing.assert_allclose(out.lambda_q, hand["lambda_q"], rtol=FORMULA_RTOL)
        np.testing.assert_allclose(out.eps0, hand["eps0"], rtol=FORMULA_RTOL)
        np.testing.assert_allclose(out.eps_d, hand["eps_d"], rtol=FORMULA_RTOL)
        if certified:
            assert 0 < hand["mu"] < np.inf
            np.testing.assert_allclose(out.mu, hand["mu"], rtol=FORMULA_RTOL)
        else:
            assert np.isnan(hand["mu"]) and np.isnan(out.mu)


def test_paper_gains_break_the_closed_form_necessary_conditions(single_link, tmp_path):
    cfg, b = single_link
    out = evaluate(b, jnp.asarray(PAPER_GAINS), jnp.asarray(constants_of(cfg)))
    # F12 by hand: (1.2*2 + 105/2 + 0.4/2)/0.95, 1.05*10/0.8, 2*40, 4 sin(1) 1.25 * 10*40
    hand = [(1.2 * 2 + 105 / 2 + 0.2) / 0.95, 1.05 * 10 / 0.8, 80.0, 4 * math.sin(1) * 1.25 * 400]
    np.testing.assert_allclose(np.asarray(out.necessary_required), hand, rtol=FORMULA_RTOL)  # measured 0
    rep = run(cfg, tmp_path)
    assert not rep["certified"] and rep["mu"] is None
    holds = [bool(a > r) for a, r in zip(PAPER_GAINS[[1, 2, 4, 5]], hand)]  # k2, k01, k4, k02
    assert holds == [False, True, False, False]
    assert [n["holds"] for n in rep["necessary"]] == holds
    assert len(rep["necessary_failing"]) == 3
    saved = json.loads((tmp_path / "check.json").read_text())
    assert saved["bounds"]["lambda_dJB"] == pytest.approx(0.3164, abs=5e-5)
    # the paper's gains fail the theorem's conditions yet stabilise the loop locally
    assert saved["linearisation"]["locally_stable"] and saved["linearisation"]["spectral_abscissa"] < 0
    assert {d["name"] for d in saved["conditions"]} and all(
        set(d) >= {"name", "required", "actual", "ratio"} for d in saved["conditions"]
    )


def test_sequential_procedure_meets_every_condition_at_the_margin(single_link):
    cfg, b = single_link
    k = sequential_gains(b, jnp.asarray(CERTIFIED_CONSTANTS), margin=0.02, delta_mode="printed", verbatim=False)
    # the ratios by hand (not by fjtune's evaluate, which sequential_gains itself iterates on)
    hand = hand_chain(np.asarray(k), CERTIFIED_CONSTANTS, "printed", cfg.check.time_grid)
    np.testing.assert_allclose(hand["ratios"], 1.02, rtol=FORMULA_RTOL)  # measured 2.2e-16
    assert hand["Q"].min() > 0 and min(k[0], k[1], k[3]) > 1
    assert bool(evaluate(b, k, jnp.asarray(CERTIFIED_CONSTANTS)).certified)


# ---- n = 2: induced 2-norms ---------------------------------------------------------------------


def test_two_link_inertia_bounds_are_eigenvalue_extremes():
    cfg = compose("two_link", "check.time_grid=512")
    got = bounds_from_config(cfg).named()
    t = np.linspace(0, 4 * np.pi, 512, endpoint=False)[:, None]
    q = np.linspace(-np.pi, np.pi, 17)[None, :]  # M depends on q11 - q12 only
    m1, m2 = 2 + 0.1 * np.sin(t), 5 + 0.1 * np.sin(t)
    c12 = np.cos(q)
    mid, rad = (m1 + 2 * m2) / 2, np.sqrt(((m1 + m2 - m2) / 2) ** 2 + (m2 * c12) ** 2)
    exact = lambda v: pytest.approx(v, rel=FORMULA_RTOL, abs=0)  # measured 0 to 3.3e-16
    assert got["lambda_m"] == exact((mid - rad).min())
    assert got["lambda_M"] == exact((mid + rad).max())
    assert got["lambda_K"] == exact(102.0) and got["lambda_Jinv"] == exact(1 / 0.9)
    assert got["epsK"] == exact(0.02) and got["epsJ"] == exact(0.1 / 0.9)


# ---- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "override,key",
    [
        ("check.delta_mode=bogus", "check.delta_mode"),
        ("check.constants.a7=0", "check.constants.a7"),
        ("check.constants.rho=-1", "check.constants.rho"),
        ("check.tau_bar=[1.0]", "check.tau_bar"),
        ("check.tau_bar=[0.5,2.0]", "check.tau_bar[0]"),
        ("check.mode=fastest", "check.mode"),
        ("check.time_grid=256", "check.time_grid"),  # 20 pi window: sin 2t needs >= 1280 points
    ],
)
def test_bad_input_raises_fjtune_error(override, key):
    with pytest.raises(FjtuneError) as e:
        compose("single_link", override)
    assert e.value.key == key


def test_validate_rejects_nonpositive_gains(single_link):
    import dataclasses

    cfg, _ = single_link
    bad = dataclasses.replace(cfg, gains=dataclasses.replace(cfg.gains, k4=-60.0))
    with pytest.raises(FjtuneError, match="gains.k4"):
        validate(bad)


@pytest.mark.parametrize(
    "name,fn",
    [
        ("B23", lambda x1, x2, x3, x4: 1.2 * x2**2 * x3),  # F5: grows with k2
        ("B24", lambda x1, x2, x3, x4: jnp.where(x4 > 5.0, 1.0, 0.5)),  # piecewise: no derivative
        ("B12", lambda x1, x2, x3, x4: x3),  # A6: B12 = B12(x1, x2)
    ],
)
def test_b_functions_using_x3_or_x4_are_rejected(name, fn):
    ok = lambda x1, x2, x3, x4: x1 + x2
    fields = dict(B11=lambda x1, x2, x3, x4: 1.0, B12=ok, B21=lambda x1, x2, x3, x4: 0.0, B22=ok, B23=ok, B24=ok)
    check_h_bounds("good", HBounds(**fields))
    with pytest.raises(FjtuneError, match=name):
        check_h_bounds("bad", HBounds(**{**fields, name: fn}))


def test_cli_bad_delta_mode_exit_2_one_line_nothing_written(tmp_path):
    out = tmp_path / "x"
    p = run_cli("check", "+experiment=single_link", "check.delta_mode=bogus", f"hydra.run.dir={out}")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "check.delta_mode" in lines[0] and "printed" in lines[0]
    assert not out.exists()
