"""Every complete ``python -m fjtune ...`` command printed in README.md and sweeps/README.md
runs as printed, at a small size.

The commands are read from the documents each time (code blocks and inline code), so the test
follows whatever the documents print. A command with a placeholder (NAME, VERB, [optional
parts], ...) is not a complete command and is skipped. Each runs in a fresh working directory
with no hydra.run.dir or hydra.sweep.dir given (the defaults of conf/config.yaml, which a
multirun resolves before any job exists), with size overrides appended; a later override of
the same key wins in Hydra, so the printed command's own values are kept but made small.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil

import pytest

from helpers import REPO, run_cli

DOCUMENTS = ("README.md", "sweeps/README.md")
PROGRAM = ["python", "-m", "fjtune"]
# A token of a command that stands for something to fill in: an uppercase word as a value or a
# whole token (NAME, VERB, SPEC, I, RUN_DIR, FILE.urdf), an optional part in brackets, an ellipsis, a choice.
PLACEHOLDER = re.compile(r"(^|[=/])[A-Z][A-Z_0-9]*(\.[a-z]+)?\]?$|^\[|\.\.\.|…|\||^<")
SHELL_ENDS = {"&&", "||", ";", "|", ">", ">>", "2>", "&"}

# Per verb, the overrides that keep a run to a few seconds (appended after the printed ones).
SMALL = {
    "simulate": ["sim.t_end=0.5"],
    "check": ["sim.t_end=0.5", "check.search_steps=2", "check.search_starts=1"],
    "sweep": ["sim.t_end=0.5", "sweep.seeds=2"],
    "tune": [
        "sim.t_end=0.5",
        "tune.steps=1",
        "tune.train_seeds=2",
        "tune.heldout_seeds=2",
        "tune.heldout_candidates=1",
        "tune.front_steps=1",
    ],
    "margin": [
        "sim.t_end=0.5",
        "margin.draws=6",
        "sweep.failure_level=0.5",
        "sweep.confidence=0.9",
        "margin.batch=2",
        "margin.stop=1.5",  # factors 1 and 1.5: one step for both (softer joints, a larger stable step)
        "margin.max_factor=1.5",
        "margin.rounds=1",
        "margin.figures=false",
    ],
    "worst": ["sim.t_end=0.5", "worst.budget=8", "worst.first_batch=4", "worst.starts=1", "worst.directions=1"],
}
# Runs of minutes whatever the overrides: the curated report, and a trade-off front (several
# tunings and a random search, each compiling programs of its own).
SLOW_VERBS = {"report"}
SLOW_KEYS = ("tune.front=",)


def _inline_and_blocks(text: str) -> tuple[list[str], list[str]]:
    """(code-block lines with continuations joined, inline code spans) of a Markdown text."""
    fence = re.compile(r"^ {0,3}(```|~~~)[^\n]*\n(.*?)^ {0,3}\1[ \t]*$", re.MULTILINE | re.DOTALL)
    lines = []
    for m in fence.finditer(text):
        lines += re.sub(r"\\\n[ \t]*", " ", m.group(2)).splitlines()
    spans = [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", fence.sub("", text))]
    return lines, spans


def _command(line: str) -> list[str] | None:
    """The tokens of the fjtune command in a shell line (from ``python -m fjtune`` to the end or
    to a shell operator, comments dropped), or None where it has none or is not complete."""
    try:
        tokens = shlex.split(line, comments=True)
    except ValueError:
        return None
    starts = [i for i in range(len(tokens)) if tokens[i : i + 3] == PROGRAM]
    if not starts:
        return None
    tokens = tokens[starts[0] :]
    end = next((i for i, t in enumerate(tokens) if t in SHELL_ENDS), len(tokens))
    tokens = tokens[:end]
    if len(tokens) < 4 or any(PLACEHOLDER.search(t) for t in tokens[3:]):
        return None
    return tokens[3:]


def _copied(line: str) -> tuple[str, str] | None:
    """(source, target) of a shell line ``cp SOURCE TARGET`` (a file the guide has you copy first)."""
    try:
        tokens = shlex.split(line, comments=True)
    except ValueError:
        return None
    return (tokens[1], tokens[2]) if len(tokens) == 3 and tokens[0] == "cp" else None


def printed_commands() -> list[tuple[str, list[str]]]:
    """(document, the command's arguments after ``python -m fjtune``), each command once."""
    out, seen = [], set()
    for doc in DOCUMENTS:
        lines, spans = _inline_and_blocks((REPO / doc).read_text())
        for line in lines + spans:
            args = _command(line)
            if args is not None and tuple(args) not in seen:
                seen.add(tuple(args))
                out.append((doc, args))
    return out


def copies() -> list[tuple[str, str]]:
    """Every ``cp SOURCE TARGET`` line of the documents' code blocks: done before each command
    runs, with SOURCE in the repository, as a reader does before the commands below it."""
    return [c for doc in DOCUMENTS for c in map(_copied, _inline_and_blocks((REPO / doc).read_text())[0]) if c]


def test_the_extractor_reads_commands_and_skips_placeholders():
    lines, spans = _inline_and_blocks(
        "a `python -m fjtune check +experiment=x\nsim.t_end=1` b `python -m fjtune simulate +experiment=NAME`\n"
        "```bash\npip install -e . && python -m fjtune simulate +experiment=x   # why\n"
        "python -m fjtune sweep -m +experiment=x \\\n  gains.k2=5,10 > log\n"
        "python -m fjtune worst +experiment=x [worst.budget=N]\n```\n"
    )
    got = [_command(c) for c in lines + spans]
    assert [g for g in got if g] == [
        ["simulate", "+experiment=x"],
        ["sweep", "-m", "+experiment=x", "gains.k2=5,10"],
        ["check", "+experiment=x", "sim.t_end=1"],
    ]
    assert _command("python -m fjtune VERB --help") is None
    assert _command("python -m fjtune robot import FILE.urdf") is None
    assert _command("python -m fjtune simulate +experiment=x montecarlo.draw=I") is None


def _small(args: list[str]) -> list[str]:
    """The printed arguments with the verb's size overrides appended (multirun: a search
    sweeper's trials too)."""
    verb, flags = args[0], set(args[1:])
    if flags & {"--help", "-h", "--hydra-help", "--info", "--cfg", "-c"}:
        return args
    extra = list(SMALL.get(verb, []))
    if verb == "sweep":
        extra += _small_axes(args)
    if verb == "tune" and any(a.startswith("tune.front=") for a in args):
        extra.append("tune.front=2")
    if any(a.startswith("hydra/sweeper=") for a in args):
        extra.append("hydra.sweeper.n_trials=2")
    return args + extra


def _small_axes(args: list[str]) -> list[str]:
    """Two values per axis of the sweep the arguments select (whatever spec it is)."""
    from fjtune.config import compose

    fixed = [a for a in args[1:] if not a.startswith("-") and "," not in a.partition("=")[2]]
    (cfg,) = compose(fixed, verb="sweep")
    out = []
    for i, axis in enumerate(cfg.sweep.axes):
        if axis.values is not None and len(axis.values) > 2:
            out.append(f"sweep.axes.{i}.values=[{axis.values[0]},{axis.values[-1]}]")
        elif axis.num is not None and axis.num > 2:
            out.append(f"sweep.axes.{i}.num=2")
    return out


COMMANDS = printed_commands()


def _param(doc: str, args: list[str]):
    slow = args[0] in SLOW_VERBS or any(a.startswith(SLOW_KEYS) for a in args)
    marks = [pytest.mark.slow] if slow else []
    return pytest.param(args, id=f"{doc}: {shlex.join(args)}", marks=marks)


def test_the_documents_print_commands():
    assert any(args[0] == "simulate" for _, args in COMMANDS), COMMANDS
    assert any("-m" in args or "--multirun" in args for _, args in COMMANDS), COMMANDS


@pytest.mark.parametrize("args", [_param(d, a) for d, a in COMMANDS])
def test_printed_command_runs(args, tmp_path):
    # From another folder, this checkout's fjtune (not whichever one is installed).
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    for source, target in copies():
        shutil.copyfile(REPO / source, tmp_path / target)
    r = run_cli(*_small(args), cwd=tmp_path, env={"PYTHONPATH": path})
    assert r.returncode == 0, f"{shlex.join(args)}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr, r.stderr[-4000:]
    if args[0] in ("-h", "--help") or "--help" in args:
        assert r.stdout.strip()
        return
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.name not in {t for _, t in copies()}]
    assert any("results" in p.relative_to(tmp_path).parts for p in written), written
    for run in {p.parent.parent for p in written if p.parent.name == ".hydra"}:
        assert str(run.relative_to(tmp_path)) in r.stdout, f"the output does not say where {run} went:\n{r.stdout}"
    assert not [p for p in written if p.suffix == ".log" and p.stat().st_size == 0]
    assert "refinement nan" not in r.stdout
    if ("-m" in args or "--multirun" in args) and args[0] == "sweep":
        assert list(tmp_path.glob("results/runs/multirun/**/aggregate.csv")), written
