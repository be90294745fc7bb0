"""``python -m fjtune tune``: tune the gains on Monte-Carlo training draws, judge them on held-out ones.

Writes ``tune.json`` (the start's and the tuned gains with their held-out measures side by
side, the descent's history), ``history.npz`` and the figures ``tune_cost.png`` (cost against
iteration) and ``tune_closed_loops.png`` (tracking error and torque of both closed loops on
the unperturbed plant). The loop is :func:`fjtune.tune.tune`; the batches and the held-out
evaluation are :mod:`fjtune.tune.evaluation`'s.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from ..config import Config, delay_bounds, gains_of, problem_from, step_control_from
from ..config import validate as validate_config
from ..config.schema import PointConfig
from ..errors import FjtuneError
from ..io import save_figure, write_json, write_npz, write_text
from ..report.tune_figures import closed_loops, cost_history, trade_off_front
from ..sim.params import GAIN_NAMES
from ..study.confidence import failure_upper_bound
from ..study.margin import draws_to_decide
from ..study.statements import counts_decision
from ..study.tables import csv_text
from ..tune import TrainingObjective, TuneStep, gains_text, tune
from ..tune.adversary import summary as adversary_summary
from ..tune.baseline import random_search
from ..tune.evaluation import (
    HELDOUT_KEYS,
    WORST_KEYS,
    delay_runs,
    goals_met,
    heldout_runs,
    shortfall,
)
from ..tune.from_config import (
    adversary_from,
    check_adversary,
    space_from,
    theorem_beside,
    training_and_heldout,
    training_settings,
    tuning_from,
    worst_cases,
)
from ..tune.stabilise import abscissae, stabilise

MODES = ("tune", "evaluate")


def validate(c: Config) -> None:
    """Every tune.* value checked before anything is written; FjtuneError on the first bad one."""
    t = c.tune
    tuning_from(t, gains_of(c))  # the space, the objective, the goals, the optimiser
    for key, v in (("tune.train_seeds", t.train_seeds), ("tune.heldout_seeds", t.heldout_seeds)):
        if v < 1:
            raise FjtuneError(key, v, "must be >= 1")
    if t.heldout_start < t.train_seeds:
        raise FjtuneError(
            "tune.heldout_start",
            t.heldout_start,
            f"held-out ids {t.heldout_start}..{t.heldout_start + t.heldout_seeds - 1} overlap "
            f"the training ids 0..{t.train_seeds - 1}: must be >= tune.train_seeds={t.train_seeds}",
        )
    if t.t_end is not None:
        if not (math.isfinite(t.t_end) and t.t_end > 0):
            raise FjtuneError("tune.t_end", t.t_end, "must be a finite number > 0 (or null)")
        if c.sim.settle is not None and not c.sim.settle < t.t_end:
            raise FjtuneError("tune.t_end", t.t_end, f"must be > sim.settle={c.sim.settle}")
        training_settings(c).n_steps  # raises unless a multiple of sim.dt  # noqa: B018
    if c.montecarlo.draw is not None:
        raise FjtuneError(
            "montecarlo.draw",
            c.montecarlo.draw,
            "replays one draw with the simulate verb; tuning draws tune.train_seeds and tune.heldout_seeds of its own",
        )
    if t.front and t.front < 2:
        raise FjtuneError("tune.front", t.front, "must be 0 (no front) or >= 2 points")
    if t.front and not (0 < t.front_min < t.front_max):
        raise FjtuneError("tune.front_min", t.front_min, f"must be > 0 and < tune.front_max={t.front_max}")
    if not (math.isfinite(t.stabilize_target) and t.stabilize_target < 0):
        raise FjtuneError("tune.stabilize_target", t.stabilize_target, "must be a finite number < 0 [1/s]")
    if t.stabilize_budget < STABILIZE_POPULATION + 1:
        raise FjtuneError(
            "tune.stabilize_budget",
            t.stabilize_budget,
            f"must be >= {STABILIZE_POPULATION + 1} (one round of {STABILIZE_POPULATION} and the start)",
        )
    if t.heldout_candidates < 1:
        raise FjtuneError("tune.heldout_candidates", t.heldout_candidates, "must be >= 1")
    if t.delay_margin_min is not None:
        validate_delay_margin(c)
    if t.adversary:
        check_adversary(c, problem_from(c))
    if t.mode not in MODES:
        raise FjtuneError("tune.mode", t.mode, f"must be one of {', '.join(MODES)}")
    given = {g: v for g, v in dataclasses.asdict(t.at).items() if v is not None}
    if t.mode == "evaluate":
        if t.front:
            raise FjtuneError("tune.front", t.front, "must be 0 with tune.mode=evaluate (one point, no front)")
        space_from(t, gains_of(c)).point(given)
    elif given:
        raise FjtuneError(
            f"tune.at.{next(iter(given))}",
            next(iter(given.values())),
            "is read by tune.mode=evaluate only (the descent starts at tune.start)",
        )


def validate_delay_margin(c: Config) -> None:
    """``tune.delay_margin_min`` against the experiment: delays to scale, runs longer than the
    scaled delays, held-out draws that can decide the check, and no part that ignores it."""
    t, S = c.tune, c.tune.delay_margin_min
    assert S is not None  # called only where the goal is set
    longest = max(delay_bounds(c, drawn=True))
    if longest == 0:
        raise FjtuneError(
            "tune.delay_margin_min",
            S,
            "scales both delays, and both are 0 in this experiment (plant.tau1, plant.tau2, montecarlo.tau1/tau2): "
            "a factor on them changes nothing",
        )
    horizon = min(c.sim.t_end, training_settings(c).t_end)
    if S * longest >= horizon:  # the whole run would see the constant initial history
        raise FjtuneError(
            "tune.delay_margin_min",
            S,
            f"takes the longest delay to {S * longest:g} s, not shorter than the run ({horizon:g} s: sim.t_end, "
            "tune.t_end): a smaller factor or a longer run",
        )
    level, confidence = c.sweep.failure_level, c.sweep.confidence
    if failure_upper_bound(0, t.heldout_seeds, confidence) >= level:
        raise FjtuneError(
            "tune.heldout_seeds",
            t.heldout_seeds,
            f"cannot decide tune.delay_margin_min: with no failure, {draws_to_decide(level, confidence)} held-out "
            f"draws are needed to decide failure probability < sweep.failure_level={level:g} at "
            f"sweep.confidence={confidence:g}",
        )
    for key, on, why in (
        ("tune.adversary", t.adversary, "the worst case would replace a training member at the scaled delays"),
        ("tune.random_search", t.random_search and t.front, "the baseline trains at the draws' own delays only"),
    ):
        if on:
            raise FjtuneError(key, True, f"is not combined with tune.delay_margin_min: {why}")


def delay_check(cfg: Config, problem, held, labels: dict, factor: float, step) -> dict[str, dict]:
    """{label: the delay margin's held-out check}: the verdicts' counts with both delays times
    ``factor`` and whether the failure probability there is decided below sweep.failure_level at
    sweep.confidence, every unresolved draw counted as a failure (:func:`counts_decision`)."""
    counts = delay_runs(
        problem.robot,
        problem.controller,
        problem.settings,
        held,
        labels,
        factor,
        step=step,
        memory_budget_mb=cfg.sim.memory_budget_mb,
        progress=cfg.sim.progress,
    )
    level, confidence = cfg.sweep.failure_level, cfg.sweep.confidence
    return {
        label: {**n, **counts_decision(n["failed"], n["unresolved"], n["draws"], level, confidence)}
        for label, n in counts.items()
    }


def counts_text(d: dict) -> str:
    return f"{d['failed']} failed, {d['unresolved']} unresolved of {d['draws']} with both delays x {d['factor']:g}"


def delay_record(cfg: Config, res, heldout: dict, chosen: str | None) -> dict:
    """tune.json's ``delay_margin``: the goal, the start's and the tuned design's check, met or
    not, and (where no candidate keeps it) why and what to try, said in one warning line too."""
    S = res.goals.delay_margin_min
    check = {label: h["delay_margin"] for label, h in heldout.items()}
    rec: dict[str, Any] = {
        "goal": S,
        "factor": S,
        "failure_level": cfg.sweep.failure_level,
        "confidence": cfg.sweep.confidence,
        "initial": check["initial"],
        "tuned": check[chosen] if chosen else None,
        "met": bool(chosen and check[chosen]["met"]),
    }
    candidates = [label for label in check if label != "initial"]
    if not any(check[label]["met"] for label in candidates):
        if candidates:
            best = min(candidates, key=lambda label: check[label]["failed"] + check[label]["unresolved"])
            why = f"no candidate keeps it on the held-out draws (the best: {counts_text(check[best])})"
        elif not any(h.goals["delay_margin_min"] <= 0 for h in res.history):
            why = f"no iterate kept every training draw bounded with both delays x {S:g}"
        else:
            why = "no iterate met every hard goal on the training draws"
        rec["note"] = (
            f"tune.delay_margin_min={S:g}: {why}; try a smaller factor, more tune.steps or tune.train_seeds, a wider "
            f"box (tune.lower_factor, tune.upper_factor), or see the start's margin with `python -m fjtune margin "
            f"+experiment={cfg.name} margin.direction=delays`"
        )
        print(f"fjtune: warning: {rec['note']}", file=sys.stderr, flush=True)
    return rec


def validate_search(c: Config) -> None:
    """Under a search sweeper (Optuna), which minimises the number each job returns: only
    ``tune.mode=evaluate`` returns one."""
    if c.tune.mode != "evaluate":
        raise FjtuneError(
            "tune.mode",
            c.tune.mode,
            "must be evaluate under a search sweeper (hydra/sweeper="
            "fjtune_optuna): it minimises the number each job returns, and only evaluate returns one",
        )


def register() -> None:
    """The resolvers of ``conf/hydra/sweeper/fjtune_optuna.yaml``, which must exist before Hydra
    composes it: ``${fjtune.tune_box:GAIN}``, the gain's search dimension in the tuner's box
    (``tag(log, interval(lower, upper))``; ``null``, the start, where it is frozen), and
    ``${fjtune.tune_budget:}``, the tuner's budget in forward runs, tune.steps x (1 + the free
    gains): each of its evaluations carries 1 + m tangent directions. Both read the composed
    config, so the search space is the box of whatever experiment and overrides are given."""
    for name, fn in (("fjtune.tune_box", _box_dimension), ("fjtune.tune_budget", _budget)):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, fn)


def _task(root) -> Config:
    """The validated task config of a composed root (the hydra node left out)."""
    task = OmegaConf.masked_copy(root, [k for k in root if k != "hydra"])
    return validate_config(OmegaConf.merge(OmegaConf.structured(Config), task))


def _box_dimension(gain: str, *, _root_) -> str:
    c = _task(_root_)
    space = space_from(c.tune, gains_of(c))
    i = GAIN_NAMES.index(gain)
    if i not in space.free:
        return "null"
    return f"tag(log, interval({float(space.lower[i])!r}, {float(space.upper[i])!r}))"


def _budget(*, _root_) -> int:
    c = _task(_root_)
    return c.tune.steps * (1 + len(space_from(c.tune, gains_of(c)).free))


def _record(res, heldout: dict, theorem: dict, chosen: str | None, labels: dict, goals) -> dict:
    """The tuned design (or why there is none), the start, and each candidate's held-out check."""
    pack = lambda label: {
        "gains": dict(zip(GAIN_NAMES, map(float, labels[label]))),
        "heldout": heldout[label],
        "goals_met": goals_met(goals, heldout[label]),
        "shortfall": shortfall(goals, heldout[label]),
        "theorem31": theorem[label],
    }
    out: dict[str, Any] = {
        "initial": pack("initial"),
        "tuned": pack(chosen) if chosen else None,
        "candidates": {k: pack(k) for k in labels if k != "initial"},
    }
    if chosen:
        h0, h1 = heldout["initial"], heldout[chosen]
        out["ratio"] = {
            "rms_error": h0["rms_error"] / h1["rms_error"],
            "rms_torque": h1["rms_torque"] / h0["rms_torque"],
            "peak_torque": h1["peak_torque_worst"] / h0["peak_torque_worst"],
        }
    else:
        out["no_design"] = (
            "no iterate met the hard goals on the training draws"
            if not res.candidates
            else "no candidate that met the hard goals on the training draws met them on the held-out draws"
        )
    return out


