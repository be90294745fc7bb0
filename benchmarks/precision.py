"""Where float32 (``sim.precision=float32``) is safe, and what it buys: the same Monte-Carlo
batch in float64 and float32, in one process, timed in turns, at a few gain scales.

    python benchmarks/precision.py [--example two_link] [--members 1024] [--t-end 5]
                                   [--scales 1 4 16] [--rounds 2]

Each scale's batch is the experiment's Monte-Carlo draws 0..members-1 with ``gains.scale`` set,
run through ``fjtune.simulate`` with the experiment's step control (auto steps) in both
precisions, both compiled before either is timed. Printed per scale: the throughput of each
(trajectory-steps per second, every round) and how far float32's numbers are from float64's:
members whose verdicts differ, the largest and median |difference| of the RMS tracking error in
rad (the paper cases' accuracy target is 1e-5 rad), and the largest relative difference of the
ultimate bound and the peak torque over the members ok in both. A verdict or a measure that
moves is float32's rounding showing through the controller's high gains: that scale is not safe
for float32.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def main() -> None:
    import fjtune

    fjtune.configure()  # the command line's settings: one CPU device per core, float64, .cache/jax
    import jax.numpy as jnp

    from fjtune.sim.montecarlo import draw

    ap = argparse.ArgumentParser()
    ap.add_argument("--example", default="two_link")
    ap.add_argument("--members", type=int, default=1024)
    ap.add_argument("--t-end", type=float, default=5.0)
    ap.add_argument("--scales", type=float, nargs="*", default=[1.0, 4.0, 16.0])
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    print(f"# float64 against float32: {a.example}, {a.members} Monte-Carlo draws, {a.t_end:g} s, auto steps")
    print(
        f"# {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
        f"{time.strftime('%Y-%m-%d %H:%M')}"
    )
    print(
        f"{'scale':>6} {'dt':>9} {'f64 steps/s':>12} {'f32 steps/s':>12} {'f32/f64':>8} {'verdicts differ':>16} "
        f"{'max |d rms| rad':>16} {'median':>9} {'ub rel':>9} {'peak rel':>9}"
    )
    for scale in a.scales:
        cfg = fjtune.config.load_config(a.example, f"sim.t_end={a.t_end}", f"gains.scale={scale}")
        problem = fjtune.config.problem_from(cfg)
        params = draw(problem.params, cfg.montecarlo, cfg.seed, np.arange(a.members))
        run = {
            name: (lambda d=dtype: fjtune.simulate(problem, params, dtype=d))  # noqa: B023 called within the iteration
            for name, dtype in (("f64", jnp.float64), ("f32", jnp.float32))
        }
        res = {name: f() for name, f in run.items()}  # compiles both
        times = {name: [] for name in run}
        for _ in range(a.rounds):
            for name, f in run.items():
                t0 = time.perf_counter()
                res[name] = f()
                times[name].append(time.perf_counter() - t0)
        m64, m32 = res["f64"].metrics, res["f32"].metrics
        steps = float(np.sum(a.t_end / m64.dt))  # every member's steps at its own step
        rate = {name: [steps / t for t in ts] for name, ts in times.items()}
        ok = fjtune.Status.is_ok(m64.status) & fjtune.Status.is_ok(m32.status)
        differ = int(np.sum(m64.status != m32.status))
        d_rms = np.abs(m64.rms_error - m32.rms_error)[ok]
        a64, a32 = m64.as_dict(), m32.as_dict()
        rel = lambda k: float(np.max(np.abs(a64[k] - a32[k])[ok] / np.abs(a64[k][ok]))) if ok.any() else float("nan")  # noqa: B023 called within the iteration
        fmt = lambda xs: "/".join(f"{x:.3g}" for x in xs)
        dts = sorted(set(np.round(m64.dt, 12)))
        print(
            f"{scale:>6g} {fmt(dts[:2]):>9} {fmt(rate['f64']):>12} {fmt(rate['f32']):>12} "
            f"{np.median(rate['f32']) / np.median(rate['f64']):>7.2f}x {differ:>8d} of {a.members:<5d} "
            f"{(d_rms.max() if d_rms.size else float('nan')):>16.2e} {(np.median(d_rms) if d_rms.size else float('nan')):>9.2e} "
            f"{rel('ultimate_bound'):>9.2e} {rel('peak_torque'):>9.2e}",
            flush=True,
        )


if __name__ == "__main__":
    main()
