"""Shared test helpers: configs as the CLI composes them, the references, running the CLI."""

import contextlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fjtune

REPO = Path(__file__).resolve().parent.parent
# Compact copy of the full reference solutions (t and q1 every 5 ms, the measures of the full 1 ms grid),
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
    return fjtune.config.load_config(experiment, *overrides)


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
    return subprocess.run(
        [sys.executable, "-m", "fjtune", *args], cwd=cwd, env=e, capture_output=True, text=True, timeout=600
    )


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


# ---- compiled programs (XLA's HLO text) ----------------------------------------------------


def hlo_computations(hlo: str) -> dict[str, list[str]]:
    """Computation name -> its instruction lines, from HLO text (before or after optimisation)."""
    out, name = {}, None
    for line in hlo.splitlines():
        if line and not line[0].isspace() and line.rstrip().endswith("{") and not line[0].isdigit():
            name = line.split()[1 if line.startswith("ENTRY") else 0].lstrip("%")
            out[name] = []
        elif name is not None and line.strip() not in ("", "}"):
            out[name].append(line.strip())
    return out


def loop_copies(hlo: str, shape: str) -> list[str]:
    """The copies of an array of ``shape`` (a regex) made inside a loop's body: once per step."""
    bodies = set(re.findall(r"body=%?([\w.\-]+)", hlo))
    return [
        f"{name}: {line[:120]}"
        for name, lines in hlo_computations(hlo).items()
        if name in bodies
        for line in lines
        if re.search(rf"= {shape}\{{[^}}]*\}} copy\(", line)
    ]


ARITHMETIC = ("add", "subtract", "multiply", "divide")


def step_arithmetic(hlo: str) -> int:
    """Elements computed by adds, subtracts, multiplies and divides in one pass of the innermost
    loop body (the step), counting the fusions it calls: what the step's arithmetic costs."""
    comps = hlo_computations(hlo)
    callees = lambda line: [c for c in re.findall(r"(?:calls|to_apply)=%?([\w.\-]+)", line) if c in comps]
    loops = lambda name: any(" while(" in ln or any(loops(c) for c in callees(ln)) for ln in comps[name])
    bodies = [b for b in set(re.findall(r"body=%?([\w.\-]+)", hlo)) if not loops(b)]
    assert len(bodies) == 1, f"expected one innermost loop, found {bodies}"

    def count(name):
        total = 0
        for line in comps[name]:
            m = re.search(r"= (\w+)\[([\d,]*)\]\S* (\w+)\(", line)
            if m and m.group(3) in ARITHMETIC:
                total += int(np.prod([int(d) for d in m.group(2).split(",") if d]))
            total += sum(count(c) for c in callees(line))
        return total

    return count(bodies[0])


_COMPILE_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "traces",
    "/jax/core/compile/backend_compile_duration": "compiles",
}


@contextlib.contextmanager
def compile_events():
    """{"traces": n, "compiles": n}: the traces and XLA compiles JAX reports inside the block
    (its public monitoring events; a program loaded from the persistent cache is no compile)."""
    import jax

    counts = {"traces": 0, "compiles": 0}

    def listen(name, secs, **kwargs):
        if name in _COMPILE_EVENTS:
            counts[_COMPILE_EVENTS[name]] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield counts
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
