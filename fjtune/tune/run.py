"""``python -m fjtune tune``: tune the gains on Monte-Carlo training samples, judge them on
held-out ones.

Writes ``tune.json`` (the start's and the tuned gains with their held-out measures side by
side, the descent's history), ``history.npz`` and the figures ``tune_cost.png`` (cost against
iteration) and ``tune_closed_loops.png`` (tracking error and torque of both closed loops on
the unperturbed plant). Training and evaluation run in float64 whatever sim.precision says
(the sensitivities are checked against finite differences in float64 only).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, build, settings_from
from ..errors import FjtuneError
from ..io import save_figure, write_json, write_npz
from ..model.robots import Robot
from ..report.tune_figures import closed_loops, cost_history
from ..sim.metrics import METRIC_NAMES, summarize
from ..sim.problem import GAIN_NAMES, SimParams, SimSettings, broadcast, with_gains
from ..sim.simulate import simulate
from ..study.montecarlo import draw
from . import gains_text, tune
from .loop import check_budget, optimizer
from .objective import objective_from
from .sensitivity import batch_function
from .space import space_from

HELDOUT_KEYS = ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "failure_rate")
_FIGURE_POINTS = 2000  # samples per trajectory kept for the closed-loop figure


def training_settings(c: Config) -> SimSettings:
    """The simulation settings of the training runs: sim.*, with tune.t_end as the horizon."""
    s = settings_from(c)
    return s if c.tune.t_end is None else dataclasses.replace(s, t_end=float(c.tune.t_end))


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
    space_from(t, np.asarray([getattr(c.gains, g) for g in GAIN_NAMES], float))
    objective_from(t, 1.0)
    optimizer(t.optimizer, t.lr, t.clip_norm, t.max_bad_steps)
    batch_function(t.gradient)


def run(cfg: Config, outdir: Path) -> dict:
    validate(cfg)
    robot, controller, base, settings = build(cfg)
    t = cfg.tune
    train = draw(base, cfg.montecarlo, cfg.seed, np.arange(t.train_seeds))
    held = draw(base, cfg.montecarlo, cfg.seed, np.arange(t.heldout_start, t.heldout_start + t.heldout_seeds))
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
    print(report(cfg.name, out, res.start, res.gains), flush=True)
    return out


def heldout_runs(robot: Robot, controller: str, settings: SimSettings, base: SimParams, held: SimParams,
             gains: dict[str, np.ndarray], *, memory_budget_mb: float = 2048.0, progress: bool = False):
    """({label: held-out measures}, t, {label: trajectory of the unperturbed plant}).

    Every gain set's held-out batch and unperturbed run go through one simulate call: one
    compiled program (trajectories are kept at figure resolution only).
    """
    stride = max(settings.save_stride, math.ceil(settings.n_steps / _FIGURE_POINTS))
    fig_settings = dataclasses.replace(settings, save_every=stride * settings.dt)
    B = int(held.gains.shape[0])
    labels = list(gains)
    batches = [with_gains(held, gains[k]) for k in labels] + [with_gains(broadcast(base, 1), gains[k]) for k in labels]
    batch = jax.tree.map(lambda *a: jnp.concatenate(a), *batches)
    res = simulate(robot, batch, controller=controller, settings=fig_settings, trajectories=True,
                   memory_budget_mb=memory_budget_mb, progress=progress)
    heldout, runs = {}, {}
    for i, k in enumerate(labels):
        part = {name: v[i * B : (i + 1) * B] for name, v in res.metrics.items()}
        s = summarize(part)
        heldout[k] = {**{m: s[f"{m}_mean"] for m in METRIC_NAMES}, "failure_rate": s["failure_rate"]}
        j = len(labels) * B + i
        runs[k] = {name: v[j] for name, v in res.trajectories.items()}
    return heldout, res.t, runs


def report(name: str, out: dict, start, tuned) -> str:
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
