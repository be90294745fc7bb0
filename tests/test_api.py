"""The public entry: ``fjtune.load``, ``fjtune.simulate`` on a Problem, ``fjtune.configure``, an
import without side effects, ``gains.scale`` wherever gains are read, and the CLI's help.

Simulations are two_link over 0.2 s (one small compiled program); the subprocesses only import
and compose, or simulate that program.
"""

from __future__ import annotations

import builtins
import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune import FjtuneError, Problem, Status
from fjtune.config import gains_of
from fjtune.control import DifferenceController, ObserverController
from fjtune.sim.params import GAIN_NAMES, broadcast
from fjtune.study.grid import grid_from
from fjtune.study.samples import sample_params

from helpers import REPO, compile_events, run_cli

SHORT = "sim.t_end=0.2"
PAPER_TWO_LINK = np.array([2.0, 10.0, 20.0, 30.0, 40.0, 60.0])


def python(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -c code`` from the repository, with an environment free of JAX and XLA settings."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("XLA_", "JAX_", "FJTUNE_"))}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        env={**clean, **(env or {})},
        capture_output=True,
        text=True,
        timeout=300,
    )


# ---- load -------------------------------------------------------------------------------------


def test_load_gives_a_frozen_problem_of_the_experiment():
    cfg = fjtune.config.load_config("two_link", SHORT)
    p = fjtune.config.problem_from(cfg)
    assert isinstance(p, Problem) and p.robot is fjtune.TWO_LINK and p.controller == ObserverController()
    np.testing.assert_array_equal(np.asarray(p.params.gains), PAPER_TWO_LINK)
    assert p.params.gains.shape == (6,) and p.params.gains.dtype == np.float64
    assert p.settings.t_end == 0.2 and cfg.name == "two_link" and cfg.sim.t_end == 0.2
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.controller = DifferenceController()
    batch = p.batch(3)
    assert batch.gains.shape == (3, 6) and np.all(np.asarray(batch.gains) == PAPER_TWO_LINK)
    diff = fjtune.load("two_link_diff").controller
    assert diff == DifferenceController() and diff.name == "difference"  # the name records write


@pytest.mark.parametrize(
    "experiment,overrides,key",
    [
        ("two_link", ["gains.k1=-1"], "gains.k1"),
        ("two_link", ["gains.scale=0"], "gains.scale"),
        ("two_link", ["gains.k9=1"], "gains.k9"),
        ("two_link", ["sim.precision=float16"], "sim.precision"),
        ("two_link", ["montecarlo.draw=-3"], "montecarlo.draw"),
        ("two_link", ["montecarlo.tau1=[2.0,1.0]"], "montecarlo.tau1"),
        ("two_link", ["montecarlo.tau2=[0.5,3.0]", "montecarlo.draw=0", "sim.tau_max=2"], "sim.tau_max"),
        ("three_link", [], "experiment"),
        ("+experiment=two_link", [], "experiment"),
    ],
)
def test_load_refuses_bad_input_in_one_line(experiment, overrides, key):
    with pytest.raises(FjtuneError) as e:
        fjtune.load(experiment, *overrides)
    assert e.value.key == key and "\n" not in str(e.value), str(e.value)


