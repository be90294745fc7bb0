"""Imports run one way: no module of fjtune imports a layer above its own.

Layers, lowest first: errors, io (and runtime, provenance, fusion) -> model -> control -> sim -> config
-> (theory, study, tune, worst) -> report -> verbs -> cli. Inside the (theory, study, tune,
worst) layer study and tune may use theory (a sweep's summary gets Theorem 3.1's columns,
tune.json the check of each tuned design), theory uses none of them; tune may use worst (its
adversary), worst uses none of them; study and tune share the Monte-Carlo draws through sim. The package root (fjtune/__init__.py, the public entry) stands at
the config layer. Every import counts: at module level, inside functions, under TYPE_CHECKING.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "fjtune"

LAYERS = {
    "errors": 0,
    "io": 0,
    "runtime": 0,
    "provenance": 0,
    "fusion": 0,
    "model": 1,
    "control": 2,
    "sim": 3,
    "config": 4,
    "": 4,  # "": the package root
    "theory": 5,
    "study": 5,
    "tune": 5,
    "worst": 5,
    "report": 6,
    "verbs": 7,
    "cli": 8,
    "__main__": 8,
}
# Same-layer packages that may not import each other: (importer, imported).
PEERS_APART = {
    ("theory", "study"),
    ("theory", "tune"),
    ("tune", "study"),
    ("study", "tune"),
    ("theory", "worst"),
    ("worst", "study"),
    ("study", "worst"),
    ("worst", "tune"),
    ("worst", "theory"),
}


def part(module: str) -> str:
    """The top-level part of fjtune a dotted module name belongs to ("" for fjtune itself)."""
    names = module.split(".")
    assert names[0] == "fjtune", module
    return names[1] if len(names) > 1 else ""


def imported(module: str, is_package: bool, tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module name) of every fjtune import anywhere in ``tree``; ``from X import
    name`` counts as X.name, which is X itself when name is not a submodule (same part)."""
    here = module.split(".") if is_package else module.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "fjtune"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == "fjtune":
                out += [(node.lineno, f"{target}.{a.name}" if target == "fjtune" else target) for a in node.names]
    return list(dict.fromkeys(out))


def violations(module: str, is_package: bool, source: str) -> list[str]:
    """Every upward (or forbidden peer) import of one module's source, as readable lines."""
    mine = part(module)
    bad = []
    for line, target in imported(module, is_package, ast.parse(source)):
        theirs = part(target)
        if theirs not in LAYERS:  # fjtune.X where X is a name the root re-exports
            theirs = ""
        if LAYERS[theirs] > LAYERS[mine] or (mine, theirs) in PEERS_APART:
            bad.append(f"{module}:{line} imports {target} ({theirs or 'fjtune'} above {mine or 'fjtune'})")
    return bad


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        names = list(rel.parts)
        is_package = names[-1] == "__init__"
        if is_package:
            names = names[:-1]
        yield ".".join(names), is_package, path


def test_every_module_has_a_layer():
    unknown = {part(m) for m, _, _ in modules()} - set(LAYERS)
    assert not unknown, f"add these parts of fjtune to LAYERS: {sorted(unknown)}"


def test_no_module_imports_a_layer_above_its_own():
    bad = [v for m, pkg, path in modules() for v in violations(m, pkg, path.read_text())]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "module,package,source,expected",
    [
        ("fjtune.sim.metrics", False, "from ..config import Config", 1),  # relative, upward
        ("fjtune.config.validate", False, "def f():\n    from fjtune.verbs import sweep", 1),  # inside a function
        (
            "fjtune.model.plant",
            False,
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import fjtune.sim.params",
            1,
        ),
        ("fjtune.tune.space", False, "from ..sim.montecarlo import draw", 0),  # downward
        ("fjtune.tune", True, "from . import objective\nfrom ..study.grid import Grid", 1),  # a peer kept apart
        ("fjtune.study.tables", False, "from ..theory import certify", 0),  # an allowed peer
        ("fjtune.theory.chain", False, "from ..tune.space import Space", 1),  # theory uses no peer
        ("fjtune.errors", False, "from fjtune import load", 1),  # the root stands at config
    ],
)
def test_the_scan_finds_upward_imports(module, package, source, expected):
    assert len(violations(module, package, source)) == expected
