"""Benchmark: a Monte-Carlo sweep of two_link from the command line to all files written.

    python benchmarks/sweep.py                 # 10,000 samples, 20 s at dt = 1 ms
    python benchmarks/sweep.py --seeds 1000 --t-end 5 --devices 2 --keep results/runs/bench

Runs ``python -m fjtune sweep`` as a subprocess (a fresh store, so every chunk is computed) once
per CPU device count, one device being the baseline, and prints the wall time and the engine's
share of it, from the run's sweep.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def sweep(args, devices: int) -> tuple[float, dict]:
    """(wall time, sweep.json) of one run of the sweep verb on ``devices`` CPU devices."""
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep / f"devices{devices}" if args.keep else Path(tmp) / "run"
        cmd = [sys.executable, "-m", "fjtune", "sweep", "+experiment=two_link", "sweep=montecarlo",
               f"sweep.seeds={args.seeds}", f"sim.t_end={args.t_end}", f"sim.dt={args.dt}",
               f"sweep.store={Path(tmp) / 'store'}", f"hydra.run.dir={out}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=REPO, check=True, env={**os.environ, "FJTUNE_CPU_DEVICES": str(devices)})
        wall = time.perf_counter() - t0
        return wall, json.loads((out / "sweep.json").read_text())


def main() -> None:
    import fjtune

    # This process only launches the command line (which configures itself); configuring it
    # too keeps every benchmark's setup the same, and changes nothing the children inherit.
    fjtune.configure()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10_000)
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--devices", type=int, nargs="*", default=sorted({1, len(os.sched_getaffinity(0))}),
                    help="CPU device counts to run (FJTUNE_CPU_DEVICES); default: 1 (the baseline) and one per core")
    ap.add_argument("--keep", type=Path, default=None, help="directory to keep the runs in (default: a temporary one)")
    args = ap.parse_args()
    print(f"# fjtune sweep benchmark: {platform.processor() or platform.machine()}, "
          f"{len(os.sched_getaffinity(0))} cores, {time.strftime('%Y-%m-%d %H:%M')}", flush=True)
    rows = []
    for devices in args.devices:
        wall, rec = sweep(args, devices)
        t = rec["timings"]
        engine, compile_ = t["engine_s"], t["engine_compile_s"]
        rows.append((devices, wall, rec))
        print(f"\n{rec['samples']} samples of two_link, {args.t_end:g} s at dt={args.dt:g}, "
              f"{rec['devices']} {rec['backend']} device(s), chunks of {rec['chunks']['size']}:")
        print(f"  wall {wall:.1f} s (command line to all files written); verb {t['total_s']:.1f} s")
        print(f"  engine {engine:.1f} s = {100 * engine / wall:.0f}% of wall "
              f"(compile {compile_:.1f} s, run {t['engine_run_s']:.1f} s, "
              f"{rec['samples'] / max(t['engine_run_s'], 1e-9):.0f} samples/s)")
        print(f"  drawing {t.get('draw_s', 0):.1f} s, tables {t.get('write_s', 0):.1f} s, "
              f"figures {t.get('figures_s', 0):.1f} s", flush=True)
    if len(rows) > 1:
        base = rows[0][1]
        print("\ndevices  wall s  vs " + f"{rows[0][0]} device(s)")
        for devices, wall, _ in rows:
            print(f"{devices:>7} {wall:>7.1f}  {base / wall:.2f}x")


if __name__ == "__main__":
    main()
