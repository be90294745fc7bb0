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
# Compact copy of ../shared/reference (t and q1 every 5 ms, the measures of the full 1 ms grid),
# committed with the tests: provenance and the script that made it in tests/data/README.md.
REFERENCE = REPO / "tests" / "data"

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
    """The compact reference of a case: ``t``, ``q1`` (every 5 ms) and ``metrics`` (full grid).

    A missing or incomplete reference fails the test (it is part of the repository), never skips.
    """
    path, metrics = REFERENCE / f"{stem}.npz", REFERENCE / "metrics.json"
    for p in (path, metrics):
        if not p.exists():
            pytest.fail(f"reference data missing: {p} (regenerate with tests/data/make_compact.py)")
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    if not {"t", "q1"} <= set(data) or data["t"].dtype != np.float64:
        pytest.fail(f"reference data incomplete: {path} has {sorted(data)} (needs float64 t, q1)")
    table = json.loads(metrics.read_text())
    if stem not in table:
        pytest.fail(f"reference data missing: no {stem!r} in {metrics}")
    data["metrics"] = table[stem]["metrics"]
    return data


def run_cli(*args: str, cwd=REPO, env=None) -> subprocess.CompletedProcess:
    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "fjtune", *args], cwd=cwd, env=e,
                          capture_output=True, text=True, timeout=600)


def assert_refused(argv: list[str], expected: str, tmp_path: Path, capsys) -> None:
    """The command line (in-process) refuses ``argv``: exit code 2, one line on stderr that
    contains ``expected``, nothing under ``tmp_path`` (where the run would have written)."""
    from fjtune.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2
    assert len(err.splitlines()) == 1 and err.startswith("fjtune: error:") and expected in err, err
    assert list(tmp_path.iterdir()) == []