STABILIZE_POPULATION = 256  # gain sets per round of the first stage: one compiled Jacobian program


def stabilized_start(cfg: Config, problem, start=None) -> tuple:
    """(the descent's start, the first stage's record or None): the start itself when its loop
    linearised at t = 0 is stable (or ``tune.stabilize=false``), else the gains the first stage
    found (:func:`fjtune.tune.stabilise.stabilise`), with a line saying what happened."""
    t = cfg.tune
    space = space_from(t, gains_of(cfg) if start is None else np.asarray(start, float))
    if not t.stabilize:
        return start, None
    first = abscissae(
        problem.robot, problem.params, space.start[None], controller=problem.controller, settings=problem.settings
    )[0]
    if first < 0:
        return start, None
    found = stabilise(
        problem.robot,
        problem.params,
        space,
        controller=problem.controller,
        settings=problem.settings,
        target=t.stabilize_target,
        budget=t.stabilize_budget,
        population=STABILIZE_POPULATION,
        seed=cfg.seed,
        start_abscissa=first,
    )
    if found.reached:
        print(
            f"fjtune: the start gains leave the loop unstable at its start (spectral abscissa "
            f"{found.start_abscissa:+.3g} 1/s); a first stage found {gains_text(found.gains)} "
            f"({found.abscissa:+.3g} 1/s, {found.evaluations} linearisations); descending from them",
            flush=True,
        )
    else:
        print(
            f"fjtune: warning: the start gains leave the loop unstable at its start (spectral abscissa "
            f"{found.start_abscissa:+.3g} 1/s) and the first stage reached only {found.abscissa:+.3g} 1/s in "
            f"{found.evaluations} linearisations; widen the box (tune.lower_factor, tune.upper_factor), "
            f"raise tune.stabilize_budget or start from other gains (tune.start)",
            file=sys.stderr,
            flush=True,
        )
    return found.gains, found.record()


