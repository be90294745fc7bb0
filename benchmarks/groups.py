"""Members at several steps: small groups side by side on the devices against each split over all.

    python benchmarks/groups.py [--example single_link] [--set KEY=VALUE ...] [--scales 1 2 4]
                                [--seeds 8] [--t-end 1] [--rounds 3]

A batch like the report's certified studies: ``--seeds`` Monte-Carlo draws at each gain scale
of a design (default: single_link's smallest gains Theorem 3.1 certifies with tight deltas,
as in benchmarks/verdicts.py), auto steps (one group per scale's step), verification on. Both
placements run in one process, compiled first (a first call each), then timed in turns; the
metrics must agree to the bit.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

CERTIFIED_TIGHT = [
    "gains.k1=4.75",
    "gains.k2=59.7",
    "gains.k01=242.6",
    "gains.k3=634.5",
    "gains.k4=8114",
    "gains.k02=3270",
]


def main() -> None:
    import fjtune

    fjtune.configure()
    import jax

    from fjtune.sim import shard
    from fjtune.sim import simulate as sim
    from fjtune.sim.montecarlo import draw

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", default="single_link")
    ap.add_argument("--set", nargs="*", default=CERTIFIED_TIGHT, help="config overrides of the design")
    ap.add_argument("--scales", nargs="+", type=float, default=[1.0, 2.0, 4.0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    cfg = fjtune.config.load_config(a.example, *a.set, f"sim.t_end={a.t_end}")
    p = fjtune.config.problem_from(cfg)
    base = draw(p.params, cfg.montecarlo, cfg.seed, np.arange(a.seeds))
    parts = [jax.tree.map(np.asarray, base.replace(gains=np.asarray(base.gains) * s)) for s in a.scales]
    batch = jax.tree.map(lambda *x: np.concatenate(x), *parts)
    real = shard.placements
    ways = {"side by side": real, "split": lambda groups, *_, **__: [None] * len(groups)}
    print(
        f"# fjtune groups benchmark: {platform.processor() or platform.machine()}, {jax.device_count()} devices, "
        f"{time.strftime('%Y-%m-%d %H:%M')}; {a.example} {' '.join(a.set)}, gains x {' '.join(f'{s:g}' for s in a.scales)}, "
        f"{a.seeds} draws each, {a.t_end:g} s, auto steps, verification on"
    )
    out, times = {}, {w: [] for w in ways}
    try:
        for r in range(a.rounds + 1):  # round 0 compiles
            for w, f in ways.items():
                shard.placements = f
                t0 = time.perf_counter()
                out[w] = sim.simulate(p, batch).metrics
                if r:
                    times[w].append(time.perf_counter() - t0)
    finally:
        shard.placements = real
    m = out["side by side"]
    steps = {float(d): int(np.sum(m.dt == d)) for d in np.unique(m.dt)}
    print(
        "steps (members):",
        ", ".join(f"{d:.3g} s ({n})" for d, n in steps.items()),
        f"; re-run by verification: {int(np.sum(m.verified))}",
    )
    same = all(np.array_equal(v, out["split"].column(k), equal_nan=True) for k, v in m.as_dict().items())
    for w, t in times.items():
        print(f"{w:>14}: {np.median(t):7.2f} s (median of {len(t)}; {' '.join(f'{x:.2f}' for x in t)})")
    print(
        f"split / side by side: {np.median(times['split']) / np.median(times['side by side']):.2f}x; "
        f"metrics bit for bit the same: {same}"
    )


if __name__ == "__main__":
    main()
