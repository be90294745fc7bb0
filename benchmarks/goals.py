"""Tuning against real actuators (torque limits and the trade-off front), measured from the command line.

    python benchmarks/goals.py [--factor 1.5] [--front 5] [--front-steps 40] [--parts goal front tpe reach] [--seed 0]

1. The hard goal: the paper gains' held-out mean peak torque P (two_link, the tuner's 64
   held-out draws), then ``python -m fjtune tune +experiment=two_link
   tune.peak_torque_max=<factor x P>`` (100 steps, the defaults otherwise), timed from the
   command line to tune.json. Targets: held-out mean RMS error >= 3x lower than the paper
   gains', the worst held-out peak torque within the limit, <= 5 min.
2. The same limit imposed in the plant (``plant.torque_limit``): the tuned and the paper gains
   on the same held-out draws with the actuator saturating. Target: the tuned design keeps
   >= 90 % of its error reduction (it does not rely on torque it does not have).
3. The trade-off front: ``tune.front=N tune.random_search=true`` (random search at the same
   budget in forward runs beside it), timed. Target: >= 5 points in <= 15 min.
4. (``--parts tpe``) Optuna's TPE under the same hard goal, as a Hydra user runs it
   (``hydra/sweeper=fjtune_optuna tune.mode=evaluate tune.peak_torque_max=<limit>``), at the
   goal run's budget in forward runs (its evaluations x (1 + free gains), read from
   results/tune/two_link_goal/tune.json), its best trial checked on the same held-out draws.

5. (``--parts reach``) Whether the limit allows 3x at all, asked without the tuner: --reach
   designs drawn log-normally around the goal run's tuned design (half at a spread of 0.3, half
   at 0.8 in log-gain units), each judged directly on the first --reach-draws held-out draws
   with no margin (an oracle the tuner does not have: it sees the draws it is judged on). The
   best mean RMS error among the designs within the limit on every one of those draws, and at
   1.1x and 1.25x the limit, then checked on all the held-out draws. Evidence, not a proof.

Both runs are kept in results/tune/ (two_link_goal/, two_link_front/): ``python -m fjtune
report`` draws the front from two_link_front/front.json.

Prints each figure beside its target and writes --out as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _cli(args: list[str], outdir: Path) -> float:
    """``python -m fjtune ARGS`` into ``outdir``; its wall time."""
    cmd = [sys.executable, "-m", "fjtune", *args, "sim.progress=false", f"hydra.run.dir={outdir}"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise SystemExit(f"{' '.join(args)} failed ({p.returncode}): {p.stderr.strip().splitlines()[-3:]}")
    print(p.stdout.strip(), flush=True)
    return wall


def _heldout(overrides: list[str], gains: dict) -> dict:
    """The held-out measures of each gain set, on two_link with ``overrides`` (the tuner's
    held-out draws and verification)."""
    import numpy as np

    import fjtune
    from fjtune.config import step_control_from
    from fjtune.tune.evaluation import heldout_runs
    from fjtune.tune.from_config import training_and_heldout

    cfg = fjtune.config.load_config("two_link", *overrides)
    problem = fjtune.config.problem_from(cfg)
    _, held = training_and_heldout(cfg, problem.params)
    got, _, _ = heldout_runs(
        problem.robot,
        problem.controller,
        problem.settings,
        problem.params,
        held,
        {k: np.asarray(v, float) for k, v in gains.items()},
        step=step_control_from(cfg, verify_default=True),
    )
    return got


def _reach(a, limit: float, base: dict) -> dict:
    """Part 5: the best held-out error among designs near the tuned one that meet the limit on
    the very draws they are judged on (see the module's docstring)."""
    import jax
    import numpy as np

    import fjtune
    from fjtune.sim.params import GAIN_NAMES, with_each_gains
    from fjtune.tune.from_config import training_and_heldout

    rec = json.loads((REPO / "results" / "tune" / "two_link_goal" / "tune.json").read_text())
    center = np.log([rec["tuned"]["gains"][k] for k in GAIN_NAMES])
    rng = np.random.default_rng(a.seed)
    spread = np.repeat([0.3, 0.8], [a.reach // 2, a.reach - a.reach // 2])[:, None]
    designs = np.exp(np.vstack([center, center + spread * rng.standard_normal((a.reach, 6))]))
    cfg = fjtune.config.load_config("two_link")
    problem = fjtune.config.problem_from(cfg)
    _, held = training_and_heldout(cfg, problem.params)
    D = a.reach_draws
    batch = with_each_gains(jax.tree.map(lambda x: x[:D], held), designs)
    t0 = time.perf_counter()
    m = fjtune.simulate(problem, batch).metrics
    wall = time.perf_counter() - t0
    shape = (len(designs), D)
    ok = fjtune.Status.is_ok(np.asarray(m.status).reshape(shape)).all(axis=1)
    err = np.where(ok, np.asarray(m.rms_error).reshape(shape).mean(axis=1), np.inf)
    peak = np.where(ok, np.asarray(m.peak_torque).reshape(shape).max(axis=1), np.inf)
    ratio = base["rms_error"] / err
    print(
        f"\nreach: {len(designs)} designs around the tuned one (spread 0.3 and 0.8 in log gain), each on "
        f"{D} held-out draws, in {wall:.0f} s; the tuned design on them: {ratio[0]:.3f}x, worst peak {peak[0]:.4g} Nm"
    )
    found = {}
    for f in (1.0, 1.1, 1.25):
        inside = np.flatnonzero(peak <= f * limit)
        if not len(inside):
            print(f"  peak <= {f:g} x the limit ({f * limit:.4g} Nm): no design")
            continue
        b = inside[np.argmin(err[inside])]
        found[f] = b
        print(
            f"  peak <= {f:g} x the limit ({f * limit:.4g} Nm): {len(inside)} designs, the best {ratio[b]:.3f}x lower "
            f"error (worst peak {peak[b]:.4g} Nm){' = the tuned design' if b == 0 else ''}: "
            + " ".join(f"{k}={v:.4g}" for k, v in zip(GAIN_NAMES, designs[b]))
        )
    best = found.get(1.0)
    checked = None
    if best is not None:
        checked = _heldout([], {"best": designs[best]})["best"]
        print(
            f"  the best within the limit on all {cfg.tune.heldout_seeds} held-out draws: "
            f"{base['rms_error'] / checked['rms_error']:.3f}x (target >= 3x), worst peak "
            f"{checked['peak_torque_worst']:.4g} Nm"
        )
    return {
        "designs": len(designs),
        "draws": D,
        "wall_s": wall,
        "tuned_ratio": float(ratio[0]),
        "best": {
            str(f): {"ratio": float(ratio[b]), "peak": float(peak[b]), "gains": designs[b].tolist()}
            for f, b in found.items()
        },
        "best_heldout": checked,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--factor", type=float, default=1.5, help="the limit, x the paper gains' held-out mean peak")
    ap.add_argument("--front", type=int, default=5)
    ap.add_argument("--front-steps", type=int, default=None, help="tune.front_steps (default: tune.steps)")
    ap.add_argument("--parts", nargs="*", default=["goal", "front", "tpe"], choices=["goal", "front", "tpe", "reach"])
    ap.add_argument("--seed", type=int, default=0, help="the TPE sampler's seed (and the reach part's draws)")
    ap.add_argument("--reach", type=int, default=400, help="designs drawn by the reach part")
    ap.add_argument("--reach-draws", type=int, default=16, help="held-out draws each reach design is judged on")
    ap.add_argument("--out", type=Path, default=REPO / "results" / "benchmarks" / "goals.json")
    a = ap.parse_args()

    import fjtune
    from fjtune.sim.params import GAIN_NAMES

    fjtune.configure()
    paper = fjtune.load("two_link").params.gains
    out: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average": os.getloadavg(),
    }
    base = _heldout([], {"paper": paper})["paper"]
    limit = a.factor * base["peak_torque"]
    out["paper"] = base
    out["limit"] = limit
    print(
        f"paper gains, held out: mean RMS error {base['rms_error']:.4g} rad, mean peak torque "
        f"{base['peak_torque']:.4g} Nm (worst {base['peak_torque_worst']:.4g}); limit {a.factor:g} x = {limit:.4g} Nm",
        flush=True,
    )

    # The runs stay in results/tune/: the report draws the front from two_link_front/front.json.
    runs = REPO / "results" / "tune"
    if "goal" in a.parts:
        wall = _cli(["tune", "+experiment=two_link", f"tune.peak_torque_max={limit}"], runs / "two_link_goal")
        rec = json.loads((runs / "two_link_goal" / "tune.json").read_text())
        tuned = rec.get("tuned")
        goal = {
            "wall_s": wall,
            "evaluations": rec["training"]["evaluations"],
            "tuned": tuned,
            "initial": rec.get("initial"),
        }
        if tuned:
            g = [tuned["gains"][k] for k in GAIN_NAMES]
            free, sat = tuned["heldout"], _heldout([f"plant.torque_limit={limit}"], {"paper": paper, "tuned": g})
            kept = (sat["paper"]["rms_error"] - sat["tuned"]["rms_error"]) / (base["rms_error"] - free["rms_error"])
            goal |= {
                "reduction": base["rms_error"] / free["rms_error"],
                "saturated": sat,
                "reduction_saturated": sat["paper"]["rms_error"] / sat["tuned"]["rms_error"],
                "reduction_kept": kept,
            }
            print(
                f"\ntuned with peak torque <= {limit:.4g} Nm: {wall:.0f} s (target <= 300 s), "
                f"{goal['evaluations']} evaluations; held out: mean RMS error {free['rms_error']:.4g} rad, "
                f"{goal['reduction']:.2f}x lower than the paper gains' (target >= 3x); worst peak torque "
                f"{free['peak_torque_worst']:.4g} Nm ({'within' if free['peak_torque_worst'] <= limit else 'OVER'} "
                f"the limit), mean RMS torque {free['rms_torque']:.4g} Nm"
            )
            print(
                f"the limit in the plant (plant.torque_limit={limit:.4g}): RMS error paper {sat['paper']['rms_error']:.4g}, "
                f"tuned {sat['tuned']['rms_error']:.4g} ({goal['reduction_saturated']:.2f}x); the tuned design keeps "
                f"{100 * kept:.1f} % of its error reduction (target >= 90 %), saturated "
                f"{100 * sat['tuned']['saturated_fraction']:.2f} % of the time"
            )
        else:
            print(f"\nno tuned design met the goal: {rec.get('no_design')} ({wall:.0f} s)")
        out["goal"] = goal
    if "front" in a.parts:
        args = ["tune", "+experiment=two_link", f"tune.front={a.front}", "tune.random_search=true"]
        if a.front_steps:
            args.append(f"tune.front_steps={a.front_steps}")
        wall = _cli(args, runs / "two_link_front")
        front = json.loads((runs / "two_link_front" / "front.json").read_text())
        out["front"] = {"wall_s": wall, **front}
        made = sum(p.get("gains") is not None for p in front["front"])
        print(
            f"\nfront: {made} of {a.front} points with a design in {wall:.0f} s (target >= 5 in <= 900 s); "
            f"random search {front.get('random_search', {}).get('candidates')} candidates beside it"
        )
        sec = front.get("seconds", {})
        print(
            f"  of which: the start's held-out runs {sec.get('start', math.nan):.0f} s, the {a.front} tunings "
            f"{sec.get('front', math.nan):.0f} s, random search with its held-out runs "
            f"{sec.get('random_search', math.nan):.0f} s (the rest: start-up, compiling the first programs, writing)"
        )
        for p, r in zip(front["front"], front.get("random_search", {}).get("points", [{}] * a.front)):
            tuned = (
                f"rms_error {p['rms_error']:.4g} worst peak {p['peak_torque_worst']:.4g}"
                if p.get("gains")
                else "no design"
            )
            rs = (
                f"rms_error {r['rms_error']:.4g} worst peak {r['peak_torque_worst']:.4g}"
                if r.get("gains")
                else "no design"
            )
            print(f"  peak <= {p['peak_torque_max']:8.4g}: tuned {tuned}; random search {rs}")
    if "tpe" in a.parts:
        from optuna_study import optuna_search

        rec = json.loads((runs / "two_link_goal" / "tune.json").read_text())
        free = 6 - len(rec["config"]["freeze"])
        budget = rec["training"]["evaluations"] * (1 + free)
        study = optuna_search([f"tune.peak_torque_max={limit}"], budget, a.seed)
        got = _heldout([], {"tpe": study["gains"]})["tpe"]
        tuned = (rec.get("tuned") or {}).get("heldout")
        out["tpe"] = {
            "trials": budget,
            "wall_s": study["wall_s"],
            "value": study["value"],
            "feasible_on_training": study["record"]["feasible"],
            "gains": list(map(float, study["gains"])),
            "heldout": got,
            "values": study["values"],
        }
        print(
            f"\nOptuna TPE under peak torque <= {limit:.4g} Nm: {budget} trials (the goal run's "
            f"{rec['training']['evaluations']} evaluations x {1 + free}) in {study['wall_s']:.0f} s; best trial "
            f"{'meets' if study['record']['feasible'] else 'MISSES'} the goal on the training draws"
        )
        print(
            f"  held out: mean RMS error {got['rms_error']:.4g} rad ({base['rms_error'] / got['rms_error']:.2f}x lower "
            f"than the paper gains'), worst peak torque {got['peak_torque_worst']:.4g} Nm "
            f"({'within' if got['peak_torque_worst'] <= limit else 'OVER'} the limit)"
            + (
                f"; the tuner's design: {tuned['rms_error']:.4g} rad ({base['rms_error'] / tuned['rms_error']:.2f}x), "
                f"worst peak {tuned['peak_torque_worst']:.4g} Nm"
                if tuned
                else ""
            )
        )
    if "reach" in a.parts:
        out["reach"] = _reach(a, limit, base)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
