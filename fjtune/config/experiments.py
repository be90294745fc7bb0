"""The experiments shipped in ``conf/experiment``: the paper's five cases."""

from pathlib import Path

EXPERIMENT_DIR = Path(__file__).resolve().parents[2] / "conf" / "experiment"


def names() -> list[str]:
    return sorted(p.stem for p in EXPERIMENT_DIR.glob("*.yaml"))
