"""The working tree's engine beside a commit's, in one process, alternating.

    python benchmarks/against.py                        # against HEAD: what the uncommitted change buys
    python benchmarks/against.py --rev 70966e0 --rounds 5 \
        --jobs forward:256:2 forward:1:2 sensitivity:128:2 jacfwd:64:2

On a box whose speed drifts by tens of percent within an hour, two runs of a benchmark an hour
apart do not compare; two programs compiled in one process and timed in turns do. The commit's
``fjtune/`` is unpacked with ``git archive`` into ``.cache/against-REV/fjtune_REV/`` (its
absolute imports renamed) and imported beside the working tree's ``fjtune``. Both run the
engine's own launches (``engine._run``; ``tune.sensitivity._tangent_run`` and ``_by_jacfwd``)
on the same two_link Monte-Carlo batch (the working tree's config, converted to the commit's
dataclasses), every program compiled before any is timed.

A job is KIND:MEMBERS:SECONDS with KIND one of forward, sensitivity (the six gains' forward
sensitivities), jacfwd. Printed per round: both run times, the ratio, and the largest relative
difference of the measures (forward: rms_error; the others: d rms_error / d log-gains), so a
speed-up that changed the numbers shows. Compile times are printed once.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import io
import re
import subprocess
import sys
import tarfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def unpack(rev: str) -> str:
    """The package name under which ``rev``'s fjtune is importable (unpacked once)."""
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    name, home = f"fjtune_{sha}", REPO / ".cache" / f"against-{sha}"
    if not (home / name / "__init__.py").exists():
        blob = subprocess.run(
            ["git", "-C", str(REPO), "archive", sha, "fjtune"], capture_output=True, check=True
        ).stdout
        home.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
            tar.extractall(home)
        (home / "fjtune").rename(home / name)
        for path in (home / name).rglob("*.py"):
            text = path.read_text()
            # its own absolute imports and module strings; conf/ is found two levels up
            text = re.sub(r"\b(from|import) fjtune\b", rf"\1 {name}", text).replace('"fjtune.', f'"{name}.')
            path.write_text(text)
        for shared in ("conf", "sweeps"):
            (home / shared).symlink_to(REPO / shared)
    sys.path.insert(0, str(home))
    return name


def convert(obj, package: str):
    """``obj`` (a working-tree dataclass, nested) as the same dataclass of ``package``."""
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return obj
    module = importlib.import_module(type(obj).__module__.replace("fjtune", package, 1))
    if type(obj).__name__ == "Robot":  # the package's own robot: its model functions
        return importlib.import_module(f"{package}.model").ROBOTS[obj.name]
    fields = {f.name: convert(getattr(obj, f.name), package) for f in dataclasses.fields(obj) if f.init}
    return getattr(module, type(obj).__name__)(**fields)


def program(package: str, kind: str, members: int, seconds: float):
    """A compiled launch of ``package``'s engine and its compile time: () -> the measure compared."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import fjtune
    from fjtune.sim.montecarlo import draw

    # the engine's module (revisions before sim/engine.py held it in sim/simulate.py)
    home = "engine" if importlib.util.find_spec(f"{package}.sim.engine") else "simulate"
    sim = importlib.import_module(f"{package}.sim.{home}")
    sens = importlib.import_module(f"{package}.tune.sensitivity")
    cfg = fjtune.config.load_config("two_link", f"sim.t_end={seconds}")
    p = fjtune.config.problem_from(cfg)
    params = jax.tree.map(
        lambda a: np.asarray(a, np.float64), draw(p.params, cfg.montecarlo, cfg.seed, np.arange(members))
    )
    params, robot, settings = (convert(x, package) for x in (params, p.robot, p.settings))
    stepper = sim.Engine(robot, p.controller, settings).stepper(settings.dt)
    rows, idx = sim._reference_rows(params)
    theta, free = jnp.log(jnp.asarray(p.params.gains)), tuple(range(6))
    # A compiled program is called with its dynamic arguments: the stepper is one where it is a
    # pytree (its span as data), not where it is static (revisions before that change).
    st = () if "stepper" in importlib.import_module(f"{package}.sim.forward").RUN_STATIC else (stepper,)
    t0 = time.perf_counter()
    if kind == "forward":
        c = getattr(sim._run, "full", sim._run).lower(stepper, params, rows, idx, shared_delays=True).compile()
        run = lambda: c(*st, params, rows, idx)[0]["rms_error"]
    elif kind == "sensitivity":
        c = (
            getattr(sens._tangent_run, "full", sens._tangent_run)
            .lower(stepper, params, rows, idx, theta, shared_delays=True, param_fn=sens.log_gains_setter(free))
            .compile()
        )
        run = lambda: c(*st, params, rows, idx, theta)["d_rms_error"]
    elif kind == "jacfwd":
        c = sens._by_jacfwd.lower(stepper, params, rows, idx, theta, True, free).compile()
        run = lambda: c(*st, params, rows, idx, theta).d_rms_error
    else:
        raise SystemExit(f"unknown kind {kind!r}: forward, sensitivity or jacfwd")
    return run, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--jobs", nargs="+", default=["forward:256:2", "forward:1:2", "sensitivity:128:2", "jacfwd:64:2"])
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    sys.path.insert(0, str(REPO))
    import jax
    import numpy as np

    import fjtune

    fjtune.configure()
    jax.config.update("jax_enable_compilation_cache", False)  # compile times are their own
    old = unpack(a.rev)
    jobs = [(k, int(b), float(t)) for k, b, t in (j.split(":") for j in a.jobs)]
    progs = {}
    for job in jobs:
        for side, package in (("rev", old), ("tree", "fjtune")):
            progs[job, side], seconds = program(package, *job)
            print(f"compile {job[0]:11s} {job[1]:5d} members {job[2]:g} s  {side:4s} {seconds:6.1f} s", flush=True)
    print(f"# {a.rev} ({old}) against the working tree; time.perf_counter around a blocked call")
    for r in range(a.rounds):
        for job in jobs:
            out, secs = {}, {}
            for side in ("rev", "tree") if r % 2 == 0 else ("tree", "rev"):  # who goes first, in turns
                t0 = time.perf_counter()
                out[side] = np.asarray(jax.block_until_ready(progs[job, side]()))
                secs[side] = time.perf_counter() - t0
            diff = np.max(np.abs(out["tree"] - out["rev"]) / (np.abs(out["rev"]) + 1e-300))
            print(
                f"round {r + 1} {job[0]:11s} {job[1]:5d} members {job[2]:g} s: {a.rev} {secs['rev']:7.3f} s  "
                f"tree {secs['tree']:7.3f} s  {secs['rev'] / secs['tree']:5.2f}x  rel diff {diff:.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
