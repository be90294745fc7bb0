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
from fjtune.tune.from_config import theorem_beside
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


@pytest.mark.parametrize("n", [3, 4, 7])
def test_jacobi_eigenvalues_match_lapack_on_random_diagonal_and_repeated_matrices(n):
    """The bounds' LAPACK-free eigenvalues (n >= 3) against numpy's eigvalsh."""
    import jax

    from fjtune.theory.bounds import jacobi_eigvalsh, sym_eig_range

    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    cases = [A + A.T, np.diag(rng.normal(size=n)), 2.0 * np.eye(n), Q @ np.diag([1.0] * (n - 1) + [5.0]) @ Q.T]
    cases += [1e6 * (A @ A.T) + np.eye(n)]  # SPD and badly conditioned, like M of a long arm
    eig = jax.jit(jacobi_eigvalsh)
    for S in cases:
        ref = np.linalg.eigvalsh(S)
        got = np.sort(np.asarray(eig(S)))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
        lo, hi = jax.jit(sym_eig_range)(S)
        np.testing.assert_allclose([lo, hi], ref[[0, -1]], rtol=0, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("horizon", [None, 5.0])
def test_sups_over_q_on_every_kth_time_point_bound_the_full_grid_within_their_time_margin(monkeypatch, horizon):
    """The two-link arm's sups over q taken on every 8th time point (LINK_EVALUATIONS lowered)
    against the same sups on every point: never above the full grid's largest (they are values
    of it), and at each point at most the stated time margin below (lambda_m's inf: above); over
    a period the grid wraps, over a horizon of 5 s the last point is taken as well."""
    from fjtune.theory import bounds as tb

    pr = problem_from(compose(["+experiment=two_link"], verb="check")[0])
    args = (pr.robot, pr.params, np.asarray(pr.params.plant.tau))
    kw = dict(time_points=512, q_points=9, horizon=horizon)
    full = tb.compute_bounds(*args, **kw)
    monkeypatch.setattr(tb, "LINK_EVALUATIONS", 512 * 9**2 // 8)
    coarse = tb.compute_bounds(*args, **kw)
    assert full.link_stride == 1 and coarse.link_stride == 8
    assert np.all(np.asarray(full.t_margin) == 0)
    for name, i in (("lam_M", 1), ("dM", 3), ("gam", 4), ("dgam", 5), ("dG", 6)):
        f, c, m = np.asarray(getattr(full, name)), np.asarray(getattr(coarse, name)), float(coarse.t_margin[i])
        assert c.max() <= f.max() + 1e-12 and 0 < m, name
        assert np.all(f <= c + m + 1e-12), name
        assert np.abs(c - f).max() > 0, name  # the stride is felt: a wrong envelope would show
    lam_m_full, lam_m = float(full.plant["lambda_m"]), float(coarse.plant["lambda_m"])
    assert lam_m_full - float(coarse.t_margin[0]) - 1e-12 <= lam_m and lam_m >= lam_m_full - 1e-12
    methods = tb.bound_methods(pr.robot, coarse, 9)
    assert methods["over_time"]["link_time_points"] == (64 if horizon is None else 65)
    assert "every 8th point" in methods["note"]


def test_check_on_the_three_link_arm_finishes_with_its_bounds_and_no_theorem(tmp_path):
    """n = 3 once hung in XLA:CPU's batched eigvalsh: check now answers, at a small grid."""
    import json
    import subprocess
    import sys

    cmd = ["check", "+experiment=planar_3link", "check.q_grid=5", "check.time_grid=256", f"hydra.run.dir={tmp_path}"]
    run = subprocess.run([sys.executable, "-m", "fjtune", *cmd], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    rep = json.loads((tmp_path / "check.json").read_text())
    assert rep["theorem31"] == NOT_EVALUABLE
    # M[0, 0] of the stretched-out arm, by hand: sum of m_i (l_i^2 / 12 + d_i^2), d_i the distance
    # of rod i's centre from joint 1, masses at their least (nominal - amp); lambda_M is at least it
    d, L = np.array([0.5, 1.5, 2.4]), np.array([1.0, 1.0, 0.8])
    m = np.array([6.0, 4.0, 3.0]) - 0.1
    assert rep["bounds"]["lambda_M"] >= float(np.sum(m * (L**2 / 12 + d**2))) - 1e-9