def tuned_design(cfg: Config, problem, train, held, *, start=None, goals_override=None, step=None) -> tuple:
    """One tuning and the held-out check of its best training-feasible candidates:
    (TuneResult, record, held-out trajectories, their times)."""
    t = cfg.tune if goals_override is None else dataclasses.replace(cfg.tune, **goals_override)
    start, first_stage = stabilized_start(cfg, problem, start)
    res = tune(
        problem.robot,
        train,
        tuning_from(t, np.asarray(train.gains[0], float), start=start),
        settings=training_settings(cfg),
        controller=problem.controller,
        step=problem.step,
        memory_budget_mb=cfg.sim.memory_budget_mb,
        progress=cfg.sim.progress,
        adversary=adversary_from(cfg, problem, training_settings(cfg)),
    )
    k = t.heldout_candidates if res.goals.any else 1
    evaluation = {f"candidate_{i}": i for i in res.held_out_order(k)}
    labels = {"initial": res.start, **{label: res.gains_at(i) for label, i in evaluation.items()}}
    heldout, time, runs = heldout_runs(
        problem.robot,
        problem.controller,
        problem.settings,
        problem.params,
        held,
        labels,
        step=step or step_control_from(cfg, verify_default=True),
        memory_budget_mb=cfg.sim.memory_budget_mb,
        progress=cfg.sim.progress,
    )
    S = res.goals.delay_margin_min
    if S is not None:
        step_held = step or step_control_from(cfg, verify_default=True)
        for label, d in delay_check(cfg, problem, held, labels, S, step_held).items():
            heldout[label]["delay_margin"] = d
    met = [label for label in labels if label != "initial" and all(goals_met(res.goals, heldout[label]).values())]
    # The lowest training cost among those that meet them (held_out_order: cheapest, then the fallbacks).
    chosen = min(met, key=lambda label: res.history[evaluation[label]].cost) if met else None
    cheapest = next(iter(evaluation), None)
    if cheapest is not None and cheapest not in met:
        _warn_fallback(t, res.goals, heldout, cheapest, chosen)
    theorem = theorem_beside(cfg, labels)
    rec = _record(res, heldout, theorem, chosen, labels, res.goals) | {"first_stage": first_stage}
    if S is not None:
        rec["delay_margin"] = delay_record(cfg, res, heldout, chosen)
    stuck = stalled(res.history, int(np.shape(train.gains)[0]))
    if stuck:
        rec["warning"] = stuck
        print(f"fjtune: warning: {stuck}", file=sys.stderr, flush=True)
    return res, rec, runs, time, chosen


