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
from pathlib import Path

import numpy as np

from ..config import Config, gains_of, problem_from
from ..errors import FjtuneError
from ..io import save_figure, write_json, write_npz
from ..report.tune_figures import closed_loops, cost_history
from ..sim.problem import GAIN_NAMES
from ..tune import gains_text, tune
from ..tune.evaluation import HELDOUT_KEYS, heldout_runs, training_and_heldout, training_settings
from ..tune.loop import check_budget, optimizer
from ..tune.objective import objective_from
from ..tune.sensitivity import batch_function
from ..tune.space import space_from


def validate(c: Config) -> None:
    """Every tune.* value checked before anything is written; FjtuneError on the first bad one."""
    t = c.tune
    check_budget(t.steps, t.patience, t.min_delta)
    for key, v in (("tune.train_seeds", t.train_seeds), ("tune.heldout_seeds", t.heldout_seeds)):
        if v < 1:
            raise FjtuneError(key, v, "must be >= 1")
    if t.heldout_start < t.train_seeds:
        raise FjtuneError("tune.heldout_start", t.heldout_start,
                          f"held-out ids {t.heldout_start}..{t.heldout_start + t.heldout_seeds - 1} overlap "
                          f"the training ids 0..{t.train_seeds - 1}: must be >= tune.train_seeds={t.train_seeds}")
    if t.chunk_size is not None and t.chunk_size < 1:
        raise FjtuneError("tune.chunk_size", t.chunk_size, "must be >= 1 (or null)")
    if t.t_end is not None:
        if not (math.isfinite(t.t_end) and t.t_end > 0):
            raise FjtuneError("tune.t_end", t.t_end, "must be a finite number > 0 (or null)")
        if c.sim.settle is not None and not c.sim.settle < t.t_end:
            raise FjtuneError("tune.t_end", t.t_end, f"must be > sim.settle={c.sim.settle}")
        training_settings(c).n_steps  # raises unless a multiple of sim.dt
    if c.montecarlo.draw is not None:
        raise FjtuneError("montecarlo.draw", c.montecarlo.draw, "replays one draw with the simulate verb; "
                          "tuning draws tune.train_seeds and tune.heldout_seeds of its own")
    space_from(t, gains_of(c))
    objective_from(t, 1.0)
    optimizer(t.optimizer, t.lr, t.clip_norm, t.max_bad_steps)
    batch_function(t.gradient)


def main(cfg: Config, outdir: Path) -> dict:
    validate(cfg)
    problem = problem_from(cfg)
    robot, controller, base, settings = problem.robot, problem.controller, problem.params, problem.settings
    t = cfg.tune
    train, held = training_and_heldout(cfg, base)
    res = tune(robot, train, settings=training_settings(cfg), controller=controller, config=t,
               memory_budget_mb=cfg.sim.memory_budget_mb, progress=cfg.sim.progress)
    heldout, time, runs = heldout_runs(robot, controller, settings, base, held, {"initial": res.start, "tuned": res.gains},
                                       memory_budget_mb=cfg.sim.memory_budget_mb, progress=cfg.sim.progress)
    d = res.descent
    out = {
        "experiment": cfg.name,
        **{k: {"gains": dict(zip(GAIN_NAMES, map(float, g))), "heldout": heldout[k]}
           for k, g in (("initial", res.start), ("tuned", res.gains))},
        "ratio": {"rms_error": heldout["initial"]["rms_error"] / heldout["tuned"]["rms_error"],
                  "rms_torque": heldout["tuned"]["rms_torque"] / heldout["initial"]["rms_torque"]},
        "training": {"initial_cost": float(d.costs[0]), "best_cost": d.cost, "best_step": d.best_step,
                     "evaluations": len(d.costs), "skipped": d.skipped, "stopped_early": d.stopped_early,
                     "cost": d.costs, "objective": dataclasses.asdict(res.objective),
                     "train_ids": [0, t.train_seeds], "heldout_ids": [t.heldout_start, t.heldout_start + t.heldout_seeds],
                     "horizon": training_settings(cfg).t_end},
        "config": dataclasses.asdict(t),
    }
    write_json(outdir / "tune.json", out)
    write_npz(outdir / "history.npz", cost=d.costs,
              gains=np.stack([np.asarray(res.space.gains(th)) for th in d.thetas]))
    save_figure(cost_history(d.costs, d.best_step, f"{cfg.name}: training cost"), outdir / "tune_cost.png", dpi=110)
    save_figure(closed_loops(time, runs, f"{cfg.name}: unperturbed plant (shaded: settle window)",
                             settings.settle_time), outdir / "tune_closed_loops.png", dpi=110)
    print(summary(cfg.name, out, res.start, res.gains), flush=True)
    return out


def summary(name: str, out: dict, start, tuned) -> str:
    """tune.json's numbers as the text the verb prints."""
    tr = out["training"]
    lines = [f"{name}: {tr['evaluations']} evaluations ({tr['skipped']} skipped"
             f"{', stopped early' if tr['stopped_early'] else ''}), training cost "
             f"{tr['initial_cost']:.4g} -> {tr['best_cost']:.4g} (step {tr['best_step']})",
             f"  initial: {gains_text(start)}", f"  tuned:   {gains_text(tuned)}",
             f"  {'held out (mean)':<16}{'initial':>12}{'tuned':>12}"]
    for k in HELDOUT_KEYS:
        lines.append(f"  {k:<16}{out['initial']['heldout'][k]:>12.5g}{out['tuned']['heldout'][k]:>12.5g}")
    r = out["ratio"]
    lines.append(f"  rms_error initial/tuned = {r['rms_error']:.3g}x, rms_torque tuned/initial = {r['rms_torque']:.3g}x")
    return "\n".join(lines)
