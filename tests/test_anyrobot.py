"""Theorem 3.1's checks and the Monte-Carlo box on robots beyond the paper's: a spec without the
A6 functions, a workspace narrower than the circle, and workspaces too large for a grid.

Independent sources: closed forms worked by hand (a one-joint inertia m l^2 with m = 1 + 0.1 sin t,
M = a + b cos q1 over |q1| <= 1) and dense grids of their own (the two-link inertia's
eigenvalues on 401 x 401 points) against fjtune's sampling plus local search.
"""

import math

import numpy as np
import pytest
import yaml

from fjtune.config import problem_from
from fjtune.config.compose import compose
from fjtune.errors import FjtuneError
from fjtune.model import workspace
from fjtune.model.spec import load_robot
from fjtune.sim.uncertainty import check_valid
from fjtune.study.theory_columns import theory_columns, with_theory
from fjtune.theory import NOT_EVALUABLE, theory_unavailable
from fjtune.theory.certificate import certificate, certificate_table
from fjtune.tune.evaluation import theorem_beside
from fjtune.verbs.check import validate


def spec(inertia="m*l**2", **extra):
    """A one-joint spec without h_bounds (m = 1 + 0.1 sin t, l = 0.5)."""
    return {
        "name": "bench",
        "source": "a test",
        "n": 1,
        "parameters": {
            "m": {"nominal": 1.0, "amp": 0.1, "freq": 1.0},
            "l": 0.5,
            "a": 1.0,
            "b": {"nominal": 0.9, "amp": 0.4, "freq": 1.0},
        },
        "joints": {"stiffness": ["50.0"], "motor_inertia": ["0.2"], "damping": ["0.1"]},
        "links": {"inertia": [[inertia]], "gravity": ["m*9.81*l*sin(q1)"]},
        **extra,
    }


def config(tmp_path, data, *overrides):
    path = tmp_path / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    (cfg,) = compose(["+experiment=single_link", f"plant.robot={path}", *overrides], verb="check")
    return cfg


def test_a_robot_without_h_bounds_gets_its_bounds_and_the_theorem_marked_not_evaluable(tmp_path):
    cfg = config(tmp_path, spec())
    validate(cfg)  # not refused: check records what it can
    robot = problem_from(cfg).robot
    assert theory_unavailable(robot) == NOT_EVALUABLE == "not evaluable: the spec gives no h_bounds"
    rep = certificate(cfg)
    assert rep["certified"] is None and rep["theorem31"] == NOT_EVALUABLE
    # M = m l^2, m in [0.9, 1.1] (the time grid holds sin t = +-1): by hand
    assert rep["bounds"]["lambda_m"] == pytest.approx(0.9 * 0.25, rel=1e-12)
    assert rep["bounds"]["lambda_M"] == pytest.approx(1.1 * 0.25, rel=1e-12)
    assert rep["bounds"]["lambda_Mdot"] == pytest.approx(0.1 * 0.25, rel=1e-12)
    methods = rep["bound_methods"]
    assert methods["q"]["method"] == "grid" and methods["estimated"] == []
    assert "lambda_m" in methods["proven"] and "B23" not in methods["proven"]
    assert methods["over_q"]["lambda_m"]["lipschitz_margin"] == pytest.approx(0.0, abs=1e-12)  # no q in M
    assert certificate_table(rep).splitlines()[-1] == f"Theorem 3.1: {NOT_EVALUABLE}"
    # the per-sample columns and tune's check mark it instead of failing
    cols = theory_columns(cfg, np.ones((3, 6)))
    assert all(np.isnan(v).all() and v.shape == (3,) for v in cols.values())
    rows = with_theory(cfg, np.ones((2, 6)), [{"p": 0}, {"p": 1}])
    assert rows == [{"p": p, "certified": None, "min_ratio": None, "mu": None} for p in (0, 1)]
    th = theorem_beside(cfg, {"initial": np.ones(6)})["initial"]
    assert th["certified"] is None and th["note"] == NOT_EVALUABLE


def test_the_box_check_uses_the_workspace_the_spec_declares(tmp_path):
    """M = 1 + b cos q1, b reaching 0.9 -+ 0.4 * 1.5 (amp_factor's largest) = 0.3 .. 1.5: 1 - 1.5 < 0 at
    q1 = pi on the circle; on |q1| <= 1 its least is 1 + 0.3 cos 1 (b = 0.3 at the range's edge)."""
    cfg = config(tmp_path, spec("a + b*cos(q1)"))
    problem = problem_from(cfg)
    with pytest.raises(FjtuneError, match="M has eigenvalue -0.5"):
        check_valid(problem.robot, problem.params, cfg.montecarlo)
    cfg = config(tmp_path, spec("a + b*cos(q1)", workspace=[[-1.0, 1.0]]))
    problem = problem_from(cfg)
    checked = check_valid(problem.robot, problem.params, cfg.montecarlo)
    assert checked["q"]["method"] == "grid" and checked["q"]["workspace"] == [[-1.0, 1.0]]
    assert checked["min_eig_M"] == pytest.approx(1.0 + 0.3 * math.cos(1.0), rel=1e-12)


def _eig_two_link(robot, q):
    M = np.asarray(robot.plant.inertia(q.T, np.asarray(robot.theta0)[:, None]))
    return np.linalg.eigvalsh(np.moveaxis(M, -1, 0))


def test_sampling_plus_local_search_finds_the_two_link_extremes_of_a_dense_grid():
    robot = load_robot("two_link")
    ranges = np.array([[-1.0, 2.0], [-2.5, 0.5]])  # a box whose extremes are not at its centre
    dense = workspace.grid(ranges, 401)
    eig = _eig_two_link(robot, dense)
    where = workspace.q_points(ranges, 2, 17, limit=0, samples=64)
    assert where.method == "sampled" and len(where.points) == 65
    theta = np.asarray(robot.theta0)

    def lam(q, sign):
        import jax.numpy as jnp

        w = jnp.linalg.eigvalsh(robot.plant.inertia(q, jnp.asarray(theta)))
        return jnp.where(sign > 0, w[0], -w[-1])

    for sign, truth in ((1.0, eig[:, 0].min()), (-1.0, eig[:, 1].max())):
        vals = sign * np.array([float(lam(q, sign)) for q in where.points])
        starts = where.points[np.argsort(vals)[: workspace.LOCAL_STARTS]]
        found = workspace.local_min(lam, starts, ranges, np.full(len(starts), sign))[1].min()
        assert abs(sign * found - truth) < 1e-6 * abs(truth), (sign, found, truth)


def test_the_box_check_samples_large_workspaces(tmp_path, monkeypatch):
    monkeypatch.setattr(workspace, "GRID_LIMIT", 0)
    (cfg,) = compose(["+experiment=two_link"], verb="check")
    problem = problem_from(cfg)
    checked = check_valid(problem.robot, problem.params, cfg.montecarlo)
    assert checked["q"]["method"] == "sampled" and checked["q"]["local_search"]["starts"] == workspace.LOCAL_STARTS
    # the grid's value: the smallest eigenvalue over the box's corners and a 17 x 17 grid
    monkeypatch.setattr(workspace, "GRID_LIMIT", 20_000)
    grid = check_valid(problem.robot, problem.params, cfg.montecarlo)
    assert grid["q"]["method"] == "grid"
    assert checked["min_eig_M"] == pytest.approx(grid["min_eig_M"], rel=1e-6)