def stalled(history: Sequence[TuneStep], members: int) -> str | None:
    """What to say when the descent never left the start: the cost the same at every evaluation
    (the failure penalty alone, where every training draw failed: its gradient is zero)."""
    costs = [h.cost for h in history]
    if len(costs) < 2 or any(c != costs[0] for c in costs):
        return None
    failed = all(h.failures + h.numerical_failures >= members for h in history)
    why = (
        "every training draw failed (diverged or turned non-finite) at every evaluation"
        if failed
        else "no step changed it (non-finite or zero gradients)"
    )
    return (
        f"the training cost stayed at {costs[0]:.4g} over all {len(costs)} evaluations: {why}, so the tuner "
        "kept the start gains; start where the closed loop is stable (`check` linearises it at its start; "
        "tune.stabilize=true searches for stabilising gains first; lower gains.scale or give tune.start) "
        "or shorten tune.t_end"
    )


def _warn_fallback(t, goals, heldout: dict, cheapest: str, chosen: str | None) -> None:
    """One line when the cheapest training-feasible design misses a goal on the held-out draws:
    the training draws' worst understated the held-out worst, and what is reported instead."""
    missed = {k: v for k, v in shortfall(goals, heldout[cheapest]).items() if v > 0 and k != "delay_margin_min"}
    if goals.delay_margin_min is not None and not heldout[cheapest]["delay_margin"]["met"]:
        missed["delay_margin_min"] = 0.0  # said by its counts, not by a relative miss
    what = ", ".join(
        f"tune.{k} ({counts_text(heldout[cheapest]['delay_margin'])})"
        if k == "delay_margin_min"
        else f"tune.{k} by {100 * v:+.3g} %"
        for k, v in missed.items()
    )
    instead = (
        f"reporting {chosen} (held-out RMS error {heldout[chosen]['rms_error']:.4g} against "
        f"{heldout[cheapest]['rms_error']:.4g})"
        if chosen
        else "no candidate meets it"
    )
    print(
        f"fjtune: warning: the cheapest training-feasible design misses {what} on the held-out draws; {instead}; "
        f"more training draws (tune.train_seeds={t.train_seeds}) or a larger tune.goal_margin={t.goal_margin:g} "
        f"let the descent see the worst draws",
        file=sys.stderr,
        flush=True,
    )


