"""Configuration of ``python -m fjtune check`` (Theorem 3.1)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class CheckConfig:
    delta_mode: str = "printed"  # "printed" (40)-(42) or "tight"
