"""Command-line edge: ``python -m fjtune VERB +experiment=NAME [overrides] [-m]``.

Every job's config is composed and validated before Hydra creates a directory, so bad input
costs one line on stderr, exit code 2, and nothing written (a search sweeper's jobs, which
follow from earlier results, by their base config and the ends of the search space). Verb VERB
is the module ``fjtune.verbs.VERB``: its ``validate(cfg)`` runs with the composition, its ``main(cfg, outdir)``
inside Hydra's run; errors inside jitted code come back as values (statuses) and only bad input
raises, as :class:`FjtuneError`. JAX is set up (:func:`fjtune.runtime.configure`) first.
"""

from __future__ import annotations

import importlib
import logging
import shutil
import sys
from pathlib import Path

from .verbs import VERBS

# Hydra flags that take a value (the value is not an override).
_VALUED_FLAGS = {
    "--cfg",
    "-c",
    "--package",
    "-p",
    "--config-path",
    "-cp",
    "--config-name",
    "-cn",
    "--config-dir",
    "-cd",
    "--experimental-rerun",
}
_INFO_FLAGS = {"--help", "-h", "--help-all", "--hydra-help", "--info", "-i", "--version", "--shell-completion", "-sc"}

USAGE = f"usage: python -m fjtune {{{'|'.join(VERBS)}}} +experiment=NAME [key=value ...] [-m]"


# The sections every verb that runs a configured closed loop reads; a verb module's
# HELP_SECTIONS, if it has one, says otherwise (its own section, named like it, is added).
SHARED_SECTIONS = ("plant", "gains", "uncertainty", "init", "reference", "controller", "sim", "montecarlo")


