"""Optuna's TPE as a Hydra user runs it, for the benchmarks that put it beside the tuner
(benchmarks/tune.py, benchmarks/goals.py): ``python -m fjtune tune -m +experiment=two_link
hydra/sweeper=fjtune_optuna tune.mode=evaluate [overrides]``, each trial one forward run of the
tuner's training objective (a missed hard goal as a penalty)."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def optuna_search(overrides: list[str], trials: int, seed: int) -> dict:
    """``trials`` TPE trials with ``overrides`` (the horizon, the training draws, the hard goals),
    the sampler seeded with ``seed``: the best trial's gains, value and record (its ``feasible``
    says whether it met every hard goal on the training draws), every trial's value in order,
    the command's wall time."""
    import numpy as np

    from fjtune.sim.params import GAIN_NAMES

    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "study"
        cmd = [
            sys.executable,
            "-m",
            "fjtune",
            "tune",
            "-m",
            "+experiment=two_link",
            *overrides,
            "sim.progress=false",
            "hydra/sweeper=fjtune_optuna",
            "tune.mode=evaluate",
            f"hydra.sweeper.n_trials={trials}",
            f"hydra.sweeper.sampler.seed={seed}",
            f"hydra.sweep.dir={sweep}",
        ]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        if p.returncode:
            raise SystemExit(f"optuna study failed ({p.returncode}): {p.stderr.strip().splitlines()[-1:]}")
        jobs = sorted((d for d in sweep.iterdir() if d.name.isdigit()), key=lambda d: int(d.name))
        records = [json.loads((d / "evaluate.json").read_text()) for d in jobs]
    values = [r["value"] for r in records]
    best = records[int(np.argmin(values))]
    return {
        "gains": np.array([best["gains"][g] for g in GAIN_NAMES]),
        "value": best["value"],
        "values": values,
        "record": best,
        "wall_s": wall,
    }
