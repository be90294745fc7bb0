"""``python -m fjtune margin``: how far one quantity of the plants can grow before the loop fails,
with confidence.

For ``margin.direction`` (the delays, tau1, tau2, the perturbations, the delayed terms, the
disturbances, the joint stiffness or any per-member key) the factor is searched by multisection
on the batch axis (:func:`fjtune.study.margin.margin`) over ``margin.draws`` Monte-Carlo draws,
the same plants at every factor. Writes ``margin.json`` (the interval: the factor decided
"passes", the one decided "fails", the undecided ones between, why the search stopped; every
factor tried with its verdict counts and Clopper-Pearson interval; the command that replays the
failing plant with ``simulate``; with ``margin.worst`` the worst case searched at both ends) and
``margin.png`` (the ultimate bound and the failure rate with its interval against the factor,
the margin marked).
"""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path

import jax
import numpy as np

from ..config import Config, problem_from, step_control_from
from ..config.compose import overrides_of
from ..errors import FjtuneError
from ..io import save_figure, write_json
from ..provenance import versions
from ..report.sweep_figures import bound_against_axis
from ..sim.params import broadcast
from ..study.margin import (
    INVERSE,
    Margin,
    Search,
    check_direction,
    keys_of,
    margin,
    scaled,
    value_of,
)
from ..study.statements import check as check_statements
from ..study.tables import bands
from ..study.timing import measured
from ..worst.from_config import replay_overrides, worst_case_of
from ..worst.from_config import validate as validate_worst
from .worst import WORST_SKIP

READ_FROM_PLANT = ("plant.tau1", "plant.tau2")  # replay_overrides writes these (and differing gains) itself


def search_of(cfg: Config) -> Search:
    m, s = cfg.margin, cfg.sweep
    return Search(
        draws=m.draws,
        batch=m.batch,
        start=float(m.start),
        stop=float(m.stop),
        max_factor=float(m.max_factor),
        rtol=float(m.rtol),
        rounds=m.rounds,
        level=float(s.failure_level),
        confidence=float(s.confidence),
        bound_max=None if m.bound_max is None else float(m.bound_max),
        seed=cfg.seed,
        looks=m.looks,
    )


def validate(cfg: Config) -> None:
    """The direction, the level and confidence, that the draws can decide a factor, the model at
    margin.start (and with margin.worst the worst-case search's keys), before anything is written."""
    if cfg.montecarlo.draw is not None:
        raise FjtuneError(
            "montecarlo.draw",
            cfg.montecarlo.draw,
            "replays one draw with the simulate verb; a margin draws margin.draws plants",
        )
    check_statements(cfg.sweep)
    problem = problem_from(cfg)
    check_direction(problem.params, keys_of(cfg.margin.direction))
    search_of(cfg).check()
    if cfg.margin.worst:
        validate_worst(cfg, problem, "worst")


def direction_overrides(cfg: Config, m: Margin, member) -> list[str]:
    """The direction's keys at the member's values (those replay_overrides does not write)."""
    one = broadcast(member, 1)
    out = []
    for key in m.keys:
        if key in READ_FROM_PLANT or key.startswith("gains."):
            continue
        if key == "plant.torque_limit":
            v = "[" + ",".join(repr(float(x)) for x in np.asarray(member.plant.torque_limit)) + "]"
        else:
            v = repr(float(np.asarray(value_of(one, key))[0]))
        out.append(f"{key}={v}")
    return out


def replay_of(cfg: Config, m: Margin, f: float, j: int) -> dict:
    """Draw j at factor f as ``simulate`` overrides and the command."""
    member = m.member(f, j)
    own = replay_overrides(cfg, member) + direction_overrides(cfg, m, member)
    run = overrides_of(cfg, skip=(*WORST_SKIP, "margin."), replaced=own)
    overrides = run + own
    return {
        "factor": f,
        "draw": j,
        "overrides": overrides,
        "command": " ".join(["python -m fjtune simulate", f"+experiment={cfg.name}", *map(shlex.quote, overrides)]),
    }


def worst_at(cfg: Config, m: Margin, f: float) -> dict:
    """The worst case (worst.*) over the box around the experiment's plant scaled by f."""
    problem = problem_from(cfg)
    drawn = [k for k, r in zip(READ_FROM_PLANT, (cfg.montecarlo.tau1, cfg.montecarlo.tau2)) if r is not None]
    if set(drawn) & set(m.keys):
        return {
            "factor": f,
            "skipped": f"the box draws {', '.join(drawn)} itself (montecarlo.tau1/tau2): "
            "its delays are not the scaled ones",
        }
    base = jax.tree.map(lambda a: np.asarray(a[0]), scaled(broadcast(problem.params, 1), m.keys, [f]))
    longest = max(
        float(np.max(base.plant.tau)),
        *(max(r) for r in (cfg.montecarlo.tau1, cfg.montecarlo.tau2) if r is not None),
        cfg.sim.tau_max or 0.0,
    )
    c = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, tau_max=longest))
    wc = worst_case_of(c, dataclasses.replace(problem, params=base), compare=False)
    failed = wc.metrics["status"] != "ok"
    return {
        "factor": f,
        "status": wc.metrics["status"],
        "ultimate_bound": wc.metrics["ultimate_bound"],
        "source": wc.source,
        "numbers": wc.numbers,
        "members": sum(wc.compute[k] for k in ("first_batch", "ascent", "final")),
        "failed": bool(failed),
    }


