"""Shared test helpers: configs as the CLI composes them, the references, running the CLI."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fjtune

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO.parent / "shared" / "reference"

# The five cases: experiment name -> reference file stem.
CASES = {
    "single_link": "E41",
    "single_link_nominal": "E41_nominal",
    "single_link_fast": "E41_fast",
    "two_link": "E42",
    "two_link_diff": "E42_diff",
}


def compose(experiment: str, *overrides: str):
    """Validated Config for an experiment, as the CLI would compose it."""
    return fjtune.load(experiment, *overrides).config


def reference(stem: str):
    if not (REFERENCE / f"{stem}.npz").exists():
        pytest.skip(f"reference {stem} not available at {REFERENCE}")
    data = dict(np.load(REFERENCE / f"{stem}.npz"))
    data["metrics"] = json.loads((REFERENCE / "metrics.json").read_text())[stem]["metrics"]
    return data


def run_cli(*args: str, cwd=REPO, env=None) -> subprocess.CompletedProcess:
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "fjtune", *args], cwd=cwd, env=e,
                          capture_output=True, text=True, timeout=600)
