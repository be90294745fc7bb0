"""From a new URDF to its first simulate: the steps a user takes, each timed as a process.

    python benchmarks/new_robot.py [--urdf FILE] [--experiment two_link] [--stiffness 100]
                                   [--motor-inertia 1] [--damping 0.9] [OVERRIDE ...]

1. ``python -m fjtune robot import FILE --name ... --out TMP/NAME.yaml`` (the spec written);
2. ``python -m fjtune simulate +experiment=EXPERIMENT plant.robot=TMP/NAME.yaml`` with an empty
   compilation cache (``JAX_COMPILATION_CACHE_DIR`` a fresh folder): the cold first run;
3. the same again, warm (the cache step 2 filled).

The default URDF is example-robot-data's double pendulum with continuous joints (n = 2, so the
two_link experiment's gains, initial state and reference fit it as they are); the joint side is
Example 4.2's (K = 100 N m/rad, J = 1 kg m^2, B = 0.9 N m s/rad). Prints each step's wall time,
the compile time simulate reports for the closed loop's step, its summary line and the load
average.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PENDULUM = (
    "cmeel.prefix/share/example-robot-data/robots/double_pendulum_description/urdf/double_pendulum_continuous.urdf"
)


def timed(what: str, cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    said = [ln for ln in lines if "compiling" in ln or "wrote" in ln or "status" in ln or "rms" in ln.lower()]
    print(f"{what:>22}: {wall:7.1f} s  (exit {proc.returncode}, load average {os.getloadavg()[0]:.2f})", flush=True)
    for ln in said or lines[-3:]:
        print(f"{'':>24}{ln.strip()[:200]}")
    if proc.returncode:
        print("\n".join(lines[-20:]))
        sys.exit(proc.returncode)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--urdf", default=None, help="the URDF (default: example-robot-data's double pendulum)")
    ap.add_argument("--name", default="new_arm")
    ap.add_argument("--experiment", default="two_link", help="whose gains, initial state and reference")
    ap.add_argument("--stiffness", default="100")
    ap.add_argument("--motor-inertia", default="1")
    ap.add_argument("--damping", default="0.9")
    ap.add_argument("overrides", nargs="*", help="more simulate overrides (sim.t_end=5, ...)")
    a = ap.parse_args()
    urdf = a.urdf or str(importlib.metadata.distribution("example-robot-data").locate_file(PENDULUM))
    print(f"# from a new URDF to its first simulate: {urdf}")
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, {len(os.sched_getaffinity(0))} cores")
    with tempfile.TemporaryDirectory(prefix="fjtune-new-robot-") as tmp:
        tmp = Path(tmp)
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp / "cache")}
        fj = [sys.executable, "-m", "fjtune"]
        spec = tmp / f"{a.name}.yaml"
        imp = timed(
            "robot import",
            [*fj, "robot", "import", urdf, "--name", a.name, "--stiffness", a.stiffness]
            + ["--motor-inertia", a.motor_inertia, "--damping", a.damping, "--out", str(spec)],
            env,
        )
        sim = [*fj, "simulate", f"+experiment={a.experiment}", f"plant.robot={spec}", *a.overrides]
        cold = timed("simulate, cold cache", [*sim, f"hydra.run.dir={tmp / 'run1'}"], env)
        warm = timed("simulate, warm cache", [*sim, f"hydra.run.dir={tmp / 'run2'}"], env)
    print(f"{'URDF to first simulate':>22}: {imp + cold:7.1f} s (import + cold simulate; warm {warm:.1f} s)")


if __name__ == "__main__":
    main()