def record_of(cfg: Config, m: Margin, timings: dict) -> dict:
    s = m.search
    end = lambda f: None if f is None else m.counts(f)
    b = m.failure
    j = m.failing_draw()
    rec = {
        "experiment": cfg.name,
        "direction": m.direction,
        "keys": list(m.keys),
        "factor": "divides the plant's joint stiffness K" if m.keys == INVERSE else "multiplies each key's value",
        "margin": {
            "passes": b.passes,
            "fails": b.fails,
            "undecided": b.undecided,
            "reason": b.reason,
            "invalid": None if m.invalid is None else {"factor": m.invalid[0], "reason": m.invalid[1]},
            "at_passes": end(b.passes),
            "at_fails": end(b.fails),
        },
        "bound": None
        if m.bound is None
        else {
            "bound_max": s.bound_max,
            "passes": m.bound.passes,
            "fails": m.bound.fails,
            "undecided": m.bound.undecided,
            "reason": m.bound.reason,
        },
        "tried": [m.counts(f) for f in m.results],
        "rounds": list(b.rounds) + ([] if m.bound is None else m.bound.rounds),
        "draws": s.draws,
        "looks": s.looks,
        "members": m.members,
        "members_fixed": s.draws * len(m.results),  # without sequential stopping (margin.looks=1)
        "level": s.level,
        "confidence": s.confidence,
        "replay": None if j is None or b.fails is None else replay_of(cfg, m, b.fails, j),
        "config": dataclasses.asdict(cfg.margin),
        "seed": cfg.seed,
        "timings": timings,
        "devices": jax.device_count(),
        "versions": versions(),
    }
    return rec


def save_figures(m: Margin, rec: dict, outdir: Path, title: str) -> None:
    """margin.png: bound and failure rate against the factor, the bracket's ends marked."""
    fs = np.array(list(m.results))
    values = np.repeat(fs, [len(m.results[f]["status"]) for f in fs])
    ub = np.concatenate([m.results[f]["ultimate_bound"] for f in fs])
    status = np.concatenate([m.results[f]["status"] for f in fs])
    band = bands(values, ub, status, m.search.confidence)
    key = m.direction + (" (K divided by the factor)" if m.keys == INVERSE else " factor")
    fig = bound_against_axis(band, key, log_x=True, title=title, confidence=m.search.confidence, level=m.search.level)
    for ax in fig.axes:
        for f, color, label in ((m.failure.passes, "tab:green", "passes"), (m.failure.fails, "tab:red", "fails")):
            if f is not None:
                ax.axvline(f, ls="--", lw=1, color=color, label=f"{label} at {f:.4g}" if ax is fig.axes[-1] else None)
        if m.bound is not None and ax is fig.axes[0]:
            ax.axhline(m.search.bound_max, color="k", ls=":", lw=0.8, label=f"bound_max {m.search.bound_max:g}")
    fig.axes[-1].legend(fontsize=6, loc="upper left")
    save_figure(fig, outdir / "margin.png", dpi=110)


def main(cfg: Config, outdir: Path) -> dict:
    validate(cfg)
    timings: dict = {}
    with measured(timings, "total_s", "compile_s"):
        m = margin(
            problem_from(cfg),
            cfg.montecarlo,
            step_control_from(cfg, verify_default=True),
            cfg.margin.direction,
            search_of(cfg),
            cfg.sim.memory_budget_mb,
            cfg.sim.progress,
        )
    rec = record_of(cfg, m, timings)
    if cfg.margin.worst:
        with measured(timings, "worst_s"):
            checks: dict = {}
            for end in ("passes", "fails"):
                f = rec["margin"][end]
                if f is not None:
                    checks[end] = worst_at(cfg, m, f)
            if "passes" in checks and "skipped" not in checks["passes"]:
                checks["verdict"] = (
                    "counterexample lowers the margin" if checks["passes"]["failed"] else "holds against the search"
                )
        rec["worst"] = checks
    write_json(outdir / "margin.json", rec)
    if cfg.margin.figures:
        save_figures(m, rec, outdir, f"{cfg.name}: margin in {cfg.margin.direction}")
    print(summary(cfg, rec, outdir))
    return rec


def summary(cfg: Config, rec: dict, outdir: Path) -> str:
    """What the verb prints: the interval, its ends' counts, the stop reason, the time."""
    mg = rec["margin"]
    ends = []
    for name in ("passes", "fails"):
        c = mg[f"at_{name}"]
        ends.append(
            f"{name} at {mg[name]:.4g} ({c['failures']}/{c['draws']} fail, {c['unresolved']} unresolved)"
            if c
            else f"no factor {name}"
        )
    extra = f"; model invalid from {mg['invalid']['factor']:.4g}: {mg['invalid']['reason']}" if mg["invalid"] else ""
    if rec["bound"] is not None:
        bd = rec["bound"]
        extra += f"; p95 bound < {bd['bound_max']:g} passes at {bd['passes']} fails at {bd['fails']}"
    if "worst" in rec and "verdict" in rec["worst"]:
        extra += f"; worst case at the passes end: {rec['worst']['verdict']}"
    return (
        f"{cfg.name}: margin in {rec['direction']}: {', '.join(ends)}, {len(mg['undecided'])} undecided between "
        f"(stopped: {mg['reason']}){extra}; {'up to ' if rec['looks'] > 1 else ''}{rec['draws']} draws x "
        f"{len(rec['tried'])} factors, {rec['members']} runs"
        + (f" ({rec['members_fixed']} without stopping, {rec['looks']} looks)" if rec["looks"] > 1 else "")
        + f"; {rec['timings']['total_s']:.1f} s -> {outdir}"
    )