def main(cfg: Config, outdir: Path) -> dict | float:
    validate(cfg)
    problem = problem_from(cfg)
    if cfg.tune.mode == "evaluate":
        return evaluate_main(cfg, problem, outdir)
    train, held = training_and_heldout(cfg, problem.params)
    if cfg.tune.front:
        return front_main(cfg, problem, train, held, outdir)
    res, rec, runs, time, chosen = tuned_design(cfg, problem, train, held)
    t = cfg.tune
    d = res.descent
    h = res.history
    out = {
        "experiment": cfg.name,
        "goals": dataclasses.asdict(res.goals),
        **rec,
        "training": {
            "initial_cost": h[0].cost,
            "best_cost": h[res.candidates[0]].cost if res.candidates else None,
            "best_step": res.candidates[0] if res.candidates else None,
            "evaluations": len(h),
            "skipped": d.skipped,
            "stopped_early": d.stopped_early,
            "optimizer_resets": d.resets,
            "cost": [e.cost for e in h],
            "lagrangian": d.costs,
            "feasible": [e.feasible for e in h],
            "step": [e.dt for e in h],
            "numerical_failures": [e.numerical_failures for e in h],
            "failures": [e.failures for e in h],
            # the training draws at both delays x tune.delay_margin_min that fail, per evaluation
            **({"delay_failures": [e.delay_failures for e in h]} if res.goals.delay_margin_min else {}),
            "objective": dataclasses.asdict(res.objective),
            "train_ids": [0, t.train_seeds],
            "heldout_ids": [t.heldout_start, t.heldout_start + t.heldout_seeds],
            "horizon": training_settings(cfg).t_end,
        },
        "config": dataclasses.asdict(t),
    }
    if t.adversary:  # the worst case searched against each design, beside the held-out draws
        designs = {
            "initial": res.start,
            **({"tuned": [rec["tuned"]["gains"][g] for g in GAIN_NAMES]} if chosen else {}),
        }
        out |= {"adversary": res.adversary, "worst_case": worst_cases(cfg, problem, designs)}
    write_json(outdir / "tune.json", out)
    write_npz(
        outdir / "history.npz",
        cost=np.array([e.cost for e in h]),
        gains=np.stack([np.asarray(res.space.gains(th)) for th in d.thetas]),
    )
    best = res.candidates[0] if res.candidates else int(np.argmin([e.cost for e in h]))
    save_figure(
        cost_history(np.array([e.cost for e in h]), best, f"{cfg.name}: training cost"),
        outdir / "tune_cost.png",
        dpi=110,
    )
    shown = {"initial": runs["initial"], **({"tuned": runs[chosen]} if chosen else {})}
    save_figure(
        closed_loops(
            time, shown, f"{cfg.name}: unperturbed plant (shaded: settle window)", problem.settings.settle_time
        ),
        outdir / "tune_closed_loops.png",
        dpi=110,
    )
    print(summary(cfg.name, out, res.start, rec["tuned"]["gains"] if chosen else None), flush=True)
    if t.adversary:
        print(adversary_summary(out), flush=True)
    print(f"{cfg.name}: tune.json, history.npz, figures -> {outdir}", flush=True)
    return out


