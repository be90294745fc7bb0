"""A start that is not unique: a velocity at 0 on a switching surface that repels (the paper's
sgn terms push along the motion) can leave it either way. The engine flags such members
(``ambiguous_start``); the check here is what the flag claims, seen in the trajectories: two
starts a hair (1e-9 rad/s) either side of 0 end far apart for a flagged member, and
together (to the hair's order) for one that is not."""

from __future__ import annotations

import numpy as np
import pytest

import fjtune


def _q1(problem, eps: float):
    params = problem.batch(1)
    x0 = np.asarray(params.x0).copy()
    n = problem.robot.n
    x0[:, n : 2 * n] = eps  # every link velocity
    res = fjtune.simulate(problem, params.replace(x0=x0), trajectories=True)
    return res.trajectories["q1"][0], res.metrics


@pytest.mark.parametrize("draw, flagged", [(27, True), (0, False)])
def test_a_flagged_start_leaves_two_ways(draw, flagged):
    problem = fjtune.load("two_link", f"montecarlo.draw={draw}", "sim.t_end=1")
    assert np.all(np.asarray(problem.params.x0)[2:] == 0)  # at rest: the switching surfaces hold the start
    res = fjtune.simulate(problem)
    assert bool(res.metrics.ambiguous_start[0]) is flagged
    up, m_up = _q1(problem, 1e-9)
    down, m_down = _q1(problem, -1e-9)
    apart = np.abs(up - down).max()
    assert not m_up.ambiguous_start[0] and not m_down.ambiguous_start[0]  # moving: nothing to choose
    if flagged:
        assert apart > 1e-4  # two solutions, 2.5e-3 rad apart in q1 at most
    else:
        assert apart < 1e-7  # one solution: the hair's effect only


def test_the_count_is_in_the_summary():
    problem = fjtune.load("two_link", "montecarlo.draw=27", "sim.t_end=1")
    res = fjtune.simulate(problem)
    assert fjtune.summarize(res.metrics)["ambiguous_start"] == 1
