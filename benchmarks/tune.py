"""Benchmark of gradient-based gain tuning on Example 4.2 (two links, dt = 1 ms, float64).

    python benchmarks/tune.py                                  # every part (long on 2 cores)
    python benchmarks/tune.py --parts grad naive               # only the gradient measurements
    python benchmarks/tune.py --parts tune --steps 20 --train 4

Parts; each runs in a fresh subprocess with an empty compilation cache, so that compile times
and peak memory are its own:

  grad      forward run vs the gradient w.r.t. the six gains by both tune.gradient modes (the
            hand-written forward sensitivities, jax.jacfwd of the forward scan), for --batch
            Monte-Carlo members over --t-end s: run time and peak RSS during the run
            (targets: gradient <= 3x the time and <= 2x the memory of the forward run)
  naive     the same three at --naive-batch members over --naive-t-end s. jax.grad (reverse
            mode) of the forward run is no longer measured: the run's length is data and its
            loops are while loops, which reverse mode does not differentiate (it was 28.9x
            the forward run: docs/performance.md)
  tune      --steps tuning steps (no early stop) on --train members over --t-end s (target:
            100 steps in <= 5 min), then random search and Optuna's TPE (the command line's
            hydra/sweeper=fjtune_optuna multirun of tune.mode=evaluate) over the same log-gain
            box at equal budget in forward runs (evaluations x (1 + free gains); the
            gradient/forward time ratio measured on the training batch is printed beside it),
            and the paper's, the tuned, the random-search and the Optuna gains on --heldout
            held-out members
  tradeoff  tuning runs (--tradeoff-steps each) for every torque weight in --weights: held-out
            RMS-error and RMS-torque ratios against the paper's gains

Results are printed side by side and written to --out as JSON. Beside wall time, "cpu s" is
the process's CPU time: on a shared machine the wall time grows with the other jobs' load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from optuna_study import optuna_search

REPO = Path(__file__).resolve().parent.parent
PARTS = ("grad", "naive", "tune", "tradeoff")


class PeakRSS:
    """Peak resident memory while the block runs, sampled every 5 ms from /proc (ru_maxrss
    would report the compiler's peak, which is not the run's)."""

    def __enter__(self):
        self.before = self.peak = _rss_mb()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _rss_mb())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_mb())


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _problem(batch: int, t_end: float, extra=()):
    import numpy as np

    import fjtune
    from fjtune.sim.montecarlo import draw

    cfg = fjtune.config.load_config("two_link", f"sim.t_end={t_end}", *extra)
    problem = fjtune.config.problem_from(cfg)
    cfg, robot, kind, base, settings = (
        cfg,
        problem.robot,
        problem.controller,
        problem.params,
        problem.settings,
    )
    params = draw(base, cfg.montecarlo, cfg.seed, np.arange(batch))
    return cfg, robot, kind, base, settings, params


def _timed(compile_fn, run_fn) -> dict:
    import jax

    t0 = time.perf_counter()
    compiled = compile_fn()
    t1 = time.perf_counter()
    with PeakRSS() as mem:
        t2, c2 = time.perf_counter(), time.process_time()
        jax.block_until_ready(run_fn(compiled))
        t3, c3 = time.perf_counter(), time.process_time()
    return {
        "compile_s": t1 - t0,
        "run_s": t3 - t2,
        "cpu_s": c3 - c2,
        "rss_before_mb": mem.before,
        "rss_peak_mb": mem.peak,
    }


# ---- measurements (each in its own process) ------------------------------------------------


def measure(kind: str, batch: int, t_end: float) -> dict:
    """One of forward / sensitivity / jacfwd on the same batch, the engine's own programs, laid
    out as the tuner lays out a chunk (members sharing their delays, split over the devices)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from fjtune.sim import compiler, forward, shard, tangent
    from fjtune.sim.engine import Engine, _reference_rows
    from fjtune.sim.params import with_gains
    from fjtune.tune.sensitivity import GRADIENTS, log_gains_setter

    _, robot, kind_, base, settings, params = _problem(batch, t_end)
    params = jax.tree.map(lambda a: np.asarray(a, np.float64), with_gains(params, base.gains))
    stepper = Engine(robot, kind_, settings).stepper(settings.dt)
    rows, idx = _reference_rows(params)
    params, rows = shard.place(params, rows)
    idx = None if idx is None else shard.place(idx)[0]
    theta = jnp.log(jnp.asarray(base.gains))
    free = tuple(range(6))
    set_gains = log_gains_setter(free)

    # The engine's own compile options: an outer jit's options are the ones XLA sees.
    jit = compiler.top_level
    args = (params, rows, idx, theta)
    if kind == "forward":
        run = jit(lambda p, r, i, th: forward.run(stepper, p, r, i, shared_delays=True)[0])
    elif kind == "sensitivity":
        run = jit(lambda p, r, i, th: tangent.run(stepper, p, r, i, th, shared_delays=True, param_fn=set_gains))
    elif kind == "jacfwd":
        jacfwd = GRADIENTS["jacfwd"].__wrapped__  # the function under the engine's own top-level jit
        run = jit(lambda p, r, i, th: jacfwd(stepper, p, r, i, th, True, free))
    else:
        raise ValueError(kind)
    r = _timed(lambda: run.lower(*args).compile(), lambda c: c(*args))
    return {"kind": kind, "batch": batch, "t_end": t_end, **r}


