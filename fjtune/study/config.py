"""Configuration of ``python -m fjtune sweep``."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class SweepConfig:
    seeds: int = 1
