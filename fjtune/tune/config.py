"""Configuration of ``python -m fjtune tune`` (every key has a default; see fjtune.tune.run)."""

from __future__ import annotations

import dataclasses
from dataclasses import field


@dataclasses.dataclass
class TuneConfig:
    # -- budget ------------------------------------------------------------------------------
    steps: int = 100  # gradient evaluations (one optax update after each but the last)
    train_seeds: int = 8  # training batch: Monte-Carlo sample ids 0 .. train_seeds-1
    heldout_seeds: int = 64  # held-out batch: ids heldout_start .. heldout_start+heldout_seeds-1
    heldout_start: int = 1_000_000  # far from the training ids, so changing train_seeds keeps them disjoint
    t_end: float | None = None  # horizon of the training runs; None: sim.t_end (held out: always sim.t_end)
    # -- search space: the six gains k1 k2 k01 k3 k4 k02, in log space ----------------------
    start: list[float] | None = None  # None: the experiment's gains
    lower: list[float] | None = None  # six absolute bounds; None: lower_factor * start
    upper: list[float] | None = None  # None: upper_factor * start
    lower_factor: float = 0.1
    upper_factor: float = 10.0
    freeze: list[str] = field(default_factory=list)  # gain names held at their start
    # -- objective ---------------------------------------------------------------------------
    error: str = "rms"  # "rms": RMS tracking error over the settle window; "ise": its integral of |e|^2
    torque_weight: float = 0.5  # weight of the RMS torque term
    normalize: bool = True  # divide both terms by their training means at the start gains
    cvar_alpha: float = 0.0  # 0: mean over members; a in (0, 1): CVaR_a, the mean of the worst 1-a
    failure_penalty: float = 100.0  # cost of a member that diverged or turned non-finite
    # -- optimiser ---------------------------------------------------------------------------
    optimizer: str = "adam"  # an optax optimiser by name (fjtune.tune.loop.OPTIMIZERS)
    lr: float = 0.1  # in log-gain units: 0.1 moves a gain by about 10 % a step
    clip_norm: float | None = None  # clip the gradient's global norm first
    max_bad_steps: int = 5  # non-finite steps in a row that are skipped before one is taken
    patience: int = 15  # stop after this many steps without a relative improvement of min_delta
    min_delta: float = 1e-3
    gradient: str = "sensitivity"  # "sensitivity": hand-written forward sensitivities; "jacfwd": jax.jacfwd
    chunk_size: int | None = None  # training members per compiled call; None: from sim.memory_budget_mb
