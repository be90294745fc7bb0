"""Configs composed from ``conf/`` with Hydra's compose API, exactly as the command line does.

:func:`load` is the library's entry: an experiment and overrides in, a :class:`Problem` out.
:func:`compose` gives the validated configs of any verb (the schema is the same for all);
:func:`jobs` adds each job's output directory, for the command line. Nothing is written, no
directory is made or checked by :func:`load` and :func:`compose`, and Hydra's global state is
cleared again before they return (only the schema and the ``sweeps/`` resolver stay registered,
as every composition needs them). Hydra's and OmegaConf's errors come out as one-line
:class:`FjtuneError`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import cast

from omegaconf import OmegaConf, open_dict

from ..errors import FjtuneError
from ..io import shipped
from ..model.spec import conf_dir
from ..sim.problem import Problem
from .experiments import names
from .numerics import problem_from
from .schema import Config
from .validate import validate

CONF_DIR = conf_dir()
SWEEPS_DIR = shipped("sweeps")


def register() -> None:
    """What composing needs first: the schema in Hydra's ConfigStore (``conf/config.yaml``
    extends it) and the resolver ``${fjtune.sweeps_dir:}`` that ``hydra.searchpath`` uses to
    find the sweep specs as an absolute path, whatever the working directory (Hydra reads the
    search path before composing, so the resolver must exist by then)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    if "fjtune_schema.yaml" not in store.repo:  # storing converts the whole schema again
        store.store(name="fjtune_schema", node=Config)
    if not OmegaConf.has_resolver("fjtune.sweeps_dir"):
        OmegaConf.register_new_resolver("fjtune.sweeps_dir", lambda: str(SWEEPS_DIR))


def named(overrides: Sequence[str], verb: str, experiment_required: bool = True) -> list[str]:
    """The overrides, with ``name=VERB`` added for a verb that runs without +experiment."""
    given = any(o.lstrip("+~").split("=")[0] in ("experiment", "name") for o in overrides)
    return list(overrides) if experiment_required or given else [*overrides, f"name={verb}"]


def job_overrides(overrides: Sequence[str], multirun: bool) -> list[list[str]]:
    """The override list of every job a (multi)run would launch."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    if not multirun:
        return [list(overrides)]
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def explain(exc: BaseException, overrides: Sequence[str]) -> FjtuneError:
    """A Hydra / OmegaConf composition error as a one-line FjtuneError (key, value, allowed)."""
    from hydra.errors import MissingConfigException
    from omegaconf.errors import ValidationError

    def given(key):
        for o in overrides:
            k, _, v = o.lstrip("+~").partition("=")
            if k == key:
                return v
        return None

    chain: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and e not in chain:
        chain.append(e)
        e = e.__cause__ or e.__context__
    for e in chain:
        if isinstance(e, FjtuneError):  # raised by a resolver of fjtune's while composing
            return e
        if isinstance(e, MissingConfigException) and e.options is not None:
            group, _, name = (e.missing_cfg_file or "").rpartition("/")
            return FjtuneError(group or "config", name, f"unknown; one of {', '.join(sorted(e.options))}")
        if isinstance(e, ValidationError) and getattr(e, "full_key", None):
            return FjtuneError(str(e.full_key), given(e.full_key), str(e).splitlines()[0])
        key = re.match(r"Could not override '([^']+)'", str(e))
        if key and key.group(1) in _GROUPS:  # a config group given like a key, without its +
            value = given(key.group(1))
            return FjtuneError(
                key.group(1), value, f"unknown key; a config group is added with a +: +{key.group(1)}={value}"
            )
        if key:
            return FjtuneError(key.group(1), given(key.group(1)), unknown_key(key.group(1)))
    text = " ".join(
        str(exc).replace("Set the environment variable HYDRA_FULL_ERROR=1 for a complete stack trace.", "").split()
    )
    return FjtuneError("overrides", " ".join(overrides), text)


# conf/'s groups that no default selects: Hydra appends them with a + (+experiment=NAME).
_GROUPS = ("experiment",)


def unknown_key(key: str) -> str:
    """What is allowed instead of an unknown dotted key: the keys of its nearest section that exists."""
    root = OmegaConf.structured(Config)
    parts = key.split(".")
    for depth in range(len(parts) - 1, -1, -1):
        where = ".".join(parts[:depth])
        node = OmegaConf.select(root, where) if where else root
        if node is not None and hasattr(node, "keys"):
            return f"unknown key; keys {f'of {where}' if where else 'at the top'}: {', '.join(node.keys())}"
    return "unknown key; see conf/ and fjtune/config/schema.py"


@dataclasses.dataclass(frozen=True)
class Job:
    config: Config  # validated
    outdir: Path | None  # hydra.run.dir (hydra.sweep.dir's job directory in a multirun); not made or checked


# Hydra's compose API lives in process-global singletons (GlobalHydra, HydraConfig): one
# composition at a time, so that threads (the report's parts, side by side) may load configs.
_COMPOSING = threading.RLock()


@contextlib.contextmanager
def _composing(verb: str, overrides: Sequence[str]):
    """Hydra's compose API initialised on ``conf/`` for ``verb``: yields Hydra's HydraConfig
    singleton; Hydra / OmegaConf errors come out as one-line FjtuneError, and Hydra's global
    state is as it was afterwards. Holds :data:`_COMPOSING` throughout."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    with _COMPOSING:
        register()
        hydra_config = HydraConfig.instance()
        before = hydra_config.cfg
        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None, job_name=verb):
                yield hydra_config
        except FjtuneError:
            raise
        except Exception as exc:  # Hydra / OmegaConf composition errors: one line
            raise explain(exc, overrides) from None
        finally:
            GlobalHydra.instance().clear()
            hydra_config.cfg = before


