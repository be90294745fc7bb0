"""What a newcomer meets first at the command line: a hint for a config group given without
its +, the extra to install for a missing plugin, where each verb's files went, the help."""

import json
import re
import sys

import fjtune.config
from fjtune.cli import main

from helpers import REPO, assert_refused, run_cli


def test_experiment_without_plus_suggests_the_plus(tmp_path, capsys):
    assert_refused(
        ["simulate", "experiment=two_link", f"hydra.run.dir={tmp_path / 'run'}"],
        "+experiment=two_link",
        tmp_path,
        capsys,
    )


def test_optuna_sweeper_without_the_extra_names_the_extra(tmp_path, capsys, monkeypatch):
    # No Hydra plugin installed at all: not even the hydra_plugins namespace package exists.
    monkeypatch.setitem(sys.modules, "hydra_plugins", None)
    monkeypatch.delitem(sys.modules, "hydra_plugins.hydra_optuna_sweeper", raising=False)
    assert_refused(
        [
            "tune",
            "-m",
            "+experiment=two_link",
            "hydra/sweeper=fjtune_optuna",
            "tune.mode=evaluate",
            f"hydra.sweep.dir={tmp_path / 'sweep'}",
        ],
        "pip install 'fjtune[optuna]'",
        tmp_path,
        capsys,
    )


def test_tuner_that_never_leaves_the_start_says_so(tmp_path):
    # Every member "diverges" at once (a threshold below the reference's amplitude), so every
    # training draw fails at every evaluation; unnormalised, the cost is the failure penalty.
    out = tmp_path / "run"
    r = run_cli(
        "tune",
        "+experiment=two_link",
        "sim.t_end=0.5",
        "tune.steps=2",
        "tune.train_seeds=2",
        "tune.heldout_seeds=2",
        "tune.heldout_candidates=1",
        "sim.divergence_threshold=1e-3",
        "tune.normalize=false",
        "sim.progress=false",
        f"hydra.run.dir={out}",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    warned = [line for line in r.stderr.splitlines() if line.startswith("fjtune: warning: the training cost stayed")]
    assert len(warned) == 1 and "every training draw failed" in warned[0] and "gains.scale" in warned[0], r.stderr
    record = json.loads((out / "tune.json").read_text())
    assert record["warning"] == warned[0].removeprefix("fjtune: warning: ")
    assert record["training"]["cost"] == [100.0, 100.0]
    assert str(out) in r.stdout  # where the files went
    assert not list(out.glob("*.log"))  # nothing was logged: no empty tune.log


def test_help_lists_the_experiments_robots_and_sweep_specs(capsys):
    main(["--help"])
    out = capsys.readouterr().out
    for folder in (REPO / "conf" / "experiment", REPO / "conf" / "robot", REPO / "sweeps" / "sweep"):
        for p in folder.glob("*.yaml"):
            assert re.search(rf"\b{p.stem}\b", out), (p, out)
    # Each heading's KEY=NAME is a key that composes: the robots' heading once named a key
    # ("robot=") that the config does not have.
    keys = re.findall(r"^\w[\w ]* \((\S+)=NAME[^)]*\):$", out, re.MULTILINE)
    assert keys == ["+experiment", "plant.robot", "sweep"], out
    fjtune.config.load_config("single_link", *(f"{k}={v}" for k, v in zip(keys[1:], ("single_link", "delays"))))


def _trailing_comments(cls: str) -> dict[str, str]:
    """field -> the comment at the end of its line, read from the schema's text (not its code)."""
    text = (REPO / "fjtune" / "config" / "schema.py").read_text()
    body = text.split(f"class {cls}:", 1)[1].split("\n\n\n", 1)[0]
    return dict(re.findall(r"^    (\w+): [^#\n]*?  # (.+)$", body, re.MULTILINE))


def test_verb_help_prints_its_own_keys_with_their_comments_and_values(capsys):
    main(["sweep", "--help"])
    out = capsys.readouterr().out
    notes = _trailing_comments("SweepConfig")
    assert len(notes) > 5
    for name, note in notes.items():
        (line,) = [x for x in out.splitlines() if x.strip().startswith(f"sweep.{name} = ")]
        assert line.rstrip().endswith(note.strip()), (line, note)
    assert "sweep.seeds = 16 " in out  # conf/'s default spec, gain_scale
    assert "tune.steps" not in out and "check.mode" not in out  # other verbs' keys
    main(["tune", "+experiment=two_link", "tune.steps=7", "--help"])
    out = capsys.readouterr().out
    assert re.search(r"^  tune\.steps = 7 +gradient evaluations", out, re.MULTILINE) and "plant.robot = two_link" in out
    assert "sweep.seeds =" not in out
    r = run_cli("check", "--help-all")  # Hydra's own help, with the whole config
    assert r.returncode == 0 and "== Config ==" in r.stdout and "sweep:" in r.stdout


def test_a_long_compile_is_announced_once(capsys, monkeypatch):
    import jax
    import jax.numpy as jnp

    from fjtune.sim.compiler import compiling_notice

    def chain(x):  # long enough for XLA to take a noticeable while
        for i in range(60):
            x = jnp.sin(x) * (1 + i * 1e-4) + jnp.cos(x)
        return x

    f = jax.jit(chain)
    x = jnp.zeros(1237)
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # a real compile, not a cache read
    try:
        with compiling_notice("a test program", after=0.0):
            f(x).block_until_ready()
        err = capsys.readouterr().err
        assert re.fullmatch(
            r"fjtune: compiling a test program \.\.\. \d+\.\d s "
            r"\(the first run of this shape; cached for next time\)\n",
            err,
        ), err
        with compiling_notice("a test program", after=0.0):  # compiled: nothing to say
            f(x).block_until_ready()
        assert capsys.readouterr().err == ""
    finally:
        jax.config.update("jax_enable_compilation_cache", before)


def test_notices_of_threads_compiling_at_once_keep_a_line_each(capsys):
    """The report's parts compile in threads: two notices open at once must not run into each
    other's line; each program's time is said on a line that names it."""
    import threading

    import jax
    import jax.numpy as jnp

    from fjtune.sim.compiler import compiling_notice

    def program(k):
        def chain(x):
            for i in range(160):
                x = jnp.sin(x) * (1 + i * 1e-4) + jnp.cos(x) * k
            return x

        return jax.jit(chain)

    started = threading.Barrier(2)
    before = jax.config.jax_enable_compilation_cache
    # the inputs made before: their own small program, compiled inside a notice, would count as
    # that notice's compile and leave the long one unannounced
    inputs = {k: jnp.zeros(1000 + k).block_until_ready() for k in (1, 2)}

    def work(k):
        started.wait()
        with compiling_notice(f"program {k}", after=0.0):
            program(k)(inputs[k]).block_until_ready()

    jax.config.update("jax_enable_compilation_cache", False)
    try:
        threads = [threading.Thread(target=work, args=(k,)) for k in (1, 2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
    lines = capsys.readouterr().err.splitlines()
    timed = r"\d+\.\d s \(the first run of this shape; cached for next time\)"
    for k in (1, 2):
        mine = [line for line in lines if f"program {k}" in line]
        assert any(re.fullmatch(rf"fjtune: compiling program {k}( \.\.\. |: ){timed}", line) for line in mine), lines
    assert all(line.startswith("fjtune: compiling program ") and line.count("compiling") == 1 for line in lines), lines