def _gradient(a) -> list[str]:
    return [f"tune.gradient={a.gradient}"] if a.gradient else []


def tuning(a) -> dict:
    """Tuning, random search and Optuna's TPE at equal budget, and the held-out evaluation of all."""
    import dataclasses

    import numpy as np

    from fjtune.sim.montecarlo import draw
    from fjtune.sim.params import with_gains
    from fjtune.sim.simulate import simulate
    from fjtune.tune import tune
    from fjtune.tune.baseline import random_search
    from fjtune.tune.evaluation import heldout_runs
    from fjtune.tune.from_config import tuning_from

    cfg, robot, kind, base, settings, train = _problem(a.train, a.t_end, _gradient(a))
    held = draw(base, cfg.montecarlo, cfg.seed, np.arange(cfg.tune.heldout_start, cfg.tune.heldout_start + a.heldout))
    conf = dataclasses.replace(cfg.tune, steps=a.steps, patience=a.steps + 1)  # time every step
    t0 = time.perf_counter()
    start = np.asarray(train.gains[0], float)
    tune(robot, train, tuning_from(conf, start, steps=1), settings=settings, controller=kind)
    warm = time.perf_counter() - t0  # compile and one evaluation
    t0, c0 = time.perf_counter(), time.process_time()
    res = tune(robot, train, tuning_from(conf, start), settings=settings, controller=kind, progress=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    evals = len(res.descent.costs)

    # The gradient/forward time ratio on this very batch, for the record.
    fwd = lambda p: simulate(robot, p, controller=kind, settings=settings).metrics
    start = with_gains(train, res.start)
    fwd(start)
    t0 = time.perf_counter()
    fwd(start)
    forward_s = time.perf_counter() - t0
    ratio = (wall / evals) / forward_s
    # Both gradient-free baselines get the tuner's budget in forward runs: each of its evaluations
    # carries 1 + m tangent directions (the rule of tune.front's random search and of
    # hydra/sweeper=fjtune_optuna's n_trials); more than the wall-time ratio grants them.
    budget = evals * (1 + len(res.space.free))
    t0 = time.perf_counter()
    cloud = random_search(robot, kind, settings, train, res.space, res.objective, budget, seed=a.seed)
    random_s = time.perf_counter() - t0
    best = int(np.argmin(cloud.cost))
    optuna = optuna_search([f"sim.t_end={a.t_end}", f"tune.train_seeds={a.train}"], budget, a.seed)
    gains = {"paper": res.start, "tuned": res.gains, "random": cloud.gains[best], "optuna": optuna["gains"]}
    heldout, _, _ = heldout_runs(robot, kind, settings, base, held, gains)
    tuned_cost = res.descent.cost
    reached = lambda costs: next((i + 1 for i, c in enumerate(costs) if c <= tuned_cost), None)
    return {
        "train": a.train,
        "heldout": a.heldout,
        "t_end": a.t_end,
        "steps": a.steps,
        "evaluations": evals,
        "warmup_s": warm,
        "wall_s": wall,
        "cpu_s": cpu,
        "per_step_s": wall / evals,
        "forward_s": forward_s,
        "grad_forward_ratio": ratio,
        "time_matched_candidates": math.ceil(evals * ratio),
        "random_candidates": budget,
        "random_s": random_s,
        "optuna_trials": budget,
        "optuna_s": optuna["wall_s"],
        "train_cost": {
            "start": float(res.descent.costs[0]),
            "tuned": tuned_cost,
            "random": float(cloud.cost[best]),
            "optuna": optuna["value"],
        },
        "reached_tuned_cost_at": {"random": reached(cloud.cost), "optuna": reached(optuna["values"])},
        "optuna_values": optuna["values"],
        "skipped": res.descent.skipped,
        "gains": {k: list(map(float, v)) for k, v in gains.items()},
        "results": heldout,
    }


def tradeoff(a) -> dict:
    import dataclasses

    import numpy as np

    from fjtune.sim.montecarlo import draw
    from fjtune.tune import tune
    from fjtune.tune.evaluation import heldout_runs
    from fjtune.tune.from_config import tuning_from

    cfg, robot, kind, base, settings, train = _problem(a.train, a.t_end, _gradient(a))
    held = draw(base, cfg.montecarlo, cfg.seed, np.arange(cfg.tune.heldout_start, cfg.tune.heldout_start + a.heldout))
    rows = []
    for w in a.weights:
        conf = dataclasses.replace(cfg.tune, steps=a.tradeoff_steps, torque_weight=w)
        res = tune(
            robot, train, tuning_from(conf, np.asarray(train.gains[0], float)), settings=settings, controller=kind
        )
        h, _, _ = heldout_runs(robot, kind, settings, base, held, {"paper": res.start, "tuned": res.gains})
        rows.append(
            {
                "torque_weight": w,
                "evaluations": len(res.descent.costs),
                "gains": list(map(float, res.gains)),
                "rms_error_ratio": h["paper"]["rms_error"] / h["tuned"]["rms_error"],
                "rms_torque_ratio": h["tuned"]["rms_torque"] / h["paper"]["rms_torque"],
                "peak_torque_ratio": h["tuned"]["peak_torque"] / h["paper"]["peak_torque"],
                "failure_rate": h["tuned"]["failure_rate"],
                "heldout": h,
            }
        )
    return {"steps": a.tradeoff_steps, "rows": rows}


# ---- the parent: run the parts, print side by side -----------------------------------------


def _child(args: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache}  # cold: compile times are real
        p = subprocess.run([sys.executable, __file__, *args], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    if p.returncode:
        raise SystemExit(f"benchmark child {args} failed ({p.returncode})")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _row(name: str, r: dict, ref: dict | None = None) -> str:
    inc = r["rss_peak_mb"] - r["rss_before_mb"]
    s = (
        f"  {name:<28}{r['run_s']:>9.2f}{r.get('cpu_s', math.nan):>8.1f}{r['compile_s']:>11.1f}"
        f"{r['rss_peak_mb']:>10.0f}{inc:>10.0f}"
    )
    if ref is not None:
        s += (
            f"{r['run_s'] / ref['run_s']:>9.2f}x{r['rss_peak_mb'] / ref['rss_peak_mb']:>7.2f}x"
            f"{inc / max(ref['rss_peak_mb'] - ref['rss_before_mb'], 1e-9):>7.2f}x"
        )
    return s


HEADER = (
    f"  {'':<28}{'run s':>9}{'cpu s':>8}{'compile s':>11}{'peak MB':>10}{'+run MB':>10}"
    f"{'time':>10}{'peak':>8}{'+run':>8}"
)


def main() -> None:
    import fjtune

    fjtune.configure()  # the command line's settings: one CPU device per core, float64, .cache/jax
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="*", default=list(PARTS), choices=PARTS)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--naive-batch", type=int, default=16)
    ap.add_argument("--naive-t-end", type=float, default=2.0)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--train", type=int, default=8)
    ap.add_argument("--heldout", type=int, default=64)
    ap.add_argument("--weights", type=float, nargs="*", default=[0.0, 2.0, 8.0])
    ap.add_argument("--tradeoff-steps", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gradient", help="tune.gradient of the tune and tradeoff parts (default: the config's)")
    ap.add_argument(
        "--out",
        type=Path,
        help="the JSON record (default: results/benchmarks/tune.json for every part, "
        "tune_PART_....json for some, so a partial run keeps the others' record)",
    )
    ap.add_argument("--one", nargs="*", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.out is None:
        name = "tune" if set(a.parts) == set(PARTS) else "_".join(["tune", *a.parts])
        a.out = REPO / "results" / "benchmarks" / f"{name}.json"
    if a.one is not None:
        kind = a.one[0]
        out = (
            tuning(a)
            if kind == "tune"
            else tradeoff(a)
            if kind == "tradeoff"
            else measure(kind, int(a.one[1]), float(a.one[2]))
        )
        print(json.dumps(out))
        return

    common = [
        "--t-end",
        str(a.t_end),
        "--train",
        str(a.train),
        "--heldout",
        str(a.heldout),
        "--steps",
        str(a.steps),
        "--seed",
        str(a.seed),
        "--tradeoff-steps",
        str(a.tradeoff_steps),
        "--weights",
        *map(str, a.weights),
        *(["--gradient", a.gradient] if a.gradient else []),
    ]
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average": os.getloadavg(),
    }
    print(
        f"# fjtune tuning benchmark: two_link, dt = 1 ms, float64; {results['machine']}, {results['date']}, "
        f"load average {results['load_average'][0]:.1f}",
        flush=True,
    )

    def save():
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(results, indent=1))

    if "grad" in a.parts:
        print(
            f"\ngradient w.r.t. the six gains, {a.batch} Monte-Carlo members, {a.t_end:g} s "
            f"(targets: time <= 3x, memory <= 2x the forward run)\n{HEADER}",
            flush=True,
        )
        fwd = _child(["--one", "forward", str(a.batch), str(a.t_end)])
        print(_row("forward run", fwd), flush=True)
        sen = _child(["--one", "sensitivity", str(a.batch), str(a.t_end)])
        print(_row("forward sensitivities", sen, fwd), flush=True)
        jac = _child(["--one", "jacfwd", str(a.batch), str(a.t_end)])
        print(_row("jax.jacfwd of the scan", jac, fwd), flush=True)
        results["grad"] = {"forward": fwd, "sensitivity": sen, "jacfwd": jac}
        save()
    if "naive" in a.parts:
        nb, nt = str(a.naive_batch), str(a.naive_t_end)
        print(f"\nnaive autodiff through the forward scan, {nb} members, {nt} s\n{HEADER}", flush=True)
        rows = {}
        for k, label in (
            ("forward", "forward run"),
            ("sensitivity", "forward sensitivities"),
            ("jacfwd", "jax.jacfwd of the scan"),
        ):
            rows[k] = _child(["--one", k, nb, nt])
            print(_row(label, rows[k], None if k == "forward" else rows["forward"]), flush=True)
        results["naive"] = rows
        save()
    if "tune" in a.parts:
        print(f"\ntuning: {a.steps} steps on {a.train} members, {a.t_end:g} s (target: 100 steps <= 300 s)", flush=True)
        r = _child(["--one", "tune", *common])
        results["tune"] = r
        save()
        print(
            f"  {r['evaluations']} evaluations in {r['wall_s']:.0f} s, {r.get('cpu_s', math.nan):.0f} CPU-s "
            f"({r['per_step_s']:.2f} s/step; "
            f"{r['per_step_s'] * 100:.0f} s per 100 steps = {r['per_step_s'] * 100 / 300:.2f}x the target), "
            f"+{r['warmup_s']:.0f} s compile and first evaluation; {r['skipped']} skipped"
        )
        print(
            f"  a training forward run: {r['forward_s']:.2f} s; gradient/forward = {r['grad_forward_ratio']:.2f} "
            f"(a time-matched budget: {r['time_matched_candidates']} forward runs)"
        )
        print(
            f"  budget {r['random_candidates']} forward runs = {r['evaluations']} evaluations x (1 + free gains): "
            f"random search in {r['random_s']:.0f} s, Optuna TPE (hydra/sweeper=fjtune_optuna, "
            f"through the command line) in {r['optuna_s']:.0f} s"
        )
        tc, at = r["train_cost"], r["reached_tuned_cost_at"]
        print(
            f"  training cost: start {tc['start']:.4g}, tuned {tc['tuned']:.4g}, random search {tc['random']:.4g}, "
            f"Optuna {tc['optuna']:.4g}; first candidate at or below the tuned cost: random "
            f"{at['random'] or 'none'}, Optuna {at['optuna'] or 'none'}"
        )
        print(f"  held out ({a.heldout} members, mean)   {'paper':>10}{'tuned':>10}{'random':>10}{'optuna':>10}")
        h = r["results"]
        for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "failure_rate"):
            print(
                f"  {k:<34}{h['paper'][k]:>10.4g}{h['tuned'][k]:>10.4g}{h['random'][k]:>10.4g}{h['optuna'][k]:>10.4g}"
            )
        for k in ("tuned", "random", "optuna"):
            print(
                f"  {k}: rms_error paper/{k} = {h['paper']['rms_error'] / h[k]['rms_error']:.2f}x, "
                f"rms_torque {k}/paper = {h[k]['rms_torque'] / h['paper']['rms_torque']:.2f}x "
                f"(target >= 3x at <= 1.5x)"
            )
        print(
            "  gains (k1 k2 k01 k3 k4 k02): "
            + "; ".join(f"{k} " + " ".join(f"{g:.4g}" for g in v) for k, v in r["gains"].items()),
            flush=True,
        )
    if "tradeoff" in a.parts:
        print(f"\ntrade-off over the torque weight ({a.tradeoff_steps} steps each, {a.train} members)", flush=True)
        r = _child(["--one", "tradeoff", *common])
        results["tradeoff"] = r
        save()
        print(
            f"  {'weight':>8}{'rms_error paper/tuned':>23}{'rms_torque tuned/paper':>24}{'peak torque':>13}{'failures':>10}"
        )
        for row in r["rows"]:
            print(
                f"  {row['torque_weight']:>8g}{row['rms_error_ratio']:>22.2f}x{row['rms_torque_ratio']:>23.2f}x"
                f"{row['peak_torque_ratio']:>12.2f}x{row['failure_rate']:>10.3f}"
            )
    print(f"\n-> {a.out}")


if __name__ == "__main__":
    main()