# One objective per configuration (tune.at aside) and process: the trials of a multirun that
# Hydra's launcher runs in one process share its start run and compiled programs.
_OBJECTIVES: dict[str, TrainingObjective] = {}


def training_objective(cfg: Config, problem) -> TrainingObjective:
    """The tuner's training objective of ``cfg``: its training draws and horizon, its goals, normalised at its start."""
    key = repr(dataclasses.replace(cfg, tune=dataclasses.replace(cfg.tune, at=PointConfig())))
    if key not in _OBJECTIVES:
        _OBJECTIVES.clear()
        train, _ = training_and_heldout(cfg, problem.params)
        _OBJECTIVES[key] = TrainingObjective(
            problem.robot,
            train,
            tuning_from(cfg.tune, np.asarray(train.gains[0], float)),
            settings=training_settings(cfg),
            controller=problem.controller,
            step=problem.step,
            memory_budget_mb=cfg.sim.memory_budget_mb,
        )
    return _OBJECTIVES[key]


def evaluate_main(cfg: Config, problem, outdir: Path) -> float:
    """``tune.mode=evaluate``: the training objective at ``tune.at``, one forward run of the
    training batch; writes ``evaluate.json`` and returns the value a minimiser gets (Hydra hands
    it to the sweeper: the Optuna baseline minimises it)."""
    f = training_objective(cfg, problem)
    gains = f.space.point(dataclasses.asdict(cfg.tune.at))
    rec = f(gains)
    t = cfg.tune
    write_json(
        outdir / "evaluate.json",
        {
            "experiment": cfg.name,
            "gains": dict(zip(GAIN_NAMES, map(float, gains))),
            **rec,
            "start": {"gains": dict(zip(GAIN_NAMES, map(float, f.space.start))), **f.start},
            "goals": dataclasses.asdict(f.goals),
            "objective": dataclasses.asdict(f.objective),
            "train_ids": [0, t.train_seeds],
            "horizon": training_settings(cfg).t_end,
        },
    )
    note = "" if rec["feasible"] else " (misses a hard goal on the training draws: penalised)"
    print(f"{cfg.name}: training objective {rec['value']:.6g} at {gains_text(gains)}{note} -> {outdir}", flush=True)
    return float(rec["value"])