def test_load_leaves_no_hydra_state_and_touches_no_file(tmp_path, monkeypatch):
    """A read-only checkout: no directory made, no file opened for writing, from a read-only cwd."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    attempts = []

    def refuse(*args, **kwargs):
        attempts.append(args)
        raise PermissionError("read-only checkout")

    real_open = builtins.open

    def read_only_open(file, mode="r", *args, **kwargs):
        if any(c in mode for c in "wax+"):
            refuse(file, mode)
        return real_open(file, mode, *args, **kwargs)

    runs = REPO / "results" / "runs"
    before = sorted(runs.rglob("*")) if runs.exists() else None
    cwd = tmp_path / "ro"
    cwd.mkdir()
    cwd.chmod(0o555)
    monkeypatch.chdir(cwd)
    for target, name in ((os, "makedirs"), (os, "mkdir"), (pathlib.Path, "mkdir")):
        monkeypatch.setattr(target, name, refuse)
    monkeypatch.setattr(builtins, "open", read_only_open)
    p = fjtune.load("two_link", SHORT, "gains.scale=2")
    monkeypatch.undo()
    assert not attempts and np.all(np.asarray(p.params.gains) == 2 * PAPER_TWO_LINK)
    assert list(cwd.iterdir()) == []
    assert (sorted(runs.rglob("*")) if runs.exists() else None) == before
    assert not GlobalHydra.instance().is_initialized() and not HydraConfig.initialized()


# ---- simulate on a Problem ------------------------------------------------------------------


@pytest.fixture(scope="module")
def problem():
    return fjtune.load("two_link", SHORT)


def test_load_from_several_threads_at_once_gives_each_its_own_config():
    """Hydra composes through process-global singletons; threads (the report's parts side by
    side) load at the same time and each gets the config it asked for, as loaded alone."""
    from concurrent.futures import ThreadPoolExecutor

    asks = [(name, f"gains.scale={s}") for name in ("single_link", "two_link", "two_link_diff") for s in (1, 2, 3)]
    alone = [fjtune.config.load_config(*a) for a in asks]
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads take turns often: without the lock, 1-3 of 3 rounds failed
    try:
        with ThreadPoolExecutor(len(asks)) as pool:
            for _ in range(3):
                assert list(pool.map(lambda a: fjtune.config.load_config(*a), asks)) == alone
    finally:
        sys.setswitchinterval(switch)


def test_simulate_a_problem_is_simulate_of_its_parts(problem):
    res = fjtune.simulate(problem)
    parts = fjtune.simulate(
        problem.robot, broadcast(problem.params, 1), controller=problem.controller, settings=problem.settings
    )
    assert res.metrics.rms_error.shape == (1,) and Status.is_ok(res.metrics.status).all()
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "status", "t_final"):
        np.testing.assert_array_equal(res.metrics.column(k), parts.metrics.column(k), err_msg=k)


def test_the_readmes_python_example_runs_and_its_gain_scale_is_gains_scale():
    """The README's Python block, run as written but over 0.2 s: its comments hold (numpy
    arrays of 512, the four labels, a step and a margin per member), and its gain scale done by
    array arithmetic gives members 0 and 511 (scales 0.5 and 2, exact) the numbers to the bit of
    the config's gains.scale=0.5 and =2, composed and simulated alone: a second path."""
    text = (REPO / "README.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    assert '"sim.t_end=10"' in code
    scope: dict = {}
    exec(code.replace('"sim.t_end=10"', f'"{SHORT}"'), scope)
    res = scope["res"]
    for key in ("ultimate_bound", "rms_error", "dt", "step_margin", "status"):
        assert isinstance(res.metrics.column(key), np.ndarray) and res.metrics.column(key).shape == (512,), key
    assert set(Status.labels(res.metrics.status)) <= {"ok", "diverged", "non-finite", "unresolved"}
    assert (res.metrics.dt > 0).all() and (res.metrics.dt <= scope["problem"].step.dt_max).all()
    assert np.isfinite(res.metrics.step_margin).all()
    for i, scale in ((0, "0.5"), (511, "2")):
        alone = fjtune.simulate(fjtune.load("two_link", SHORT, f"gains.scale={scale}"))
        for key in ("rms_error", "ultimate_bound", "peak_torque", "dt", "status"):
            np.testing.assert_array_equal(
                res.metrics.column(key)[i], alone.metrics.column(key)[0], err_msg=(scale, key)
            )


def test_simulate_keywords_override_the_problem(problem):
    shorter = dataclasses.replace(problem.settings, t_end=0.1)
    batch = problem.batch(2)
    res = fjtune.simulate(problem, batch.replace(gains=batch.gains * np.array([[1.0], [2.0]])), settings=shorter)
    np.testing.assert_array_equal(res.metrics.t_final, [0.1, 0.1])
    assert res.metrics.rms_error[0] != res.metrics.rms_error[1]
    with pytest.raises(FjtuneError, match="params"):
        fjtune.simulate(problem.robot)


def test_simulate_returns_its_measures_as_a_typed_record(problem):
    """``SimResult.metrics`` is a frozen fjtune.Metrics, one (B,) array per field; its helpers
    give the columns by name in field order, some members, and the ok mask."""
    batch = problem.batch(3)
    m = fjtune.simulate(problem, batch.replace(gains=batch.gains * np.array([[1.0], [2.0], [3.0]]))).metrics
    assert isinstance(m, fjtune.Metrics)
    names = [f.name for f in dataclasses.fields(fjtune.Metrics)]
    assert list(m.as_dict()) == names and all(v.shape == (3,) for v in m.as_dict().values())
    np.testing.assert_array_equal(m.ok, Status.is_ok(m.status))
    some = m.take(np.array([2, 0]))
    for k in names:
        np.testing.assert_array_equal(some.column(k), m.column(k)[[2, 0]], err_msg=k)
    with pytest.raises(KeyError, match="rms_eror"):
        m.column("rms_eror")
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.dt = m.dt


def test_a_member_too_big_for_the_memory_budget_is_refused_before_the_run(problem):
    """A step so small that one member's delay buffer passes sim.memory_budget_mb is a one-line
    error naming the key, not an allocation failure inside XLA; the budget's own size says how
    much one member needs (the buffer holds tau_max / dt grid points of 6n numbers, twice)."""
    need = 2 * problem.settings.buffer_len * 6 * problem.robot.n * 8 / 2**20
    with pytest.raises(FjtuneError, match=r"sim\.memory_budget_mb.*needs") as err:
        fjtune.simulate(problem, memory_budget_mb=need / 2)
    assert "\n" not in str(err.value)
    assert Status.is_ok(fjtune.simulate(problem, memory_budget_mb=need * 2).metrics.status).all()


# ---- gains.scale wherever gains are read -------------------------------------------------------


def test_gains_scale_multiplies_the_gains_of_load_tune_and_check():
    cfg = fjtune.config.load_config("two_link", SHORT, "gains.scale=2")
    scaled = fjtune.config.problem_from(cfg)
    np.testing.assert_array_equal(np.asarray(scaled.params.gains), 2 * PAPER_TWO_LINK)
    np.testing.assert_array_equal(gains_of(cfg), 2 * PAPER_TWO_LINK)
    # tune starts from the scaled gains: a box around the paper's gains misses them
    from fjtune.verbs import tune as tune_verb

    box = [f"tune.lower={(PAPER_TWO_LINK / 1.5).tolist()}", f"tune.upper={(PAPER_TWO_LINK * 1.5).tolist()}"]
    tune_verb.validate(fjtune.config.load_config("two_link", *box))
    with pytest.raises(FjtuneError, match="tune.start"):
        tune_verb.validate(fjtune.config.load_config("two_link", "gains.scale=2", *box))
    # check: Theorem 3.1's record is at the scaled gains
    from fjtune.theory.certificate import certificate

    rec = certificate(fjtune.config.load_config("single_link", "gains.scale=3"))
    assert rec["gains"] == {g: 3 * v for g, v in zip(GAIN_NAMES, [2.0, 10.0, 20.0, 40.0, 60.0, 80.0])}


def test_a_sweep_axis_composes_with_gains_scale():
    """Axes are config keys: gains.k2=5 at gains.scale=2 simulates k2 = 10; the gains.scale axis
    multiplies on top of the config's scale."""
    for axis, value, expect in (
        ("gains.k2", 5.0, np.array([4.0, 10.0, 40.0, 60.0, 80.0, 120.0])),
        ("gains.scale", 1.5, 3 * PAPER_TWO_LINK),
    ):
        cfg = fjtune.config.load_config(
            "two_link", SHORT, "gains.scale=2", "sweep.seeds=0", f"sweep.axes=[{{key:{axis},values:[{value}]}}]"
        )
        grid = grid_from(cfg.sweep)
        p = fjtune.config.problem_from(cfg)
        got = sample_params(p.params, grid, cfg.montecarlo, cfg.seed, np.arange(1), cfg.gains.scale)
        np.testing.assert_array_equal(np.asarray(got.gains[0]), expect, err_msg=axis)


# ---- configure and a side-effect-free import -----------------------------------------------------


def test_import_changes_no_environment_or_jax_option():
    code = (
        "import json, os, jax\n"
        "state = lambda: [os.environ.get('XLA_FLAGS'), jax.config.jax_enable_x64, "
        "jax.config.jax_compilation_cache_dir, jax.config.jax_num_cpu_devices]\n"
        "before = state()\n"
        "import fjtune, fjtune.cli, fjtune.verbs.sweep, fjtune.verbs.tune, fjtune.report.curated\n"
        "print(json.dumps([before, state(), jax.device_count()]))"
    )
    r = python(code)
    assert r.returncode == 0, r.stderr
    before, after, devices = json.loads(r.stdout)
    assert after == before == [None, False, None, -1] and devices == 1


def test_configure_sets_what_the_command_line_runs_with():
    code = (
        "import fjtune, jax; fjtune.configure(); "
        "print(jax.device_count(), jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir)"
    )
    r = python(code, env={"FJTUNE_CPU_DEVICES": "3"})
    assert r.returncode == 0, r.stderr
    n, x64, cache = r.stdout.split()
    assert (n, x64, cache) == ("3", "True", str(REPO / ".cache" / "jax"))
    flagged = python(code, env={"FJTUNE_CPU_DEVICES": "3", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    assert flagged.stdout.split()[0] == "2", flagged.stderr  # a count in XLA_FLAGS wins
    bad = python("import fjtune; fjtune.configure()", env={"FJTUNE_CPU_DEVICES": "zero"})
    assert bad.returncode == 1 and "FjtuneError: FJTUNE_CPU_DEVICES='zero'" in bad.stderr
    cli = run_cli("simulate", "+experiment=two_link", env={"FJTUNE_CPU_DEVICES": "0"})
    assert cli.returncode == 2 and cli.stderr.strip().splitlines() == [
        "fjtune: error: FJTUNE_CPU_DEVICES='0': the CPU device count must be an integer >= 1"
    ]


def test_configure_runs_loops_whole_with_the_same_numbers():
    """fjtune.configure() has XLA:CPU compile each while loop, the engine's time loop among them,
    into one function (a call XLA marks xla_cpu_small_call) instead of the step's ~85-170 kernels
    dispatched one by one; FJTUNE_WHOLE_LOOPS=0 keeps the kernels. Two ways XLA runs the same
    closed loop (single_link: its programs compile fastest; Monte-Carlo draws, switching, both
    delays): the measures agree to the bit."""
    code = (
        "import json, jax, numpy as np, fjtune; fjtune.configure()\n"
        "from fjtune.sim import engine\n"
        "from fjtune.sim.montecarlo import draw\n"
        "c = fjtune.config.load_config('single_link', 'sim.t_end=0.3'); p = fjtune.config.problem_from(c)\n"
        "params = jax.tree.map(np.asarray, draw(p.params, c.montecarlo, c.seed, np.arange(3)))\n"
        "m = fjtune.simulate(p, params).metrics\n"
        "stepper = engine.Engine(p.robot, p.controller, p.settings).stepper(p.settings.dt)\n"
        "rows, idx = engine._reference_rows(params)\n"
        "text = engine._run.full.lower(stepper, params, rows, idx, shared_delays=True).compile().as_text()\n"
        "print(json.dumps({'whole': 'xla_cpu_small_call' in text,"
        " 'metrics': {k: np.asarray(v).tolist() for k, v in sorted(m.as_dict().items())}}))"
    )
    runs = {}
    for flag in ("1", "0"):
        r = python(code, env={"FJTUNE_WHOLE_LOOPS": flag})
        assert r.returncode == 0, r.stderr
        runs[flag] = json.loads(r.stdout.strip().splitlines()[-1])
    assert runs["1"]["whole"] and not runs["0"]["whole"]
    assert runs["1"]["metrics"]["status"] == [0, 0, 0]
    assert runs["1"]["metrics"] == runs["0"]["metrics"]  # floats through repr: bit for bit
    bad = run_cli("simulate", "+experiment=two_link", env={"FJTUNE_WHOLE_LOOPS": "yes"})
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "fjtune: error: FJTUNE_WHOLE_LOOPS='yes': must be 0 (loops as separate kernels) or 1 (whole loops)"
    ]


def test_configure_after_jax_started_accepts_only_the_same_count():
    jax.numpy.zeros(1).block_until_ready()  # backends are up
    fjtune.configure()  # the count they have: harmless
    with pytest.raises(FjtuneError, match="already runs with"):
        fjtune.configure(devices=jax.device_count() + 1)


def test_load_and_simulate_compute_in_float64_without_configure(problem):
    """A library user who never configures: float64 numbers, JAX's x64 option left off."""
    code = (
        "import fjtune, jax; p = fjtune.load('two_link', 'sim.t_end=0.2'); r = fjtune.simulate(p)\n"
        "print(p.params.gains.dtype, r.metrics.rms_error.dtype, jax.config.jax_enable_x64, "
        "repr(float(r.metrics.rms_error[0])))"
    )
    r = python(code)
    assert r.returncode == 0, r.stderr
    gains_dtype, rms_dtype, x64, rms = r.stdout.split()
    assert (gains_dtype, rms_dtype, x64) == ("float64", "float64", "False")
    mine = float(fjtune.simulate(problem).metrics.rms_error[0])
    assert abs(float(rms) - mine) <= 1e-12 * mine  # float32 would be ~1e-7 off


# ---- the command line's help ----------------------------------------------------------------------


@pytest.mark.parametrize("args", [["--help"], ["-h"], []])
def test_help_lists_the_five_verbs_and_exits_0(args):
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: python -m fjtune")
    for verb in ("simulate", "sweep", "check", "tune", "report"):
        assert any(line.split()[:1] == [verb] for line in r.stdout.splitlines()), verb


def test_verb_help_describes_its_keys_and_an_unknown_verb_one_line_exit_2():
    r = run_cli("simulate", "--help")
    assert r.returncode == 0 and "sim.t_end = 20.0" in r.stdout and "== Config ==" not in r.stdout, r.stderr
    r = run_cli("simulate", "--help-all")  # Hydra's
    assert r.returncode == 0 and "== Config ==" in r.stdout, r.stderr
    r = run_cli("simulat", "+experiment=two_link")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "simulate" in r.stderr
    assert "Traceback" not in r.stderr


def test_simulate_metrics_json_keeps_only_what_the_run_used(tmp_path):
    out = tmp_path / "run"
    r = run_cli("simulate", "+experiment=two_link", SHORT, "gains.scale=2", f"hydra.run.dir={out}")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == "two_link" and m["versions"]["fjtune"] and m["versions"]["jax"] == jax.__version__
    assert set(m["parameters"]) == {
        "name",
        "plant",
        "gains",
        "uncertainty",
        "init",
        "reference",
        "controller",
        "sim",
        "seed",
    }
    assert m["parameters"]["gains"]["scale"] == 2.0 and m["parameters"]["sim"]["t_end"] == 0.2
    direct = fjtune.simulate(
        fjtune.load("two_link", SHORT, "gains.scale=2"),
        fjtune.load("two_link", SHORT, "gains.scale=2").batch(2 * jax.device_count()),
    )
    assert m["rms_error"] == float(direct.metrics.rms_error[0])


def test_the_compilation_cache_is_locked_and_takes_a_directory_filled_without_the_lock(tmp_path):
    """configure() turns on JAX's locked LRU cache; an entry written without it (no access-time
    file, which the LRU cache needs before every write) is given one, so new programs are still
    kept: a fresh process writes its program and warns of nothing."""
    old = tmp_path / "jit_old-0123-cache"
    old.write_bytes(b"an entry written without the size limit")
    code = (
        f"import warnings; warnings.simplefilter('error')\nimport fjtune; fjtune.configure(cache_dir={str(tmp_path)!r})\n"
        "import jax, jax.numpy as jnp\njax.config.update('jax_persistent_cache_min_compile_time_secs', 0)\n"
        "assert jax.config.jax_compilation_cache_max_size > 0\nprint(float(jax.jit(lambda x: jnp.cos(x) * 3)(jnp.ones(5)).sum()))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    assert float(p.stdout) == pytest.approx(15 * np.cos(1.0))
    assert (tmp_path / "jit_old-0123-atime").exists()
    assert any(f.name.startswith("jit__lambda-") and f.name.endswith("-cache") for f in tmp_path.iterdir())


def test_programs_are_released_when_the_process_nears_the_map_limit():
    """release_programs_if_crowded drops JAX's loaded programs only past its share of the
    memory-map limit, and a dropped program runs again (recompiled) with the same result."""
    from fjtune.runtime import map_share, release_programs_if_crowded

    share = map_share()
    assert 0 < share < 1  # Linux: /proc/self/maps against vm.max_map_count
    f = jax.jit(lambda x: jnp.sin(x) * 2)
    y = np.asarray(f(jnp.arange(3.0)))
    assert not release_programs_if_crowded(share=1.0)
    with compile_events() as kept:
        f(jnp.arange(3.0))
    assert kept == {"traces": 0, "compiles": 0}  # still loaded
    assert release_programs_if_crowded(share=0.0)
    with compile_events() as dropped:
        again = np.asarray(f(jnp.arange(3.0)))
    assert dropped["traces"] >= 1  # traced (and compiled or loaded from the disk cache) again
    np.testing.assert_array_equal(again, y)
