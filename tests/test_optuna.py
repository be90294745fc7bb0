"""The gradient-free baseline: ``tune.mode=evaluate`` returns the tuner's own training objective,
and Optuna's TPE (``hydra/sweeper=fjtune_optuna``) minimises it as a multirun through the CLI;
bad input still fails before anything runs.

The configuration is test_tune.py's (two_link, 1 s, 4 training draws), so that the programs
compiled there serve here too.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

import fjtune
from fjtune.cli import main
from fjtune.config.compose import sweeper
from fjtune.sim.params import GAIN_NAMES
from fjtune.tune import TrainingObjective, tune
from fjtune.tune.from_config import training_and_heldout, training_settings, tuning_from
from fjtune.verbs import tune as tune_verb

TRAIN = 4
SHORT = ["+experiment=two_link", "sim.t_end=1", "sim.progress=false", f"tune.train_seeds={TRAIN}"]
OPTUNA = ["hydra/sweeper=fjtune_optuna", "tune.mode=evaluate"]
# conf/experiment/two_link.yaml's gains and TuneConfig's default box factors, written out here
# as the independent statement of the tuner's box
TWO_LINK = np.array([2.0, 10.0, 20.0, 30.0, 40.0, 60.0])
LOWER, UPPER = 0.1 * TWO_LINK, 10.0 * TWO_LINK


def _at(gains) -> list[str]:
    return [f"tune.at.{g}={float(v)!r}" for g, v in zip(GAIN_NAMES, gains)]


def _evaluate(tmp_path: Path, name: str, *overrides: str) -> dict:
    """evaluate.json of one in-process ``tune tune.mode=evaluate`` run."""
    out = tmp_path / name
    main(["tune", *SHORT, "tune.mode=evaluate", *overrides, f"hydra.run.dir={out}"])
    return json.loads((out / "evaluate.json").read_text())


@pytest.fixture(autouse=True)
def _own_argv(monkeypatch):
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the CLI hands its own argv to Hydra


@pytest.fixture(scope="module")
def tuned():
    """Two Adam steps of the tuner on the verb's training draws, horizon and step control."""
    cfg = fjtune.config.load_config("two_link", *SHORT[1:], "tune.steps=2")
    p = fjtune.config.problem_from(cfg)
    train, _ = training_and_heldout(cfg, p.params)
    tuning = tuning_from(cfg.tune, np.asarray(train.gains[0], float))
    res = tune(p.robot, train, tuning, settings=training_settings(cfg), controller=p.controller, step=p.step)
    return cfg, p, train, res


def test_evaluate_mode_returns_the_tuners_training_objective(tuned, tmp_path):
    _, p, _, res = tuned
    assert len(res.history) == 2
    start = _evaluate(tmp_path, "start")  # tune.at unset: the start's gains
    np.testing.assert_allclose(start["value"], 1.5, rtol=1e-12)  # normalised at the start: 1 + torque_weight
    moved = res.gains_at(1)
    assert not np.allclose(moved, res.start)
    step1 = _evaluate(tmp_path, "step1", *_at(moved))
    # the tuner's cost of its second iterate (from the sensitivity run's primal), not recomputed here
    np.testing.assert_allclose(step1["value"], res.history[1].cost, rtol=1e-9)
    assert step1["feasible"] and step1["value"] == step1["cost"]
    np.testing.assert_allclose(list(step1["gains"].values()), moved, rtol=1e-15)


def test_a_missed_hard_goal_is_the_cost_plus_the_penalty(tmp_path):
    limit = 1.0  # Nm: far below any design's peak torque
    rec = _evaluate(tmp_path, "goal", f"tune.peak_torque_max={limit}")
    assert not rec["feasible"]
    g = rec["peak_torque"] / ((1 - rec["goals"]["margin"]) * limit) - 1  # the worst training peak over the limit
    np.testing.assert_allclose(rec["g_peak_torque_max"], g, rtol=1e-9)
    np.testing.assert_allclose(rec["value"], rec["cost"] + 100.0 * (1 + g), rtol=1e-12)


def test_the_sweeper_config_is_the_tuners_box_and_budget():
    tune_verb.register()
    node = sweeper([*SHORT, *OPTUNA, "tune.steps=7", "tune.freeze=[k1,k3]"], verb="tune")
    assert node["n_trials"] == 7 * (1 + 4)  # each tuner evaluation carries 1 + m tangent directions
    assert node["sampler"]["_target_"] == "optuna.samplers.TPESampler" and node["sampler"]["seed"] == 0
    params = node["params"]
    assert params["tune.at.k1"] == params["tune.at.k3"] == "null"  # frozen: the start
    for i, g in enumerate(GAIN_NAMES):
        if g not in ("k1", "k3"):
            assert params[f"tune.at.{g}"] == f"tag(log, interval({float(LOWER[i])!r}, {float(UPPER[i])!r}))"