def _choices(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def help_text() -> str:
    """The usage, one line per verb, and the experiments, robots and sweep specs there are."""
    from .io import shipped

    width = max(map(len, VERBS))
    lines = [USAGE, "", "verbs:"] + [f"  {v:<{width}}  {what}" for v, what in VERBS.items()]
    for title, folder in (
        ("experiments (+experiment=NAME)", shipped("conf") / "experiment"),
        ("robots (plant.robot=NAME, or a spec file's path)", shipped("conf") / "robot"),
        ("sweep specs (sweep=NAME)", shipped("sweeps") / "sweep"),
    ):
        if _choices(folder):
            lines += ["", f"{title}:", "  " + ", ".join(_choices(folder))]
    from .runtime import CACHE_DIR

    lines += [
        "",
        (
            "files: each run writes under ./results/runs (hydra.run.dir, hydra.sweep.dir), a sweep's chunks "
            "under ./results/sweeps (sweep.store); compiled programs are kept in "
            f"{CACHE_DIR} (JAX_COMPILATION_CACHE_DIR instead, if set)"
        ),
    ]
    lines += [
        "",
        (
            "python -m fjtune VERB --help: the verb's config keys, described, with their values "
            "(VERB --help-all: Hydra's full help and config); README.md: the guide."
        ),
    ]
    return "\n".join(lines)


def verb_help(verb: str, overrides: list[str]) -> str:
    """The verb's own config keys with the schema's descriptions and the values the overrides
    compose (conf/'s defaults without +experiment), grouped by section."""
    from .config import compose
    from .config.describe import section_lines, top_lines
    from .config.schema import Config

    (cfg,) = compose(overrides, verb=verb, experiment_required=False)
    mod = verb_module(verb)
    fields = {f for f in Config.__dataclass_fields__}
    sections = getattr(mod, "HELP_SECTIONS", SHARED_SECTIONS if _needs_experiment(verb) else ())
    sections = [*sections, *([verb] if verb in fields and verb not in sections else [])]
    given = any(o.lstrip("+").startswith("experiment=") for o in overrides)
    lines = [
        USAGE.replace(f"{{{'|'.join(VERBS)}}}", verb),
        f"{verb}: {VERBS[verb]}",
        "",
        "values: "
        + ("as composed from the arguments" if given else "the defaults (+experiment=NAME --help: an experiment's)"),
        *top_lines(cfg),
    ]
    for section in sections:
        lines += ["", *section_lines(cfg, section)]
    lines += [
        "",
        f"python -m fjtune {verb} --help-all: Hydra's help and the whole config; --cfg job: the config a run would get",
    ]
    return "\n".join(lines)


def _fail(msg: str) -> None:
    print(f"fjtune: error: {msg}", file=sys.stderr)
    sys.exit(2)


def verb_module(verb: str):
    return importlib.import_module(f"fjtune.verbs.{verb}")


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


def _needs_experiment(verb: str) -> bool:
    """A verb whose module sets ``NEEDS_EXPERIMENT = False`` runs without +experiment (name=VERB)."""
    return getattr(verb_module(verb), "NEEDS_EXPERIMENT", True)


def _register(verb: str) -> None:
    """What composing needs first: the config layer's schema and resolvers, and the verb's own
    resolvers (``register()`` in its module, if any: e.g. the tune verb's search space)."""
    from .config import register

    register()
    getattr(verb_module(verb), "register", lambda: None)()


def _search_check(verb: str):
    """A search job's check: the verb's validation, and that its job returns a number to
    minimise (the verb module's ``validate_search(cfg)``; a verb without one returns none)."""
    from .errors import FjtuneError

    mod = verb_module(verb)

    def check(cfg, sweeper: str) -> None:
        if not hasattr(mod, "validate_search"):
            raise FjtuneError(
                "hydra.sweeper",
                sweeper.rpartition(".")[2],
                f"minimises the number each job returns, "
                f"and the {verb} verb returns none "
                "(`tune tune.mode=evaluate` does)",
            )
        mod.validate_search(cfg)
        mod.validate(cfg)

    return check


def checked_jobs(verb: str, overrides: list[str], multirun: bool = False):
    """Every job's (config, output directory), composed, validated by the config layer and by
    the verb, the directories writable; FjtuneError on the first bad one. A multirun whose
    sweeper searches (Optuna) has no list of jobs: its base config and the ends of its search
    space are checked instead (:func:`fjtune.config.search.search`), and its one entry is the
    base config with the sweep directory."""
    from .config import jobs
    from .config.search import search
    from .io import check_writable

    _register(verb)
    if multirun:
        searched = search(overrides, verb=verb, experiment_required=_needs_experiment(verb), check=_search_check(verb))
        if searched is not None:
            check_writable(searched.base.outdir, "hydra.sweep.dir")
            return [(searched.base.config, searched.base.outdir)]
    found = jobs(overrides, verb=verb, multirun=multirun, experiment_required=_needs_experiment(verb))
    for job in found:
        verb_module(verb).validate(job.config)
    for job in found:
        check_writable(job.outdir, "hydra.sweep.dir" if multirun else "hydra.run.dir")
    return [(job.config, job.outdir) for job in found]


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(help_text())
        return
    if argv[0] not in VERBS:
        _fail(f"verb={argv[0]!r}: must be one of {', '.join(VERBS)} (python -m fjtune --help)")
    if argv[0] == "robot":  # plain options (a file in, a file out), not Hydra overrides
        return verb_module("robot").cli(argv[1:])
    verb, rest = argv[0], argv[1:]
    overrides, multirun, info = _split(rest)
    from .config.compose import named
    from .errors import FjtuneError
    from .runtime import configure

    if "--help-all" in rest:  # Hydra's own help
        rest = ["--help" if a == "--help-all" else a for a in rest]
    elif "--help" in rest or "-h" in rest:
        try:
            _register(verb)
            print(verb_help(verb, overrides))
        except FjtuneError as e:
            _fail(str(e))
        return
    try:
        configure()
        if not info:
            checked_jobs(verb, overrides, multirun)
    except FjtuneError as e:
        _fail(str(e))
    _hydra_main(verb, named(rest, verb, _needs_experiment(verb)))


def _hydra_main(verb: str, rest: list[str]) -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from .config import CONF_DIR, validate
    from .errors import FjtuneError
    from .runtime import configure

    _register(verb)
    run = verb_module(verb).main

    @hydra.main(config_path=str(CONF_DIR), config_name="config", version_base=None)
    def task(cfg) -> float | None:
        logging.getLogger("jax").setLevel(logging.WARNING)  # no backend-probing chatter
        out = Path(HydraConfig.get().runtime.output_dir)
        try:
            configure()  # again: a launcher's worker process starts without it
            value = run(validate(cfg), out)
        except FjtuneError as e:
            shutil.rmtree(out, ignore_errors=True)  # nothing half-written
            _fail(str(e))
        # A number is the job's value for a search sweeper (Optuna minimises it); the verbs'
        # records stay in their files, not in Hydra's job returns (a launcher would ship them).
        return value if isinstance(value, float) else None

    logging.getLogger("alembic").setLevel(logging.WARNING)  # Optuna's import of it logs its plugins at INFO
    sys.argv = [f"fjtune-{verb}", *rest, f"hydra.job.name={verb}"]
    task()
