"""Command-line edge: ``python -m fjtune VERB +experiment=NAME [overrides] [-m]``.

Every job's config is composed and validated before Hydra creates a directory, so bad input
costs one line on stderr, exit code 2, and nothing written. Each verb is a function
``run(cfg: Config, outdir: Path)``; errors inside jitted code come back as values (statuses) and
only bad input raises, as :class:`FjtuneError`.
"""

from __future__ import annotations

import importlib
import logging
import os
import re
import shutil
import sys
from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
SWEEPS_DIR = Path(__file__).resolve().parent.parent / "sweeps"

VERBS = {
    "simulate": "fjtune.sim.run:run",
    "sweep": "fjtune.study.run:run",
    "check": "fjtune.theory.run:run",
    "tune": "fjtune.tune.run:run",
    "report": "fjtune.report.run:run",
}
# Hydra flags that take a value (the value is not an override).
_VALUED_FLAGS = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name",
                 "-cn", "--config-dir", "-cd", "--experimental-rerun"}
_INFO_FLAGS = {"--help", "-h", "--hydra-help", "--info", "-i", "--version", "--shell-completion", "-sc"}

USAGE = f"usage: python -m fjtune {{{'|'.join(VERBS)}}} +experiment=NAME [key=value ...] [-m]"


def _fail(msg: str) -> None:
    print(f"fjtune: error: {msg}", file=sys.stderr)
    sys.exit(2)


def _load(verb: str):
    mod, fn = VERBS[verb].split(":")
    return getattr(importlib.import_module(mod), fn)


def _split(args: list[str]) -> tuple[list[str], bool, bool]:
    """(overrides, multirun?, info-only?) from the arguments after the verb."""
    overrides, multirun, info, skip = [], False, False, False
    for a in args:
        if skip:
            skip = False
        elif a in ("-m", "--multirun"):
            multirun = True
        elif a in _VALUED_FLAGS:
            skip = True
        elif a in _INFO_FLAGS or a.split("=")[0] in _INFO_FLAGS:
            info = True
        elif not a.startswith("-"):
            overrides.append(a)
    return overrides, multirun, info


def _explain(exc: BaseException, overrides: list[str]):
    """A Hydra / OmegaConf composition error as a one-line FjtuneError (key, value, allowed)."""
    from hydra.errors import MissingConfigException
    from omegaconf import OmegaConf
    from omegaconf.errors import ValidationError

    from .config import Config
    from .errors import FjtuneError

    def given(key):
        for o in overrides:
            k, _, v = o.lstrip("+~").partition("=")
            if k == key:
                return v
        return None

    chain, e = [], exc
    while e is not None and e not in chain:
        chain.append(e)
        e = e.__cause__ or e.__context__
    for e in chain:
        if isinstance(e, MissingConfigException) and e.options is not None:
            group, _, name = (e.missing_cfg_file or "").rpartition("/")
            return FjtuneError(group or "config", name, f"unknown; one of {', '.join(sorted(e.options))}")
        if isinstance(e, ValidationError) and getattr(e, "full_key", None):
            return FjtuneError(e.full_key, given(e.full_key), str(e).splitlines()[0])
        key = re.match(r"Could not override '([^']+)'", str(e))
        if key:
            parent = key.group(1).rpartition(".")[0]
            node = OmegaConf.select(OmegaConf.structured(Config), parent) if parent else OmegaConf.structured(Config)
            keys = ", ".join(node.keys()) if node is not None and hasattr(node, "keys") else "see conf/"
            return FjtuneError(key.group(1), given(key.group(1)), f"unknown key; keys here: {keys}")
    text = " ".join(str(exc).replace("Set the environment variable HYDRA_FULL_ERROR=1 for a complete stack trace.", "").split())
    return FjtuneError("overrides", " ".join(overrides), text)


def job_overrides(overrides: list[str], multirun: bool) -> list[list[str]]:
    """The override list of every job a (multi)run would launch."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    if not multirun:
        return [overrides]
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def default_name(verb: str, overrides: list[str]) -> list[str]:
    """A verb whose module sets ``NEEDS_EXPERIMENT = False`` runs without +experiment (name=VERB)."""
    needs = getattr(importlib.import_module(VERBS[verb].split(":")[0]), "NEEDS_EXPERIMENT", True)
    given = any(o.lstrip("+~").split("=")[0] in ("experiment", "name") for o in overrides)
    return overrides if needs or given else [*overrides, f"name={verb}"]


def compose_jobs(verb: str, overrides: list[str], multirun: bool = False):
    """Compose and validate every job's config; raise FjtuneError on the first bad one."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    from .config import register, validate
    from .errors import FjtuneError

    register()
    GlobalHydra.instance().clear()
    jobs = []
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None, job_name=verb):
            for ov in job_overrides(default_name(verb, overrides), multirun):
                cfg = compose("config", overrides=ov, return_hydra_config=True)
                if OmegaConf.is_missing(cfg, "name"):
                    from .experiments import names

                    raise FjtuneError("+experiment", None, f"required: one of {', '.join(names())}")
                HydraConfig.instance().set_config(cfg)  # lets ${hydra:...} resolve
                out = cfg.hydra.sweep.dir if multirun else cfg.hydra.run.dir
                with open_dict(cfg):
                    del cfg["hydra"]
                c = validate(cfg)
                check = getattr(importlib.import_module(VERBS[verb].split(":")[0]), "validate", None)
                if check is not None:
                    check(c)
                jobs.append((c, Path(str(out))))
    except FjtuneError:
        raise
    except Exception as exc:  # Hydra / OmegaConf composition errors: one line
        raise _explain(exc, overrides) from None
    finally:
        GlobalHydra.instance().clear()
    for _, out in jobs:
        _check_writable(out)
    return jobs


def _check_writable(out: Path) -> None:
    from .errors import FjtuneError

    p = out.resolve()
    while not p.exists():
        p = p.parent
    if not (p.is_dir() and os.access(p, os.W_OK | os.X_OK)):
        raise FjtuneError("hydra.run.dir", str(out), f"not writable ({p} is not a writable directory)")


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in VERBS:
        _fail(f"verb={argv[0] if argv else None!r}: must be one of {', '.join(VERBS)}. {USAGE}")
    verb, rest = argv[0], argv[1:]
    overrides, multirun, info = _split(rest)
    from .errors import FjtuneError

    if not info:
        try:
            compose_jobs(verb, overrides, multirun)
        except FjtuneError as e:
            _fail(str(e))
    _hydra_main(verb, default_name(verb, rest))


def _hydra_main(verb: str, rest: list[str]) -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from .config import register, validate
    from .errors import FjtuneError

    register()
    run = _load(verb)

    @hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
    def task(cfg) -> None:
        logging.getLogger("jax").setLevel(logging.WARNING)  # no backend-probing chatter
        out = Path(HydraConfig.get().runtime.output_dir)
        try:
            run(validate(cfg), out)
        except FjtuneError as e:
            shutil.rmtree(out, ignore_errors=True)  # nothing half-written
            _fail(str(e))

    sys.argv = [f"fjtune-{verb}", *rest, f"hydra.job.name={verb}"]
    task()
