"""fjtune: Chang & Wu's observer-based robust tracking controller for flexible-joint robots
with time delays, as a batched JAX simulation for sweeps, Theorem 3.1 checks and tuning.

    problem = fjtune.load("two_link", "gains.scale=2")     # as python -m fjtune composes it
    res = fjtune.simulate(problem, problem.batch(64))        # res.metrics: a fjtune.Metrics of numpy arrays

Importing fjtune changes nothing in the process: no environment variable, no JAX option.
``fjtune.configure()`` sets up what the command line runs with (one XLA CPU device per core,
float64 everywhere, each loop compiled whole, compiled programs kept in ``.cache/jax``); call it
first, before any JAX computation, or leave JAX's defaults (``load`` and ``simulate`` still
compute in float64, the same numbers, slower for small batches).
"""

from .config import Config, load
from .errors import FjtuneError
from .model import Plant, PlantParams, Reference, Robot, load_robot, shipped_robots
from .runtime import configure
from .sim.metrics import Metrics, summarize
from .sim.params import GAIN_NAMES, SimParams, SimSettings, broadcast, stack
from .sim.problem import Problem
from .sim.simulate import SimResult, simulate
from .sim.status import Status

__all__ = [
    "load",
    "Problem",
    "simulate",
    "SimResult",
    "Metrics",
    "configure",
    "Status",
    "Config",
    "FjtuneError",
    "SimParams",
    "SimSettings",
    "broadcast",
    "stack",
    "summarize",
    "GAIN_NAMES",
    "ROBOTS",
    "SINGLE_LINK",
    "TWO_LINK",
    "Plant",
    "PlantParams",
    "Reference",
    "Robot",
    "load_robot",
    "shipped_robots",
]


def __getattr__(name: str):
    """``ROBOTS``, ``SINGLE_LINK``, ``TWO_LINK``: the shipped robot specs, read when first asked for."""
    from . import model

    if name in ("ROBOTS", "SINGLE_LINK", "TWO_LINK"):
        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
