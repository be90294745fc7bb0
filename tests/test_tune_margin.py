"""The tuner's delay-margin goal (``tune.delay_margin_min``): refused input, its held-out check
against an independent simulation of the same draws at the scaled delays, and a goal the design
cannot keep.

The known plant is test_margin.py's: Example 4.1 regulated to q = 0 with the delayed terms
scaled by 150, near the origin a linear delay system whose loop loses stability as the delays
grow. Here tau1 is drawn from [0.002, 0.008] s (seed 3): over 2 s runs every held-out draw stays
bounded with both delays x 4, some fail at x 7 and every one at x 20. Level 0.5 at confidence
0.95 lets 5 held-out draws decide "below" when none fails.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

import fjtune
from fjtune.cli import main
from fjtune.config import load_config, problem_from, step_control_from
from fjtune.sim.montecarlo import draw
from fjtune.sim.params import GAIN_NAMES, with_gains
from fjtune.sim.status import Status

from helpers import assert_refused

HELDOUT = 5
PLANT = (
    "reference.amplitude=[0]",
    "init.q1=[1e-6]",
    "uncertainty.delayed_term_scale=150",
    "plant.tau1=0.005",
    "plant.tau2=0.005",
    "montecarlo.tau1=[0.002,0.008]",
    "montecarlo.init_offset=0",
    "sim.t_end=2",
    "sim.divergence_threshold=1e-3",
    "sim.progress=false",
    "seed=3",
)
TUNE = (
    "tune.steps=2",
    "tune.train_seeds=2",
    f"tune.heldout_seeds={HELDOUT}",
    "sweep.failure_level=0.5",
)
EXPERIMENT = "single_link_nominal"


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["tune.delay_margin_min=0"], "tune.delay_margin_min=0.0: must be a finite factor > 0"),
        (["tune.delay_margin_min=-2"], "must be a finite factor > 0"),
        (["plant.tau1=0", "plant.tau2=0", "tune.delay_margin_min=2"], "both are 0 in this experiment"),
        (["tune.delay_margin_min=300"], "not shorter than the run"),
        (["tune.heldout_seeds=4", "tune.delay_margin_min=2"], "tune.heldout_seeds=4: cannot decide"),
    ],
)
def test_bad_delay_margin_exits_2_with_one_line_and_writes_nothing(overrides, expected, tmp_path, capsys):
    base = [o for o in PLANT if not o.startswith("montecarlo.tau1")] if "plant.tau1=0" in overrides else PLANT
    argv = ["tune", f"+experiment={EXPERIMENT}", *base, *TUNE, *overrides, f"hydra.run.dir={tmp_path / 'run'}"]
    assert_refused(argv, expected, tmp_path, capsys)


def _tune(tmp_path, monkeypatch, factor: float) -> dict:
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the CLI hands its own argv to Hydra
    out = tmp_path / "run"
    main(
        ["tune", f"+experiment={EXPERIMENT}", *PLANT, *TUNE, f"tune.delay_margin_min={factor}", f"hydra.run.dir={out}"]
    )
    return json.loads((out / "tune.json").read_text())


def _independent_counts(gains: dict, factor: float) -> dict:
    """The held-out draws' verdicts at ``gains`` with both delays times ``factor``, by
    fjtune.simulate with the delays and the buffer set here (none of the tuner's code)."""
    c = load_config(EXPERIMENT, *PLANT, *TUNE)
    p = problem_from(c)
    held = draw(p.params, c.montecarlo, c.seed, np.arange(c.tune.heldout_start, c.tune.heldout_start + HELDOUT))
    held = held.replace(plant=held.plant.replace(tau=np.asarray(held.plant.tau) * factor))
    settings = dataclasses.replace(p.settings, tau_max=float(np.max(held.plant.tau)))
    res = fjtune.simulate(
        p.robot,
        with_gains(held, np.array([gains[g] for g in GAIN_NAMES])),
        controller=p.controller,
        settings=settings,
        step=step_control_from(c, verify_default=True),
    )
    st = np.asarray(res.metrics.status)
    return {
        "ok": int(Status.is_ok(st).sum()),
        "failed": int(Status.is_failure(st).sum()),
        "unresolved": int((st == Status.UNRESOLVED).sum()),
    }


def test_held_out_check_counts_equal_an_independent_run_and_a_failing_design_is_not_chosen(tmp_path, monkeypatch):
    factor = 7.0
    data = _tune(tmp_path, monkeypatch, factor)
    d = data["delay_margin"]
    assert data["goals"]["delay_margin_min"] == factor and d["goal"] == d["factor"] == factor
    designs = {"initial": data["initial"], **data["candidates"]}
    assert len(designs) >= 2  # the start and at least one training-feasible candidate
    for label, rec in designs.items():
        mine = rec["heldout"]["delay_margin"]
        assert mine["factor"] == factor and mine["draws"] == HELDOUT
        assert {k: mine[k] for k in ("ok", "failed", "unresolved")} == _independent_counts(rec["gains"], factor), label
        # level 0.5 with 5 draws: "below" only when none fails or stays unresolved
        assert mine["met"] == (mine["ok"] == HELDOUT) == (mine["decision"] == "below")
        if label != "initial":
            assert rec["goals_met"]["delay_margin_min"] == mine["met"]
    assert d["initial"]["failed"] > 0  # the scaling is seen: every draw is bounded at the own delays
    assert data["initial"]["heldout"]["failure_rate"] == 0
    tuned = data["tuned"]
    assert (tuned is None) or tuned["heldout"]["delay_margin"]["met"]
    assert d["met"] == (tuned is not None)


@pytest.mark.parametrize("factor, met", [(4.0, True), (20.0, False)])
def test_a_goal_past_the_designs_margin_is_reported_as_not_met(factor, met, tmp_path, monkeypatch, capsys):
    data = _tune(tmp_path, monkeypatch, factor)
    d = data["delay_margin"]
    err = [line for line in capsys.readouterr().err.splitlines() if "tune.delay_margin_min=" in line]
    assert d["met"] is met
    if met:
        assert data["tuned"] is not None and d["tuned"]["ok"] == HELDOUT and err == []
    else:
        assert data["tuned"] is None and d["tuned"] is None and d["initial"]["failed"] == HELDOUT
        assert len(err) == 1 and err[0].startswith("fjtune: warning:") and "try a smaller factor" in err[0]
        assert d["note"] in err[0]


def test_constraints_judge_the_torque_on_the_own_delays_and_the_margin_on_the_scaled_half():
    """Under a delay margin the batch is the B draws, then the same B at the scaled delays: the
    peak-torque goal is the first half's worst, the margin's g the second half's failing share,
    and the delay margin's g (0 on every feasible iterate) is left out of the fallbacks' slack."""
    from types import SimpleNamespace

    from fjtune.tune import TuneResult, TuneStep
    from fjtune.tune.goals import Goals, constraints

    B, m = 4, 2
    peak = np.array([10.0, 20.0, 30.0, 40.0, 500.0, 600.0, 700.0, 800.0])
    s = SimpleNamespace(
        ok=np.array([True] * B + [True, False, True, False]),
        smooth_peak=peak,
        peak_torque=peak,
        rms_torque=peak / 2,
        d_smooth_peak=np.ones((2 * B, m)),
        d_rms_torque=np.ones((2 * B, m)),
    )
    goals = Goals(peak_torque_max=50.0, delay_margin_min=3.0, margin=0.0)
    g, dg = constraints(goals, s, 0.0, nominal=B)
    assert g["peak_torque_max"] == pytest.approx(40.0 / 50.0 - 1.0)
    assert g["delay_margin_min"] == 0.5 and not np.any(dg["delay_margin_min"])
    costs_and_g = ((1.0, -0.001), (2.0, -0.002), (3.0, -0.001), (4.0, -0.2))
    history = tuple(
        TuneStep(c, {"peak_torque_max": v, "delay_margin_min": 0.0}, 0, True, 40.0, 1e-3, 0, 0) for c, v in costs_and_g
    )
    res = TuneResult(None, None, None, None, None, goals, history, candidates=(0, 1, 2, 3))
    # two cheapest, the cheapest 1 % inside the torque limit, the rest; the margin's g in the
    # slack would make every slack 0: no rung, [0, 1, 2, 3]
    assert res.held_out_order(4) == [0, 1, 3, 2]