def _trials(sweep: Path) -> list[dict]:
    jobs = sorted((d for d in sweep.iterdir() if d.name.isdigit()), key=lambda d: int(d.name))
    return [json.loads((d / "evaluate.json").read_text()) for d in jobs]


def test_optuna_multirun_minimises_what_evaluate_returns(tuned, tmp_path):
    cfg, p, train, _ = tuned
    runs = {}
    for name in ("a", "b"):  # twice with the same seed: the seeded TPE proposes the same trials
        main(["tune", "-m", *SHORT, *OPTUNA, "hydra.sweeper.n_trials=3", f"hydra.sweep.dir={tmp_path / name}"])
        runs[name] = _trials(tmp_path / name)
    trials = runs["a"]
    assert len(trials) == 3
    assert [t["gains"] for t in runs["b"]] == [t["gains"] for t in trials]
    gains = np.array([[t["gains"][g] for g in GAIN_NAMES] for t in trials])
    assert np.all(gains >= LOWER) and np.all(gains <= UPPER)
    assert len({tuple(g) for g in gains}) == 3
    values = np.array([t["value"] for t in trials])
    assert np.all(np.isfinite(values))

    best = OmegaConf.load(tmp_path / "a" / "optimization_results.yaml")
    assert best.best_value == values.min()  # what each job returned is what Optuna recorded
    best_gains = [best.best_params[f"tune.at.{g}"] for g in GAIN_NAMES]
    np.testing.assert_array_equal(best_gains, gains[np.argmin(values)])
    again = _evaluate(tmp_path, "best", *_at(best_gains))
    assert again["value"] == best.best_value
    # a fresh objective (its own start run, nothing shared with the verb's) agrees
    tuning = tuning_from(cfg.tune, np.asarray(train.gains[0], float))
    fresh = TrainingObjective(
        p.robot, train, tuning, settings=training_settings(cfg), controller=p.controller, step=p.step
    )
    np.testing.assert_allclose([fresh(g)["value"] for g in gains], values, rtol=1e-12)


BAD = {
    "not evaluate": (["hydra/sweeper=fjtune_optuna"], "tune.mode="),
    "outside the box": ([*OPTUNA, "tune.at.k1=tag(log,interval(0.01,1))"], "tune.at.k1=0.01"),
    "empty interval": ([*OPTUNA, "tune.at.k2=interval(5,1)"], "tune.at.k2="),
    "no trials": ([*OPTUNA, "hydra.sweeper.n_trials=0"], "hydra.sweeper.n_trials=0"),
    "unknown key": ([*OPTUNA, "tune.at.k9=interval(1,2)"], "tune.at.k9="),
    "frozen searched": ([*OPTUNA, "tune.freeze=[k1]", "tune.at.k1=interval(1,3)"], "tune.at.k1="),
    "bad base": ([*OPTUNA, "tune.train_seeds=0"], "tune.train_seeds=0"),
    "bad box": ([*OPTUNA, "tune.lower_factor=2"], "tune.lower_factor="),
    "not a verb's value": (["hydra/sweeper=fjtune_optuna"], "hydra.sweeper="),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_optuna_bad_input_exits_2_with_one_line(case, tmp_path, capsys):
    overrides, starts = BAD[case]
    verb = "simulate" if case == "not a verb's value" else "tune"
    sweep = tmp_path / "study"
    with pytest.raises(SystemExit) as e:
        main([verb, "-m", "+experiment=two_link", *overrides, f"hydra.sweep.dir={sweep}"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"fjtune: error: {starts}")
    assert not sweep.exists()


@pytest.mark.parametrize(
    "overrides, starts",
    [
        (["tune.at.k1=3"], "tune.at.k1=3"),  # tune.at without tune.mode=evaluate
        (["tune.mode=evaluate", "tune.at.k4=-1"], "tune.at.k4=-1"),
        (["tune.mode=evaluate", "tune.at.k4=4000"], "tune.at.k4=4000"),
        (["tune.mode=probe"], "tune.mode="),
    ],
)
def test_evaluate_bad_input_exits_2_with_one_line(overrides, starts, tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        main(["tune", "+experiment=two_link", *overrides, f"hydra.run.dir={out}"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"fjtune: error: {starts}")
    assert not out.exists()


def test_optuna_bad_input_in_a_fresh_process(tmp_path):
    sweep = tmp_path / "study"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "fjtune",
            "tune",
            "-m",
            "+experiment=two_link",
            *OPTUNA,
            "tune.at.k3=tag(log,interval(10,1000))",
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and "tune.at.k3=1000" in p.stderr
    assert not sweep.exists()
