"""The config layer: the structured schema, its validation, its translation into numerics, and
composing it from ``conf/`` (``load``, ``compose``) as the command line does.

- :mod:`.schema`: every section's dataclass (it imports no other part of fjtune);
- :mod:`.validate`: every value's range, one-line FjtuneError on bad input;
- :mod:`.numerics`: config -> robot, one member's SimParams, SimSettings (``problem_from``);
- :mod:`.compose`: Hydra's compose API (``load``, ``compose``, ``jobs``).
"""

from .compose import CONF_DIR, Job, compose, jobs, load, load_config, register
from .experiments import names
from .numerics import (
    auto_step,
    delay_bounds,
    gains_of,
    params_from,
    per_joint,
    problem_from,
    robot_of,
    settings_from,
    step_control_from,
)
from .schema import AxisConfig, CheckConfig, Config, ConstantsConfig, MonteCarloConfig, SweepConfig, TuneConfig
from .validate import require_choice, require_positive, validate

__all__ = [
    "CONF_DIR",
    "Job",
    "compose",
    "jobs",
    "load",
    "load_config",
    "register",
    "names",
    "delay_bounds",
    "gains_of",
    "params_from",
    "per_joint",
    "problem_from",
    "robot_of",
    "settings_from",
    "step_control_from",
    "auto_step",
    "AxisConfig",
    "CheckConfig",
    "Config",
    "ConstantsConfig",
    "MonteCarloConfig",
    "SweepConfig",
    "TuneConfig",
    "require_choice",
    "require_positive",
    "validate",
]