def jobs(
    overrides: Sequence[str],
    *,
    verb: str = "simulate",
    multirun: bool = False,
    experiment_required: bool = True,
    outdirs: bool = True,
) -> list[Job]:
    """Compose and validate every job's config (FjtuneError on the first bad one); with
    ``outdirs``, resolve each job's output directory as Hydra would name it for ``verb``."""
    from hydra import compose as hydra_compose

    overrides = named(overrides, verb, experiment_required)
    out = []
    with _composing(verb, overrides) as hydra_config:
        for ov in job_overrides(overrides, multirun):
            cfg = hydra_compose("config", overrides=ov, return_hydra_config=outdirs)
            if OmegaConf.is_missing(cfg, "name"):
                raise FjtuneError("+experiment", None, f"required: one of {', '.join(names())}")
            outdir = None
            if outdirs:
                hydra_config.set_config(cfg)  # lets ${hydra:...} resolve
                outdir = Path(str(cfg.hydra.sweep.dir if multirun else cfg.hydra.run.dir))
                with open_dict(cfg):
                    del cfg["hydra"]
            out.append(Job(validate(cfg), outdir))
    return out


def sweeper(
    overrides: Sequence[str], *, verb: str = "simulate", experiment_required: bool = True, resolve: bool = True
) -> dict:
    """``hydra.sweeper`` of the config the overrides compose (none of them a sweep) as plain
    values, its interpolations resolved or not; FjtuneError, one line, where it does not
    compose or resolve."""
    from hydra import compose as hydra_compose

    overrides = named(overrides, verb, experiment_required)
    with _composing(verb, overrides):
        cfg = hydra_compose("config", overrides=list(overrides), return_hydra_config=True)
        return cast(dict, OmegaConf.to_container(cfg.hydra.sweeper, resolve=resolve))


def compose(
    overrides: Sequence[str], *, verb: str = "simulate", multirun: bool = False, experiment_required: bool = True
) -> list[Config]:
    """The validated config of every job, as ``python -m fjtune VERB overrides`` composes it
    (the verb's own checks of its sections, ``fjtune.verbs.VERB.validate``, are not applied)."""
    return [
        j.config
        for j in jobs(overrides, verb=verb, multirun=multirun, experiment_required=experiment_required, outdirs=False)
    ]


def load_config(experiment: str, *overrides: str) -> Config:
    """The validated config of ``+experiment=EXPERIMENT`` with ``key=value`` overrides.

    The same schema, validation and one-line FjtuneError as the command line; no output
    directory is computed, nothing is written. ``load_config("two_link", "gains.scale=2")``.
    """
    if not isinstance(experiment, str) or "=" in experiment:
        raise FjtuneError("experiment", experiment, f"must be an experiment's name: one of {', '.join(names())}")
    (c,) = compose([f"+experiment={experiment}", *overrides])
    return c


def load(experiment: str, *overrides: str) -> Problem:
    """The configured problem of ``+experiment=EXPERIMENT`` (:func:`load_config`, then
    :func:`~fjtune.config.numerics.problem_from`). ``load("two_link", "gains.scale=2")``."""
    return problem_from(load_config(experiment, *overrides))


def _leaves(tree, prefix: str = "") -> dict[str, object]:
    """A config as dotted key -> value (lists kept whole: a key's value is the list)."""
    if isinstance(tree, dict):
        out: dict[str, object] = {}
        for k, v in tree.items():
            out |= _leaves(v, f"{prefix}{k}.")
        return out
    return {prefix[:-1]: tree}


def _override_value(v) -> str:
    """A value as Hydra's override grammar reads it back exactly (floats by repr)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_override_value(x) for x in v) + "]"
    return repr(v) if isinstance(v, float) else str(v)


def overrides_of(cfg: Config, *, skip: tuple[str, ...] = (), replaced: Sequence[str] = ()) -> list[str]:
    """The ``key=value`` overrides that turn ``+experiment=cfg.name`` into ``cfg``: every key
    whose value differs from the experiment's own, except those starting with one of ``skip``
    and those a replay sets itself (``replaced``: overrides ``key=value``, or ``key=``).
    Read off the config itself, so a replay command is exact however the config was made (the
    command line, ``fjtune.load``, a library call)."""
    (base,) = compose([f"+experiment={cfg.name}"])
    mine, theirs = _leaves(dataclasses.asdict(cfg)), _leaves(dataclasses.asdict(base))
    own = {o.split("=", 1)[0] for o in replaced}
    return [
        f"{k}={_override_value(v)}"
        for k, v in mine.items()
        if not k.startswith(skip) and k not in own and (k not in theirs or theirs[k] != v)
    ]
