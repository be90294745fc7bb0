"""Configuration of ``python -m fjtune tune``."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class TuneConfig:
    steps: int = 100
