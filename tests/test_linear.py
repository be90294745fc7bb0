"""The closed loop linearised at its start (fjtune.theory.linear) against a second derivation:
the single-link loop's equations written out again here in numpy, differentiated by central
differences, their eigenvalues compared."""

from __future__ import annotations

import numpy as np
import pytest

import fjtune
from fjtune.config.schema import TuneConfig
from fjtune.theory.linear import linearise
from fjtune.tune.from_config import space_from
from fjtune.tune.stabilise import stabilise


def _single_link_rhs(problem):
    """dy/dt of the single-link observer loop at t = 0 (delayed forces and switching signals
    held at zero and +1), written from the paper's equations (1), (2), (12)-(27), not the engine."""
    p = problem.params
    th = np.asarray(p.plant.theta0) + np.asarray(p.plant.scales)[0] * np.asarray(p.plant.pert_amp) * np.sin(
        np.asarray(p.plant.pert_phase)
    )
    M, mgl, K, J, B = th
    M0, _, K0, J0, B0 = np.asarray(p.plant.theta0)
    c = np.asarray(p.plant.dist_coef) * float(p.plant.scales[2])
    k1, k2, k01, k3, k4, k02 = np.asarray(p.gains)
    # the reference qr = sin t at t = 0 and the nominal feedforward F0 = M0 qr'' + mgl0 sin qr + K0 qr
    qr, qr_d, qr_dd, qr_3, qr_4 = 0.0, 1.0, 0.0, -1.0, 0.0
    mgl0 = float(np.asarray(p.plant.theta0)[1])
    F0 = M0 * qr_dd + mgl0 * np.sin(qr) + K0 * qr
    F0_d = M0 * qr_3 + mgl0 * np.cos(qr) * qr_d + K0 * qr_d
    F0_dd = M0 * qr_4 + mgl0 * (np.cos(qr) * qr_dd - np.sin(qr) * qr_d**2) + K0 * qr_dd

    def f(y):
        q1, v1, q2, v2, e1, e2 = y
        xb1 = q1 - qr
        xh2 = e1 + k01 * xb1
        xb3 = q2 - (F0 - k2 * xh2) / K0
        xh4 = e2 + k02 * q2
        ff = F0_dd / K0 - k4 * (xh4 - (F0_d / K0 - k3 * xb3))
        u = B0 * xh4 - K0 * (q1 - q2) + J0 * ff
        d1 = c[0] * v1 + c[1] + c[2] * 2.0  # sgn(q1') = +1, 1 + sgn(sin 2t) = 2
        d2 = c[3] * v1 + c[4] * v2 + c[5] + c[6]
        a1 = (-mgl * np.sin(q1) + K * (q2 - q1) + d1) / M
        a2 = (u + d2 - B * v2 - K * (q2 - q1)) / J
        return np.array([v1, a1, v2, a2, (k1 * k01 - k01**2) * xb1 - k01 * e1, -k02 * (e2 + k02 * q2) + ff])

    return f


def _second_spectrum(problem):
    """The single-link loop's eigenvalues at its start by the numpy derivation above."""
    p = problem.params
    q1, v1, q2, v2 = np.asarray(p.x0)
    k01, k02 = float(p.gains[2]), float(p.gains[5])
    # eta from the controller's initialisation (qr(0) = 0)
    y0 = np.array([q1, v1, q2, v2, -k01 * q1 + float(p.eta0[0]), -k02 * q2 + float(p.eta0[1])])
    f = _single_link_rhs(problem)
    h = 1e-6
    jac = np.stack([(f(y0 + h * e) - f(y0 - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    return np.sort_complex(np.linalg.eigvals(jac))


def test_single_link_spectrum_matches_a_second_derivation():
    problem = fjtune.load("single_link")  # perturbed theta(0), disturbances on
    lin = linearise(problem.robot, problem.batch(1), settings=problem.settings)
    want = _second_spectrum(problem)
    got = np.sort_complex(lin.eigenvalues[0])
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert lin.abscissa[0] == pytest.approx(want.real.max(), rel=1e-6)
    assert lin.abscissa[0] < 0  # the paper's design stabilises its own example
    names = [name for name, _ in lin.dominant[0]]
    assert set(names) <= set(lin.names) and len(names) == 4


def test_weak_gains_leave_the_loop_unstable():
    """A motor loop with almost no gain cannot hold an unstable equilibrium: hung upright
    (mgl < 0, an inverted pendulum) the linearisation must show a positive real eigenvalue."""
    problem = fjtune.load("single_link_nominal", "gains.scale=0.01")
    params = problem.batch(1)
    theta0 = np.asarray(params.plant.theta0).copy()
    theta0[:, 1] = -theta0[:, 1]
    lin = linearise(problem.robot, params.replace(plant=params.plant.replace(theta0=theta0)), settings=problem.settings)
    assert lin.abscissa[0] > 0


def test_first_stage_finds_stabilising_gains_from_an_unstable_start():
    """The paper's single-link gains scaled by 0.3 leave its loop unstable at the start; the
    first stage must find gains in the tuner's box whose spectrum, by the second derivation,
    lies left of the target, the same gains for the same seed."""
    problem = fjtune.load("single_link", "gains.scale=0.3")
    assert _second_spectrum(problem).real.max() > 0
    space = space_from(TuneConfig(), np.asarray(problem.params.gains, float))
    found = stabilise(problem.robot, problem.params, space, settings=problem.settings, target=-0.1, budget=2049)
    assert found.start_abscissa > 0 and found.reached and found.abscissa <= -0.1
    assert np.all(found.gains >= space.lower) and np.all(found.gains <= space.upper)
    tuned = fjtune.load("single_link", *(f"gains.{g}={float(v)!r}" for g, v in zip(fjtune.GAIN_NAMES, found.gains)))
    assert _second_spectrum(tuned).real.max() == pytest.approx(found.abscissa, rel=1e-6)
    again = stabilise(problem.robot, problem.params, space, settings=problem.settings, target=-0.1, budget=2049)
    assert np.array_equal(again.gains, found.gains)