def front_main(cfg: Config, problem, train, held, outdir: Path) -> dict:
    """``tune.front=N``: N tunings over peak-torque limits, tightest first, each warm-started from
    the last design found (it meets a tighter limit on the held-out draws, so its descent starts
    inside this one); the front (held-out RMS error against worst peak torque) with the start's
    gains and the random-search baseline on the same axes."""
    t = cfg.tune
    started = time.perf_counter()
    step = step_control_from(cfg, verify_default=True)
    start_held, _, _ = heldout_runs(
        problem.robot,
        problem.controller,
        problem.settings,
        problem.params,
        held,
        {"initial": gains_of(cfg)},
        step=step,
        memory_budget_mb=cfg.sim.memory_budget_mb,
    )
    p0 = start_held["initial"]["peak_torque_worst"]
    limits = np.geomspace(t.front_min * p0, t.front_max * p0, t.front)
    steps = t.front_steps or t.steps
    points, evaluations = [], 0
    # Tightest first: the last design meets this looser limit, so each descent starts inside it.
    # Loosest first, each warm start was over the next limit (or replaced by the start's gains),
    # and on two_link the front was not monotone (106 Nm: 0.00787 rad, 77 Nm: 0.00766).
    start = None
    t0 = time.perf_counter()
    for limit in limits:
        res, rec, _, _, chosen = tuned_design(
            cfg,
            problem,
            train,
            held,
            start=start,
            step=step,
            goals_override={"peak_torque_max": float(limit), "steps": steps},
        )
        evaluations += len(res.history)
        started_from = dict(zip(GAIN_NAMES, map(float, res.start)))
        if chosen:
            start = np.array([rec["tuned"]["gains"][g] for g in GAIN_NAMES])
        points.append(
            {
                "peak_torque_max": float(limit),
                "started_from": started_from,
                **(
                    {
                        "gains": rec["tuned"]["gains"],
                        **{
                            k: rec["tuned"]["heldout"][k]
                            for k in ("rms_error", "peak_torque_worst", "rms_torque", "failure_rate")
                        },
                    }
                    if chosen
                    else {"gains": None, "no_design": rec["no_design"]}
                ),
                "evaluations": len(res.history),
            }
        )
    out = {
        "experiment": cfg.name,
        "start": {"gains": dict(zip(GAIN_NAMES, map(float, gains_of(cfg)))), **start_held["initial"]},
        "front": points,
        "limits": limits.tolist(),
        "steps_per_point": steps,
        "seconds": {"start": t0 - started, "front": time.perf_counter() - t0},
    }
    if t.random_search:  # the same budget in forward runs: each evaluation costs (1 + m) of them
        t0 = time.perf_counter()
        res0 = tune(
            problem.robot,
            train,
            tuning_from(t, np.asarray(train.gains[0], float), steps=1),
            settings=training_settings(cfg),
            controller=problem.controller,
            step=problem.step,
            memory_budget_mb=cfg.sim.memory_budget_mb,
        )
        budget = evaluations * (1 + len(res0.space.free))
        cloud = random_search(
            problem.robot,
            problem.controller,
            training_settings(cfg),
            train,
            res0.space,
            res0.objective,
            budget,
            seed=cfg.seed,
            step=problem.step,
            memory_budget_mb=cfg.sim.memory_budget_mb,
            progress=cfg.sim.progress,
        )
        picks = {f"limit_{i}": cloud.best(res0.goals.replace(peak_torque_max=float(L))) for i, L in enumerate(limits)}
        chosen = {k: cloud.gains[i] for k, i in picks.items() if i is not None}
        held_rs, _, _ = (
            heldout_runs(
                problem.robot,
                problem.controller,
                problem.settings,
                problem.params,
                held,
                chosen,
                step=step,
                memory_budget_mb=cfg.sim.memory_budget_mb,
            )
            if chosen
            else ({}, None, None)
        )
        out["random_search"] = {
            "candidates": budget,
            "points": [
                {
                    "peak_torque_max": float(L),
                    **(
                        {
                            "gains": dict(zip(GAIN_NAMES, map(float, chosen[k]))),
                            **{
                                m: held_rs[k][m]  # type: ignore[index]
                                for m in ("rms_error", "peak_torque_worst", "rms_torque", "failure_rate")
                            },
                        }  # type: ignore[index]  # {} only without picks
                        if k in chosen
                        else {"gains": None}
                    ),
                }
                for k, L in zip(picks, limits)
            ],
        }
        out["seconds"]["random_search"] = time.perf_counter() - t0
    rows = [{"design": "tuned", **{k: v for k, v in p.items() if k not in ("gains", "started_from")}} for p in points]
    rows += [
        {"design": "random", **{k: v for k, v in p.items() if k != "gains"}}
        for p in out.get("random_search", {}).get("points", [])
    ]
    write_json(outdir / "front.json", out)
    write_text(outdir / "front.csv", csv_text(rows))
    save_figure(
        trade_off_front(out, f"{cfg.name}: held-out RMS error against worst peak torque"), outdir / "front.png", dpi=110
    )
    for p in points:
        print(
            f"peak <= {p['peak_torque_max']:.4g}: "
            + (
                f"rms_error {p['rms_error']:.4g}, worst peak {p['peak_torque_worst']:.4g}"
                if p.get("gains")
                else p["no_design"]
            )
        )
    print(f"{cfg.name}: front.json, front.csv, front.png -> {outdir}", flush=True)
    return out


