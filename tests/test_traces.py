"""The trace cache: a program traced in one process and loaded in another computes the same
bits as the program traced and jitted as before, and its key tells apart what differs."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

import fjtune
from fjtune.control import ObserverController
from fjtune.model.spec import read_yaml, resolve, robot_from_spec
from fjtune.runtime import Keyed, Uncacheable, stable_key
from fjtune.sim import compiler


def test_stable_keys_tell_numbers_apart_to_the_bit_and_refuse_plain_functions():
    assert stable_key((1.0, "a", None)) == stable_key((1.0, "a", None))
    assert stable_key(0.1) != stable_key(0.1 + 2**-56 * 8)  # one ulp apart
    assert stable_key(np.arange(3.0)) != stable_key(np.arange(3.0) + 1e-16 * 8)
    assert stable_key(Keyed(abs, "x")) != stable_key(Keyed(abs, "y"))
    with pytest.raises(Uncacheable):
        stable_key(lambda q: q)

    @dataclasses.dataclass(frozen=True)
    class Holder:
        f: object

    with pytest.raises(Uncacheable):  # a class of the user's: its code is not in the key
        stable_key(Holder(f=1.0))
    assert stable_key(ObserverController()) == stable_key(ObserverController())


def test_a_specs_plant_has_the_same_key_when_read_again_and_another_when_a_number_changes():
    data = read_yaml(resolve("two_link", "plant.robot"), "robot[two_link]")
    a, b = robot_from_spec(copy.deepcopy(data)), robot_from_spec(copy.deepcopy(data))
    assert a.plant is not b.plant and stable_key(a.plant) == stable_key(b.plant)
    changed = copy.deepcopy(data)
    changed["parameters"]["l1"] = 1.0 + 1e-12  # the spec's l1 is 1.0
    assert stable_key(robot_from_spec(changed).plant) != stable_key(a.plant)
    # a user's own function in place of the spec's: no key, so it is traced as before
    own = dataclasses.replace(a.plant, inertia=lambda q, th: a.plant.inertia(q, th))
    with pytest.raises(Uncacheable):
        stable_key(own)


def _forget(names):
    """What a new process knows of these programs: nothing in memory (the files stay)."""
    for name in names:
        p = compiler._PROGRAMS[name]
        p._traced.clear()
        p._runners.clear()


def test_loaded_programs_compute_the_same_bits_as_the_programs_traced_before(tmp_path, monkeypatch):
    """The start Jacobians and a forward run, three ways: traced as before (trace cache off),
    traced and stored, and loaded from the stored file as a later process does."""
    monkeypatch.setattr(compiler.TraceCache, "folder", lambda self: tmp_path)
    names = ("forward", "start_points", "jacobian")
    problem = fjtune.load("single_link", "sim.t_end=0.3")

    def run():
        res = fjtune.simulate(problem)
        return {k: np.asarray(v) for k, v in res.metrics.as_dict().items()}

    monkeypatch.setenv("FJTUNE_TRACE_CACHE", "0")
    _forget(names)
    before = run()
    monkeypatch.setenv("FJTUNE_TRACE_CACHE", "1")
    _forget(names)
    stored = run()
    files = sorted(p.name.split("-")[0] for p in tmp_path.glob("*.bin"))
    assert set(files) == set(names), files
    _forget(names)
    loaded = run()
    assert sorted(p.name.split("-")[0] for p in tmp_path.glob("*.bin")) == files  # nothing traced again
    for k in before:
        np.testing.assert_array_equal(stored[k], before[k], err_msg=k)
        np.testing.assert_array_equal(loaded[k], before[k], err_msg=k)
