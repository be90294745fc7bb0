"""Layout and compile choices of the engine, each measured beside its alternative in the same process.

    python benchmarks/layout.py [--parts tile rerun emitters] [--members 2048] [--reruns 192]
                                [--tangent-members 128] [--t-end 2]

tile: ``sim.engine.CPU_TILE`` (members per CPU device and compiled call) at 256, 128 and 64
    on the same Monte-Carlo batch (two_link, both CPU devices), each compiled before it is timed.
rerun: what a sweep's grouping of chunks buys the verification: ``--reruns`` members at a
    quarter of the accuracy step (the re-run step) as one batch and as two halves (two chunks
    verified apart), compiled before they are timed.
emitters: ``sim.compiler.OPTIONS`` (XLA:CPU's classic elemental emitter) against XLA's default
    fusion emitters, for the engine's forward run (``--members`` Monte-Carlo members through
    ``Engine.run``, both CPU devices) and the tuner's forward sensitivities (six log-gains,
    ``--tangent-members`` members through ``tune.sensitivity.sensitivity_fn``); the numbers of
    the two compilations are compared too.

Prints wall and CPU seconds per run; every configuration runs twice, alternating, so drift in
the machine's speed shows as a difference between the two rounds.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def _timed(fn) -> tuple[float, float]:
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="*", default=["tile", "rerun", "emitters"], choices=["tile", "rerun", "emitters"])
    ap.add_argument("--members", type=int, default=2048)
    ap.add_argument("--reruns", type=int, default=192)
    ap.add_argument("--tangent-members", type=int, default=128)
    ap.add_argument("--t-end", type=float, default=2.0)
    a = ap.parse_args()  # before configuring JAX: --help and bad arguments start nothing

    import jax

    import fjtune

    fjtune.configure()
    from fjtune.sim import engine as sim
    from fjtune.sim.montecarlo import draw

    cfg = fjtune.config.load_config("two_link", f"sim.t_end={a.t_end}")
    problem = fjtune.config.problem_from(cfg)
    engine = sim.Engine(problem.robot, problem.controller, problem.settings)
    draws = lambda n: draw(problem.params, cfg.montecarlo, cfg.seed, np.arange(n))
    print(
        f"# {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
        f"{jax.device_count()} CPU devices, {time.strftime('%Y-%m-%d %H:%M')}, load average "
        f"{os.getloadavg()[0]:.1f}; two_link, {a.t_end:g} s, float64",
        flush=True,
    )

    if "tile" in a.parts:
        params, dt = draws(a.members), problem.settings.dt
        print(f"\ntile: {a.members} Monte-Carlo members at dt = {dt:g} s", flush=True)
        kept = sim.CPU_TILE
        try:
            for tile in (256, 128, 64) * 2:
                sim.CPU_TILE = tile
                engine.run(params, dt)  # compile
                wall, cpu = _timed(lambda: engine.run(params, dt))
                print(
                    f"  CPU_TILE {tile:4d}: wall {wall:6.2f} s  cpu {cpu:6.2f} s  "
                    f"{a.members * problem.settings.n_steps / wall:.3g} trajectory-steps/s",
                    flush=True,
                )
        finally:
            sim.CPU_TILE = kept

    if "rerun" in a.parts:
        params, dt = draws(a.reruns), problem.settings.dt / 4
        take = lambda idx: jax.tree.map(lambda x: x[idx], params)
        ways = {"one batch": [np.arange(a.reruns)], "two halves": np.array_split(np.arange(a.reruns), 2)}
        print(
            f"\nrerun: {a.reruns} members at dt = {dt:g} s (the re-run step), Jacobians along the run as "
            f"verification asks",
            flush=True,
        )
        for parts in ways.values():  # compile
            for idx in parts:
                engine.run(take(idx), dt, jac_points=problem.step.jac_points)
        for _ in range(2):
            for label, parts in ways.items():
                wall, cpu = _timed(
                    lambda: [engine.run(take(idx), dt, jac_points=problem.step.jac_points) for idx in parts]  # noqa: B023 called within the iteration
                )
                print(f"  {label:10s}: wall {wall:6.2f} s  cpu {cpu:6.2f} s", flush=True)

    if "emitters" in a.parts:
        emitters(a, problem, engine, draws(a.members), draws(a.tangent_members))


def emitters(a, problem, engine, params, train) -> None:
    from fjtune.sim import compiler, forward, tangent
    from fjtune.sim import engine as sim
    from fjtune.tune import sensitivity

    print(
        f"\nemitters: forward run of {a.members} Monte-Carlo members; forward sensitivities (six log-gains) "
        f"of {a.tangent_members}",
        flush=True,
    )
    # The engine's two launches under each option set (module globals, looked up at each call).
    both = lambda jitted: compiler.Program(full=jitted, quick=jitted)  # one option set at every work
    programs = {
        label: (
            both(compiler.top_level(forward.run, options=opts, static_argnames=forward.RUN_STATIC)),
            both(compiler.top_level(tangent.run, options=opts, static_argnames=tangent.STATIC)),
        )
        for label, opts in (("classic emitter (OPTIONS)", compiler.OPTIONS), ("fusion emitters (XLA's default)", None))
    }
    sens = sensitivity.sensitivity_fn(
        problem.robot, problem.controller, problem.settings, train, tuple(range(6)), a.tangent_members
    )
    theta = np.log(np.asarray(problem.params.gains))
    forward_run = lambda: engine.run(params, problem.settings.dt)[0]
    kept = sim._run, sensitivity._tangent_run
    outs = {}
    try:
        for label, launches in programs.items():
            sim._run, sensitivity._tangent_run = launches
            outs[label] = forward_run(), sens(theta)  # compile
        for _ in range(2):
            for label, launches in programs.items():
                sim._run, sensitivity._tangent_run = launches
                wf, cf = _timed(forward_run)
                ws, cs = _timed(lambda: sens(theta))
                print(
                    f"  {label:32s} forward: wall {wf:6.2f} s cpu {cf:6.2f} s   sensitivities: wall {ws:6.2f} s "
                    f"cpu {cs:6.2f} s",
                    flush=True,
                )
    finally:
        sim._run, sensitivity._tangent_run = kept
    (f0, s0), (f1, s1) = outs.values()
    rel = lambda x, y: float(np.nanmax(np.abs(x - y) / np.maximum(np.abs(y), 1e-300)))
    print(
        f"  largest relative difference: forward measures {max(rel(f0[k], f1[k]) for k in ('rms_error', 'peak_torque')):.1e}, "
        f"sensitivities {max(rel(getattr(s0, k), getattr(s1, k)) for k in ('d_rms_error', 'd_smooth_peak')):.1e}",
        flush=True,
    )


if __name__ == "__main__":
    main()
