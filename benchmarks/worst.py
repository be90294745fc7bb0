"""Benchmark: the worst case searched against Monte-Carlo at the same compute, and
sequential stopping on a two-gain map against a fixed sample size. Prints its figures.

    PYTHONPATH=. python benchmarks/worst.py                          # both parts, 20 s horizon
    PYTHONPATH=. python benchmarks/worst.py --part worst --t-end 10
    PYTHONPATH=. python benchmarks/worst.py --part map --t-end 10 --keep results/runs/bench_map
    PYTHONPATH=. python benchmarks/worst.py --part gradient          # jvp against forward differences

``worst``: two_link at the paper's gains; ``python -m fjtune worst``'s search (fjtune.worst) with
a budget of --budget forward runs, beside the maximum of --budget Monte-Carlo draws (the same
compute). The search runs twice in the process and the second, warm run's wall times are
printed (the first compiles); compute is counted in forward runs of one member.
``map``: a 7 x 7 k2 x k4 map around the paper's gains (x/÷4, log), --seeds draws per point
fixed, against sequential stopping (sweep.stop_looks=--looks) at failure level --level.
``gradient``: one iteration's directional derivatives (4 starts x 7 directions) by one jax.jvp
and by forward differences, at a 2 s horizon, warm, per member.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def worst_part(args) -> None:
    import fjtune
    from fjtune.worst.from_config import worst_case_of

    overrides = [
        f"sim.t_end={args.t_end}",
        "sim.progress=false",
        f"worst.save_every={args.save_every}",
        f"worst.budget={args.budget}",
        f"worst.first_batch={args.first_batch}",
        f"worst.starts={args.starts}",
        f"worst.directions={args.directions}",
        f"worst.measure={args.measure}",
    ]
    cfg = fjtune.config.load_config("two_link", *overrides)
    p = fjtune.config.problem_from(cfg)
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        wc = worst_case_of(cfg, p)
        wall = time.perf_counter() - t0
    m, mc = wc.metrics, wc.montecarlo
    c, s = wc.compute, wc.seconds
    spent = c["first_batch"] + c["ascent"] + c["final"]
    found = m[args.measure] if m["status"] == "ok" else float("inf")
    print(
        f"\nworst {args.measure}, two_link at the paper's gains, {args.t_end:g} s "
        f"(run {args.repeat} of {args.repeat}, warm):"
    )
    print(f"  search: {found:.5g} ({m['status']}, {wc.source}, verified={m['verified']}, dt={m['dt']:g})")
    print(
        f"  Monte-Carlo maximum of {mc['budget']['draws']} draws: {mc['budget']['max']:.5g} "
        f"(draw {mc['budget']['worst_draw']}); of the first {mc['first_batch']['draws']}: {mc['first_batch']['max']:.5g}"
    )
    print(f"  ratio search / Monte-Carlo: {found / mc['budget']['max']:.3f}")
    print(
        f"  compute (forward runs of one member): search {spent} = first batch {c['first_batch']} + ascent "
        f"{c['ascent']} ({(c['ascent']) // (args.starts * (args.directions + 1))} iterations) + final {c['final']}; "
        f"Monte-Carlo {mc['budget']['draws']}"
    )
    search_s = s["first_batch"] + s.get("ascent", 0.0) + s.get("final", 0.0)
    print(
        f"  wall s: search {search_s:.1f} (first batch {s['first_batch']:.1f}, ascent {s.get('ascent', 0.0):.1f}, "
        f"final {s.get('final', 0.0):.1f}); Monte-Carlo {s['compare']:.1f}; this run {wall:.1f}"
    )
    print("  worst plant: " + ", ".join(f"{k}={v:.3g}" for k, v in sorted(wc.numbers.items())))
    if args.keep:  # worst.json and worst_progress.png as the verb writes them
        from fjtune.io import save_figure, write_json
        from fjtune.report.worst_figures import search_progress
        from fjtune.verbs.worst import record_of

        out = Path(args.keep) / "worst"
        write_json(out / "worst.json", record_of(cfg, wc))
        save_figure(
            search_progress(
                wc.ascent.trace,
                args.first_batch,
                mc["first_batch"]["max"],
                found,
                spent,
                mc["budget"]["running_max"],
                args.measure,
                f"two_link, {args.t_end:g} s: worst {args.measure} searched vs Monte-Carlo",
            ),
            out / "worst_progress.png",
            dpi=90,
        )
        print(f"  record and figure in {out}")


def gradient_part(args) -> None:
    import fjtune
    from fjtune.sim.uncertainty import box_from
    from fjtune.worst.probe import Probe

    cfg = fjtune.config.load_config("two_link", "sim.t_end=2", "sim.progress=false")
    p = fjtune.config.problem_from(cfg)
    box = box_from(p.robot, p.params, cfg.montecarlo)
    probe = Probe(p.robot, p.controller, p.settings, p.params, box, args.measure)
    rng = np.random.default_rng(0)
    K, D = 4, 7
    z = rng.uniform(0.2, 0.8, (K, box.size))
    v = rng.standard_normal((K, D, box.size))
    rows = {}
    for name, call, members in (
        ("forward differences", lambda: probe.differences(z, 1e-4 * v), K * (D + 1)),
        ("one jax.jvp", lambda: probe.jvp(z, v), K * D),
    ):
        call()  # compile
        t0 = time.perf_counter()
        for _ in range(args.repeat):
            call()
        rows[name] = ((time.perf_counter() - t0) / args.repeat, members)
    print(
        f"\ndirectional derivatives, two_link 2 s, {K} starts x {D} directions, delay buffer "
        f"{p.settings.buffer_len} rows (warm, mean of {args.repeat}):"
    )
    fd_s = rows["forward differences"][0] / rows["forward differences"][1]
    for name, (sec, members) in rows.items():
        print(
            f"  {name:<20} {sec:7.2f} s for {members} members, {sec / members * 1e3:7.1f} ms per member "
            f"({sec / members / fd_s:.1f}x a forward member)"
        )


def map_part(args) -> None:
    from fjtune.config import compose
    from fjtune.verbs import sweep as sweep_verb

    keep = Path(args.keep) if args.keep else Path(tempfile.mkdtemp())
    axes = (
        "sweep.axes=[{key:gains.k2,start:2.5,stop:40,num:7,log:true},{key:gains.k4,start:10,stop:160,num:7,log:true}]"
    )
    common = [
        "+experiment=two_link",
        f"sim.t_end={args.t_end}",
        "sim.progress=false",
        axes,
        f"sweep.seeds={args.seeds}",
        f"sweep.failure_level={args.level}",
        f"sweep.store={keep / 'store'}",
        "sweep.name=bench_map",
    ]
    records = {}
    for name, extra in (("fixed", []), ("sequential", [f"sweep.stop_looks={args.looks}"])):
        (cfg,) = compose([*common, *extra], verb="sweep")
        sweep_verb.validate(cfg)
        t0 = time.perf_counter()
        rec = sweep_verb.main(cfg, keep / name)
        records[name] = (rec, time.perf_counter() - t0)
    import csv

    rows = {n: list(csv.DictReader(open(keep / n / "summary.csv"))) for n in records}
    fixed, seq = rows["fixed"], rows["sequential"]
    same = sum(a["decision"] == b["decision"] for a, b in zip(fixed, seq))
    draws = sum(int(r["count"]) for r in seq)
    total = sum(int(r["count"]) for r in fixed)
    print(f"\n7 x 7 k2 x k4 map of two_link, {args.t_end:g} s, failure level {args.level}, confidence 0.95:")
    print(
        f"  fixed {args.seeds} draws per point: {total} draws; sequential, {args.looks} looks of "
        f"{-(-args.seeds // args.looks)}: {draws} draws = {100 * draws / total:.1f} %"
    )
    for n, (rec, wall) in records.items():
        d = {k: sum(r["decision"] == k for r in rows[n]) for k in ("below", "above", "undecided")}
        t = rec["timings"]
        print(
            f"  {n:<10} decisions {d}; wall {wall:.1f} s (engine {t.get('engine_s', 0):.1f} s, compile "
            f"{t.get('engine_compile_s', 0):.1f} s)"
        )
    print(
        f"  same decision at {same} of {len(fixed)} points"
        + (
            ""
            if same == len(fixed)
            else ": "
            + ", ".join(
                f"point {a['point']} fixed {a['decision']} / sequential {b['decision']} ({a['failures']}/{a['count']} vs "
                f"{b['failures']}/{b['count']})"
                for a, b in zip(fixed, seq)
                if a["decision"] != b["decision"]
            )
        )
    )
    print(f"  draws per point (sequential): {sorted({int(r['count']) for r in seq})}; figures in {keep}")


def main() -> None:
    import fjtune

    fjtune.configure()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("worst", "map", "gradient", "all"), default="all")
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--measure", default="ultimate_bound")
    ap.add_argument("--budget", type=int, default=1000)
    ap.add_argument("--first-batch", type=int, default=256)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--directions", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--save-every", type=float, default=0.01, help="the stand-in's grid (worst.save_every)")
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--looks", type=int, default=8)
    ap.add_argument("--level", type=float, default=0.2)
    ap.add_argument("--keep", default=None)
    args = ap.parse_args()
    print(
        f"# fjtune worst-case benchmark: {platform.processor() or platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} cores, load average {os.getloadavg()[0]:.1f}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}",
        flush=True,
    )
    parts = ("gradient", "worst", "map") if args.part == "all" else (args.part,)
    for part in parts:
        {"worst": worst_part, "map": map_part, "gradient": gradient_part}[part](args)
    print(f"\n# load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