def summary(name: str, out: dict, start, tuned) -> str:
    """tune.json's numbers as the text the verb prints."""
    tr = out["training"]
    best = "none met the goals" if tr["best_cost"] is None else f"{tr['best_cost']:.4g} (step {tr['best_step']})"
    resets = f", {tr['optimizer_resets']} optimiser restarts" if tr.get("optimizer_resets") else ""
    lines = [
        f"{name}: {tr['evaluations']} evaluations ({tr['skipped']} skipped{resets}"
        f"{', stopped early' if tr['stopped_early'] else ''}), training cost {tr['initial_cost']:.4g} -> {best}",
        f"  initial: {gains_text(start)}",
    ]
    if tuned is None:
        lines.append(f"  tuned:   none ({out['no_design']})")
        return "\n".join(lines)
    lines += [
        f"  tuned:   {gains_text([tuned[g] for g in GAIN_NAMES])}",
        f"  {'held out':<18}{'initial':>12}{'tuned':>12}",
    ]
    for k in (*HELDOUT_KEYS, *WORST_KEYS):
        lines.append(f"  {k:<18}{out['initial']['heldout'][k]:>12.5g}{out['tuned']['heldout'][k]:>12.5g}")
    if out["tuned"]["goals_met"]:
        lines.append(
            "  hard goals on the held-out draws: "
            + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in out["tuned"]["goals_met"].items())
        )
    if "delay_margin" in out:
        d = out["delay_margin"]
        lines.append(
            f"  delay margin on the held-out draws: tuned {counts_text(d['tuned'])} "
            f"({'met' if d['met'] else 'NOT met'}; initial: {counts_text(d['initial'])})"
        )
    th = out["tuned"]["theorem31"]
    lines.append(
        f"  Theorem 3.1 at the tuned gains: {th['note']}"
        if th["certified"] is None
        else f"  Theorem 3.1 at the tuned gains: {'certified' if th['certified'] else 'not certified'} "
        f"(smallest ratio {th['min_ratio']:.3g}; start {out['initial']['theorem31']['min_ratio']:.3g})"
    )
    r = out["ratio"]
    lines.append(
        f"  rms_error initial/tuned = {r['rms_error']:.3g}x, rms_torque tuned/initial = {r['rms_torque']:.3g}x, "
        f"worst peak tuned/initial = {r['peak_torque']:.3g}x"
    )
    return "\n".join(lines)
