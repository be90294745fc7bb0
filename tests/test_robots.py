"""The robots shipped beyond the paper's, checked before anything is claimed about them.

planar_3link ships as a serial chain (its M and G derived by the chain's kinematics and
Newton-Euler, both checked against Pinocchio in test_chain.py); the same arm written as the
expressions SymPy expanded from the rods' energies (tests/data/planar_3link_expressions.yaml),
an independent derivation, must give the same matrices. The gains recorded in
the new robots' experiments are tune's first stage's: they must stabilise the loop at its start
where the paper's gains do not.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import fjtune
from fjtune.theory.linear import linearise

from helpers import REPO


def test_planar_3link_expressions_equal_its_chain():
    expr, chain = (
        fjtune.load_robot(str(REPO / "tests/data/planar_3link_expressions.yaml")),
        fjtune.load_robot("planar_3link"),
    )
    assert expr.plant.param_names == chain.plant.param_names
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (3, 64))
    # nominal masses and lengths moved by up to 20 % (theta is data: any member's)
    theta = np.asarray(expr.theta0)[:, None] * rng.uniform(0.8, 1.2, (len(expr.theta0), 64))
    with jax.enable_x64(True):
        for f in ("inertia", "gravity"):
            a = np.asarray(getattr(expr.plant, f)(q, theta))
            b = np.asarray(getattr(chain.plant, f)(q, theta))
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max(), err_msg=f)


@pytest.mark.parametrize(
    "experiment, paper_gains",
    [
        ("planar_3link", [2.0, 10.0, 20.0, 30.0, 40.0, 60.0]),
        ("quanser_flexible_joint", [2.0, 10.0, 20.0, 40.0, 60.0, 80.0]),
    ],
)
def test_the_recorded_gains_stabilise_what_the_papers_do_not(experiment, paper_gains):
    problem = fjtune.load(experiment)
    params = problem.batch(2)
    params = params.replace(gains=np.stack([np.asarray(paper_gains), np.asarray(problem.params.gains)]))
    lin = linearise(problem.robot, params, settings=problem.settings)
    assert lin.abscissa[0] > 0 > lin.abscissa[1]
