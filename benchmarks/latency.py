"""Small jobs as a user runs them: wall time from process start to the files written, with an
empty compilation cache (cold) and again with the cache it left (warm).

    python benchmarks/latency.py [--jobs simulate sweep48 tune worst api1] [--repeat 1]
                                 [--profile] [--baseline VAR=VALUE] [--out results/benchmarks/latency.json]

Each job is a fresh ``python -m fjtune ...`` process (``api1``: one trajectory through the
Python API, warm, best of five calls, in a process of its own). Cold runs get a new empty
JAX_COMPILATION_CACHE_DIR; the warm run reuses it. ``--profile`` runs the cold job once more
with JAX_LOG_COMPILES=1 and sums, per compiled program, the time JAX logged for tracing,
lowering and XLA's compilation (what a cold job's time is made of). ``--baseline
FJTUNE_TRACE_CACHE=0`` runs every job also with that environment variable set, in turn with
the plain run, so that both are measured on the same machine in the same minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

SMALL = ("sim.t_end=5",)
JOBS = {
    "simulate": ["simulate", "+experiment=two_link"],
    "sweep48": ["sweep", "+experiment=two_link", "sweep.axes.0.num=3", "sweep.seeds=16", *SMALL],
    "tune": ["tune", "+experiment=two_link", "tune.steps=5", "tune.train_seeds=4", "tune.heldout_seeds=16", *SMALL],
    "worst": ["worst", "+experiment=two_link", "worst.budget=100", "worst.first_batch=32", *SMALL],
}

API1 = """
import time, fjtune
fjtune.configure()
problem = fjtune.load("two_link")
fjtune.simulate(problem)
best = min((lambda t0: (fjtune.simulate(problem), time.perf_counter() - t0)[1])(time.perf_counter()) for _ in range(5))
print(f"API1 {best:.6f}")
"""

# JAX_LOG_COMPILES lines: "Finished tracing + transforming run for pjit in 1.2 sec", "Finished
# jaxpr to MLIR module conversion jit(run) in 0.3 sec", "Finished XLA compilation of jit(run) in 5.1 sec"
_LOGGED = re.compile(
    r"Finished (tracing \+ transforming|jaxpr to MLIR module conversion|XLA compilation of) "
    r"(?:jit\()?([\w.<>-]+)\)?.* in ([0-9.eE+-]+) s"
)


def _run(args: list[str], cache: Path, outdir: Path, env_extra: dict | None = None) -> tuple[float, str]:
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache), **(env_extra or {}))
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "fjtune", *args, f"hydra.run.dir={outdir}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return wall, p.stderr


def _profile(stderr: str) -> dict:
    """Seconds per (program, phase) from JAX_LOG_COMPILES output."""
    out: dict = defaultdict(lambda: defaultdict(float))
    for phase, name, sec in _LOGGED.findall(stderr):
        key = {"tracing + transforming": "trace", "jaxpr to MLIR module conversion": "lower"}.get(phase, "compile")
        out[name][key] += float(sec)
    return {k: dict(v) for k, v in sorted(out.items(), key=lambda kv: -sum(kv[1].values()))}


def job(name: str, repeat: int, profile: bool, extra: dict | None = None) -> dict:
    rows = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            cache, out = Path(tmp) / "cache", Path(tmp) / "out"
            if name == "api1":
                env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache), **(extra or {}))
                for label in ("cold", "warm"):
                    t0 = time.perf_counter()
                    p = subprocess.run(
                        [sys.executable, "-c", API1], cwd=ROOT, env=env, capture_output=True, text=True, check=True
                    )
                    rows.append(
                        {
                            "run": label,
                            "process_s": time.perf_counter() - t0,
                            "trajectory_ms": 1e3 * float(p.stdout.split("API1")[1]),
                        }
                    )
                continue
            cold, _ = _run(JOBS[name], cache, out / "cold", extra)
            warm, _ = _run(JOBS[name], cache, out / "warm", extra)
            row = {"cold_s": cold, "warm_s": warm}
            if profile:
                _, err = _run(JOBS[name], Path(tmp) / "cache2", out / "profiled", {"JAX_LOG_COMPILES": "1"})
                row["programs"] = _profile(err)
            rows.append(row)
    command = "python -m fjtune " + " ".join(JOBS.get(name, ["(python API)"]))
    return {"job": name, "command": command, "env": extra or {}, "runs": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", nargs="+", default=[*JOBS, "api1"], choices=[*JOBS, "api1"])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--baseline", default=None, help="VAR=VALUE: also run every job with this variable set")
    a = ap.parse_args()
    variants: list[dict | None] = [None]
    if a.baseline:
        var, _, value = a.baseline.partition("=")
        variants = [{var: value}, None]
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    results = []
    for name, extra in ((n, v) for n in a.jobs for v in variants):
        r = job(name, a.repeat, a.profile, extra)
        results.append(r)
        label = name + "".join(f" {k}={v}" for k, v in (extra or {}).items())
        for row in r["runs"]:
            if name == "api1":
                print(
                    f"{label:9s} {row['run']}: process {row['process_s']:.1f} s, one trajectory {row['trajectory_ms']:.1f} ms"
                )
            else:
                print(f"{label:9s} cold {row['cold_s']:6.1f} s   warm {row['warm_s']:6.1f} s")
            for prog, phases in row.get("programs", {}).items():
                print(f"    {prog:40s} " + "  ".join(f"{k} {v:.2f} s" for k, v in phases.items()))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
