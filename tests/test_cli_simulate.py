"""``python -m fjtune simulate``: what a run writes, and bad input refused at the edge."""

import json

import numpy as np
import pytest

from helpers import assert_refused, run_cli

BAD = [
    ("gains.k1=-1", "gains.k1"),
    ("gains.k3=0", "gains.k3"),
    ("gains.k2=nan", "gains.k2"),
    ("gains.k2=inf", "gains.k2"),
    ("plant.tau1=-0.5", "plant.tau1"),
    ("sim.dt=0", "sim.dt"),
    ("sim.dt=-0.001", "sim.dt"),
    ("sim.settle=20", "sim.settle"),
    ("sim.save_every=0.0015", "sim.save_every"),
    ("init.q1=[0.1,0.2,0.3]", "init.q1"),
    ("gains.k7=1", "gains.k7"),
    ("nonsense=1", "nonsense"),
    ("gains.k1=abc", "gains.k1"),
    ("gains.scale=-2", "gains.scale"),
    ("montecarlo.draw=-1", "montecarlo.draw"),
    ("montecarlo.amp_factor=[1.5,0.5]", "montecarlo.amp_factor"),
    # the step and its verification
    ("sim.save_every=0", "sim.save_every"),
    ("sim.verify=maybe", "sim.verify"),
    ("sim.verify_fraction=1.5", "sim.verify_fraction"),
    ("sim.refine_factor=1", "sim.refine_factor"),
    ("sim.dt=fast", "sim.dt"),
    # actuator limits
    ("plant.torque_limit=0", "plant.torque_limit"),
    ("plant.torque_limit=-3", "plant.torque_limit"),
    ("plant.torque_limit=inf", "plant.torque_limit"),
    ("plant.torque_limit=[1,2,3]", "plant.torque_limit"),
]


@pytest.mark.parametrize("override,key", BAD)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, override, key):
    """In-process (the command line's own main: an exception other than its exit would fail
    the test, as a traceback would); the next test runs one of them in a fresh process."""
    assert_refused(
        ["simulate", "+experiment=two_link", override, f"hydra.run.dir={tmp_path / 'run'}"], key, tmp_path, capsys
    )


def test_bad_input_in_a_fresh_process_is_one_line_exit_2_nothing_written(tmp_path):
    out = tmp_path / "run"
    r = run_cli("simulate", "+experiment=two_link", "gains.k1=-1", f"hydra.run.dir={out}")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "gains.k1" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()


def test_unknown_experiment_lists_the_valid_ones(tmp_path):
    r = run_cli("simulate", "+experiment=three_link", f"hydra.run.dir={tmp_path / 'x'}")
    assert r.returncode == 2 and "two_link_diff" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_simulate_writes_metrics_trajectory_and_figure(tmp_path):
    out = tmp_path / "run"
    r = run_cli(
        "simulate", "+experiment=two_link_diff", "sim.t_end=0.5", "sim.save_every=0.002", f"hydra.run.dir={out}"
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for k in ("rms_error", "ultimate_bound", "peak_torque", "rms_torque", "status"):
        assert k in m
    assert m["status"] == "ok" and m["parameters"]["gains"]["k3"] == 30.0
    tr = np.load(out / "trajectory.npz")
    assert tr["t"].shape == (251,) and tr["q1"].shape == (251, 2)
    for k in ("q1d", "q2", "q2d", "eta1", "eta2", "u", "e", "qr"):
        assert tr[k].shape == (251, 2)
    np.testing.assert_allclose(tr["e"], tr["q1"] - tr["qr"])
    # the run's measures agree with its own trajectory (settle window: last half)
    w = tr["t"] >= 0.25 - 1e-12
    e = np.linalg.norm(tr["e"][w], axis=1)
    assert abs(e.max() - m["ultimate_bound"]) < 1e-12
    assert abs(np.abs(tr["u"]).max() - m["peak_torque"]) < 1e-9
    assert (out / "trajectory.png").stat().st_size > 10_000
