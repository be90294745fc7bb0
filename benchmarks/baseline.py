"""Yesterday's engine, runnable beside today's: the vmapped per-member engine of commit
946fe82 (the last one before the batch-last layout), unpacked from git into .cache/ and run in
a subprocess of its own, so every benchmark can print its figures beside the baseline's
measured in the same run, on the same machine.

    from baseline import run_baseline
    out = run_baseline(SNIPPET)   # SNIPPET prints one JSON line; it runs with the old package

The old package's API: ``fjtune.cli.compose_jobs``, ``fjtune.config.build``,
``fjtune.sim.simulate.simulate``, ``fjtune.study.montecarlo.draw``; ``import fjtune`` there
gives one XLA CPU device per core and float64, as that commit did.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
COMMIT = "946fe82"  # engine: vmap over members of a per-member scan (the engine before the batch-last work)
HOME = REPO / ".cache" / f"baseline-{COMMIT}"


def checkout() -> Path:
    """The baseline's source tree (unpacked once with ``git archive``)."""
    if not (HOME / "fjtune" / "__init__.py").exists():
        blob = subprocess.run(["git", "-C", str(REPO), "archive", COMMIT], capture_output=True, check=True).stdout
        HOME.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
            tar.extractall(HOME)
    return HOME


def run_baseline(snippet: str, timeout: float = 3600) -> dict:
    """Run ``snippet`` with the baseline package first on sys.path; its last stdout line is JSON."""
    home = checkout()
    env = dict(os.environ, PYTHONPATH=str(home))
    env.pop("XLA_FLAGS", None)
    out = subprocess.run(
        [sys.executable, "-c", snippet], cwd=home, env=env, capture_output=True, text=True, timeout=timeout
    )
    if out.returncode:
        raise RuntimeError(f"baseline failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


ENGINE = """
import json, time, sys
import numpy as np, jax, jax.numpy as jnp
import fjtune
assert fjtune.__file__.startswith({home!r}), fjtune.__file__
from fjtune.cli import compose_jobs
from fjtune.config import build
from fjtune.sim.simulate import simulate
from fjtune.study.montecarlo import draw
cfg = compose_jobs("simulate", ["+experiment=two_link", "sim.t_end={t_end}", "hydra.run.dir=/tmp/fjtune-baseline"])[0][0]
robot, controller, params, settings = build(cfg)
B = {batch}
if {members!r} == "gains":
    rng = jax.random.uniform(jax.random.PRNGKey(0), (B,), minval=0.8, maxval=1.2)
    from fjtune.sim.params import broadcast
    bp = broadcast(params, B)
    bp = bp.replace(gains=bp.gains * rng[:, None])
else:
    bp = draw(params, cfg.montecarlo, cfg.seed, np.arange(B))
t0 = time.perf_counter(); simulate(robot, bp, controller=controller, settings=settings); first = time.perf_counter() - t0
t0 = time.perf_counter(); res = simulate(robot, bp, controller=controller, settings=settings); run = time.perf_counter() - t0
import resource
print(json.dumps({{"run_s": run, "compile_s": first - run, "steps_per_s": B * settings.n_steps / run,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rms_error": np.asarray(res.metrics.rms_error).tolist()[:4]}}))
"""


def engine_baseline(batch: int, t_end: float, members: str) -> dict:
    """The baseline engine's figures for one batch (members: "gains" or "montecarlo")."""
    return run_baseline(ENGINE.format(home=str(checkout()), t_end=t_end, batch=batch, members=members))
