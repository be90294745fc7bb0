"""Verdicts that do not depend on the step (the verdict targets), measured.

    python benchmarks/verdicts.py [--t-end 20] [--parts 1 2]

1. The three high-gain rows: two_link with all six gains x 64, single_link x 32, and single_link
   at the smallest gains Theorem 3.1 certifies (tight deltas). At the defaults (``sim.dt=auto``,
   verification on) each must be ok with an ultimate bound within 1 % of a run at a 16x smaller
   step; with ``sim.dt=0.001`` forced each must be flagged outside RK4's stability region
   (step margin < 1).
2. The five paper cases at the defaults: q1 against the references (tests/data, every 5 ms)
   within 1e-5 rad, the auto step equal to the 1 ms accuracy step, and the wall time beside a
   fixed 1 ms step's (what the stiffness check costs).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
ROWS = {
    "two_link x64": ("two_link", ["gains.scale=64"]),
    "single_link x32": ("single_link", ["gains.scale=32"]),
    "single_link certified (tight)": (
        "single_link",
        ["gains.k1=4.75", "gains.k2=59.7", "gains.k01=242.6", "gains.k3=634.5", "gains.k4=8114", "gains.k02=3270"],
    ),
}
CASES = {
    "single_link": "E41",
    "single_link_nominal": "E41_nominal",
    "single_link_fast": "E41_fast",
    "two_link": "E42",
    "two_link_diff": "E42_diff",
}


def main() -> None:
    import fjtune

    fjtune.configure()
    from fjtune import Status
    from fjtune.sim.params import StepControl
    from fjtune.sim.simulate import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--parts", nargs="*", type=int, default=[1, 2], choices=[1, 2])
    a = ap.parse_args()
    print(
        f"# fjtune verdicts benchmark: {platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d %H:%M')},"
        f" {a.t_end:g} s"
    )
    print(
        f"{'row':<32}{'defaults':>12}{'bound':>12}{'dt':>10}{'margin':>8}{'small-step bound':>18}{'rel diff':>10}"
        f"{'dt=1ms':>12}{'margin':>8}"
    )
    for label, (name, ov) in ROWS.items() if 1 in a.parts else ():
        p = fjtune.load(name, *ov, f"sim.t_end={a.t_end}")
        auto = simulate(p, step=dataclasses.replace(p.step, auto=True, verify=True)).metrics
        fine_dt = float(auto.dt[0]) / 16
        fine = simulate(p, settings=dataclasses.replace(p.settings, dt=fine_dt), step=StepControl(auto=False)).metrics
        fixed = simulate(p, step=StepControl(auto=False)).metrics
        rel = abs(auto.ultimate_bound[0] / fine.ultimate_bound[0] - 1)
        print(
            f"{label:<32}{Status(int(auto.status[0])).label:>12}{auto.ultimate_bound[0]:>12.4g}"
            f"{auto.dt[0]:>10.3g}{auto.step_margin[0]:>8.2f}{fine.ultimate_bound[0]:>18.4g}{rel:>10.2g}"
            f"{Status(int(fixed.status[0])).label:>12}{fixed.step_margin[0]:>8.2f}",
            flush=True,
        )
    print(f"\n{'case':<22}{'max |q1 - ref|':>16}{'auto dt':>10}{'auto s':>8}{'fixed 1ms s':>13}")
    for name, stem in CASES.items() if 2 in a.parts else ():
        ref = np.load(REPO / "tests" / "data" / f"{stem}.npz")
        p = fjtune.load(name)
        simulate(p, trajectories=True, step=StepControl(auto=True))  # compile both programs first
        simulate(p, trajectories=True, step=StepControl(auto=False))
        t0 = time.perf_counter()
        res = simulate(p, trajectories=True, step=StepControl(auto=True))
        t_auto = time.perf_counter() - t0
        t0 = time.perf_counter()
        simulate(p, trajectories=True, step=StepControl(auto=False))
        t_fixed = time.perf_counter() - t0
        q1 = res.trajectories["q1"][0]
        idx = np.rint(ref["t"] / p.settings.save_every).astype(int)
        err = np.abs(q1[idx] - ref["q1"].reshape(len(idx), -1)).max()
        print(f"{name:<22}{err:>16.3g}{res.metrics.dt[0]:>10.3g}{t_auto:>8.2f}{t_fixed:>13.2f}", flush=True)


if __name__ == "__main__":
    main()
