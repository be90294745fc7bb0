"""Engine throughput on Example 4.2 (two links, 20 s at dt = 1 ms, float64), each row beside
the baseline engine (commit 946fe82: vmap of a per-member scan, see benchmarks/baseline.py)
measured in the same run, and a numba loop.

    python benchmarks/simulate.py [--batches 1 256 1024 4096] [--montecarlo 1024 4096] [--t-end 20]
                                  [--no-baseline] [--kernels] [--dtype float32]
    python benchmarks/simulate.py --robots [two_link planar_3link planar_3link_expressions panda]
                                  [--montecarlo 256 1024] [--t-end 1]

Members differ in their gains (--batches: one perturbation) or are Monte-Carlo draws
(--montecarlo: every member's perturbation its own, as in a robustness study). Each batch size
runs in a fresh subprocess so compile time and peak memory are its own. Prints
trajectory-steps per second, ms per trajectory, compile time, peak RSS, the baseline engine's
throughput and the speed-up over it, and the numba loop's figures. ``--kernels`` adds each row
run with ``FJTUNE_WHOLE_LOOPS=0`` (today's engine, its time loop as separate kernels: as before
the whole loops of 12-17 evening), in the same run.

``--robots``: instead, the robots side by side, Monte-Carlo batches of each (``--montecarlo``)
over ``--t-end`` seconds of its experiment: ``two_link`` (Example 4.2), ``planar_3link`` (its
shipped spec, a Newton-Euler chain), ``planar_3link_expressions`` (the same arm as SymPy-expanded
expressions, tests/data/planar_3link_expressions.yaml), ``panda`` (n = 7, conf/experiment/panda.yaml). Each robot
runs in a fresh subprocess with an empty compilation cache, its batches in turn: a batch's first
run, less its second, is its compile (tracing and XLA; a later batch compiles only the start's
points and Jacobians again, which take the whole batch's shape), the second its steady
throughput. Each row ends with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# name: (experiment, overrides, form of M and G)
ROBOTS = {
    "two_link": ("two_link", (), "expressions"),
    "planar_3link": ("planar_3link", (), "chain (Newton-Euler)"),
    "planar_3link_expressions": (
        "planar_3link",
        (f"plant.robot={HERE.parent / 'tests' / 'data' / 'planar_3link_expressions.yaml'}",),
        "expressions (SymPy)",
    ),
    "panda": ("panda", (), "chain (Newton-Euler, URDF)"),
}


def engine(batch: int, t_end: float, dtype: str, members: str, name: str = "two_link") -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import fjtune
    from fjtune.sim.montecarlo import draw
    from fjtune.sim.simulate import simulate

    experiment, overrides, _ = ROBOTS[name]
    cfg = fjtune.config.load_config(experiment, f"sim.t_end={t_end}", *overrides)
    problem = fjtune.config.problem_from(cfg)
    cfg, robot, controller, params, settings = (
        cfg,
        problem.robot,
        problem.controller,
        problem.params,
        problem.settings,
    )
    if members == "gains":  # distinct gains, one perturbation: one time signature
        rng = jax.random.uniform(jax.random.PRNGKey(0), (batch,), minval=0.8, maxval=1.2)
        batch_params = problem.batch(batch)
        batch_params = batch_params.replace(gains=batch_params.gains * rng[:, None])
    else:  # Monte-Carlo draws: every member's perturbation its own
        batch_params = draw(params, cfg.montecarlo, cfg.seed, np.arange(batch))
    kw = dict(controller=controller, settings=settings, dtype=getattr(jnp, dtype))
    t0 = time.perf_counter()
    simulate(robot, batch_params, **kw)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = simulate(robot, batch_params, **kw)
    run = time.perf_counter() - t0
    steps = batch * settings.n_steps
    return {
        "robot": name,
        "n": robot_n(problem),
        "batch": batch,
        "members": members,
        "run_s": run,
        "compile_s": first - run,
        "steps_per_s": steps / run,
        "peak_rss_mb": _peak_rss_mb(),
        "ok": int(fjtune.Status.is_ok(res.metrics.status).sum()),
        "load": os.getloadavg()[0],
    }


def robot_n(problem) -> int:
    return int(problem.params.x0.shape[0]) // 4


def robots(names: list[str], batches: list[int], t_end: float, dtype: str, numba: dict) -> None:
    """The robots side by side: one fresh subprocess and empty compilation cache per robot."""
    import tempfile

    print(
        f"{'robot':>18} {'n':>2} {'form':>27} {'batch':>6} {'traj-steps/s':>13} {'run s':>7} "
        f"{'compile s':>10} {'peak RSS MB':>12} {'ok':>5} {'vs numba':>9} {'load':>5}"
    )
    for name in names:
        with tempfile.TemporaryDirectory(prefix="fjtune-bench-cache-") as cache:
            env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache}
            cmd = [sys.executable, __file__, "--t-end", str(t_end), "--dtype", dtype, "--robot", name]
            proc = subprocess.Popen(
                [*cmd, "--one-batches", *map(str, batches)], stdout=subprocess.PIPE, text=True, env=env
            )
            for line in proc.stdout:  # one JSON line per batch, as each is measured
                if not line.startswith("{"):
                    continue
                r = json.loads(line)
                print(
                    f"{name:>18} {r['n']:>2} {ROBOTS[name][2]:>27} {r['batch']:>6} {r['steps_per_s']:>13.3g} "
                    f"{r['run_s']:>7.2f} {r['compile_s']:>10.1f} {r['peak_rss_mb']:>12.0f} {r['ok']:>5} "
                    f"{r['steps_per_s'] / numba['steps_per_s']:>8.2g}x {r['load']:>5.2f}",
                    flush=True,
                )
            if proc.wait():
                print(f"{name:>18} failed (exit {proc.returncode})", flush=True)


def baseline(t_end: float) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(HERE))
    from numba_baseline import simulate_one

    import fjtune
    from fjtune.model.reference import reference_sample

    problem = fjtune.load("two_link", f"sim.t_end={t_end}")
    robot, p, s = problem.robot, problem.params, problem.settings
    t0 = time.perf_counter()
    sample = jax.jit(jax.vmap(lambda t: reference_sample(robot.plant, p.ref, p.plant.theta0, t)))

    def table(ts):
        r = sample(jnp.asarray(ts))
        return np.stack(
            [np.asarray(r.qr), np.asarray(r.qr_d), np.asarray(r.F0), np.asarray(r.F0_d), np.asarray(r.F0_dd)], axis=1
        )

    k = np.arange(s.n_steps)
    F_half, F_end, F0 = table((k + 0.5) * s.dt), table((k + 1.0) * s.dt), table(np.zeros(1))[0]
    tab = time.perf_counter() - t0
    args = (
        np.asarray(p.gains),
        np.asarray(p.plant.tau),
        np.asarray(p.x0),
        np.zeros(4),
        F_half,
        F_end,
        F0,
        s.dt,
        s.n_steps,
        s.settle_time,
    )
    t0 = time.perf_counter()
    simulate_one(*args)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    rms, ub, peak = simulate_one(*args)
    run = time.perf_counter() - t0
    return {
        "run_s": run,
        "compile_s": first - run,
        "reference_table_s": tab,
        "steps_per_s": s.n_steps / run,
        "rms_error": rms,
        "ultimate_bound": ub,
        "peak_torque": peak,
    }


def main() -> None:
    import fjtune

    fjtune.configure()  # the command line's settings: one CPU device per core, float64, .cache/jax
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 256, 1024, 4096])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dtype", default="float64")
    ap.add_argument(
        "--montecarlo",
        type=int,
        nargs="*",
        default=[1024, 4096],
        help="batch sizes of Monte-Carlo draws (distinct perturbations), beside --batches",
    )
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline engine's rows")
    ap.add_argument("--kernels", action="store_true", help="each row also with FJTUNE_WHOLE_LOOPS=0")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--members", default="gains", help=argparse.SUPPRESS)
    ap.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument(
        "--robots",
        nargs="*",
        choices=list(ROBOTS),
        help="the robots side by side at the --montecarlo batches (default: all of them)",
    )
    ap.add_argument("--robot", default="two_link", help=argparse.SUPPRESS)
    ap.add_argument("--one-batches", type=int, nargs="*", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one_batches is not None:
        for b in a.one_batches:
            print(json.dumps(engine(b, a.t_end, a.dtype, "montecarlo", a.robot)), flush=True)
        return
    if a.one is not None:
        print(json.dumps(engine(a.one, a.t_end, a.dtype, a.members)))
        return
    if a.baseline:
        print(json.dumps(baseline(a.t_end)))
        return
    call = lambda *extra, env=None: json.loads(
        subprocess.run(
            [sys.executable, __file__, "--t-end", str(a.t_end), "--dtype", a.dtype, *extra],
            capture_output=True,
            text=True,
            check=True,
            env=env,
        )
        .stdout.strip()
        .splitlines()[-1]
    )
    what = "robots side by side, Monte-Carlo batches" if a.robots is not None else "Example 4.2"
    print(f"# fjtune engine benchmark: {what}, {a.t_end:g} s at dt = 1 ms, {a.dtype}")
    print(
        f"# {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, load average {os.getloadavg()[0]:.2f}"
    )
    base = call("--baseline")
    print(
        f"numba baseline (1 trajectory): {base['steps_per_s']:.3g} steps/s, {base['run_s'] * 1e3:.1f} ms "
        f"per trajectory (+{base['reference_table_s']:.2f} s reference table, {base['compile_s']:.1f} s compile)"
    )
    if a.robots is not None:
        robots(a.robots or list(ROBOTS), a.montecarlo, a.t_end, a.dtype, base)
        print(f"# {time.strftime('%H:%M')}, load average {os.getloadavg()[0]:.2f}")
        return
    print(
        f"{'members':>11} {'batch':>6} {'traj-steps/s':>13} {'ms/trajectory':>14} {'run s':>8} "
        f"{'compile s':>10} {'peak RSS MB':>12} {'vs numba':>9} {'baseline/s':>11} {'vs baseline':>12}"
        + (f" {'kernels/s':>10} {'vs kernels':>11}" if a.kernels else "")
    )
    sys.path.insert(0, str(HERE))
    from baseline import COMMIT, engine_baseline

    for members, batches in (("gains", a.batches), ("montecarlo", a.montecarlo)):
        for b in batches:
            r = call("--one", str(b), "--members", members)
            old = None if a.no_baseline or a.dtype != "float64" else engine_baseline(b, a.t_end, members)
            tail = (
                f"{old['steps_per_s']:>11.3g} {r['steps_per_s'] / old['steps_per_s']:>11.2f}x"
                if old
                else f"{'':>11} {'':>12}"
            )
            if a.kernels:
                k = call("--one", str(b), "--members", members, env={**os.environ, "FJTUNE_WHOLE_LOOPS": "0"})
                tail += f" {k['steps_per_s']:>10.3g} {r['steps_per_s'] / k['steps_per_s']:>10.2f}x"
            print(
                f"{members:>11} {b:>6} {r['steps_per_s']:>13.3g} {r['run_s'] / b * 1e3:>14.2f} {r['run_s']:>8.2f} "
                f"{r['compile_s']:>10.1f} {r['peak_rss_mb']:>12.0f} {r['steps_per_s'] / base['steps_per_s']:>8.2f}x "
                + tail,
                flush=True,
            )
    print(f"# baseline: the engine of commit {COMMIT} (vmap of a per-member scan), same machine, same run")


if __name__ == "__main__":
    main()
