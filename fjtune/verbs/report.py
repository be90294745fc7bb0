"""``python -m fjtune report``: regenerate the curated results (``results/``) of both examples.

The experiment is irrelevant (``NEEDS_EXPERIMENT = False``: the command line names the job
``report``); :func:`fjtune.report.curated.build_report` does the work.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from ..io import check_writable
from ..report.curated import build_report, results_dir

NEEDS_EXPERIMENT = False


def validate(cfg: Config) -> None:
    """The results directory must be writable (FJTUNE_RESULTS_DIR, else the repository's ``results/``)."""
    check_writable(results_dir(), "FJTUNE_RESULTS_DIR")


def main(cfg: Config, outdir: Path) -> dict:
    out = results_dir()
    facts = build_report(out)
    print(f"report: {len(list((out / 'figures').glob('*.png')))} figures in {facts['seconds']:.0f} s -> {out}")
    return facts
