"""Bad input to the Python API: ``fjtune.load`` with bad keys or values, ``fjtune.simulate`` with
a batch of the wrong shape or dtype or an unknown controller. Each is one FjtuneError that names
the key (or the leaf of the batch), the value and what is allowed, raised before anything runs.

The refusals run before the engine compiles anything; only the last test simulates (integer
leaves are numbers, not errors).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import fjtune
from fjtune import FjtuneError

SHORT = "sim.t_end=0.2"

LOAD = {
    # override: (key named, what the message says is allowed)
    "sim.t_end=abc": ("sim.t_end", "could not be converted to Float"),
    "gains.k1=[1,2]": ("gains.k1", "could not be converted to Float"),
    "sim.t_end=inf": ("sim.t_end", "must be a finite number > 0"),  # was a bare 'cannot convert' on 'overrides'
    "sim.t_end=nan": ("sim.t_end", "must be a finite number > 0"),
    "sim.save_every=nan": ("sim.save_every", "must be a finite number > 0"),
    "foo.bar=1": ("foo.bar", "keys at the top: name, plant, gains"),  # was 'see conf/'
    "sim.foo=1": ("sim.foo", "keys of sim: dt, dt_max"),
    "init.q1=[1,2]": ("init.q1", "a list of 1 numbers"),
    "reference.omega=inf": ("reference.omega", "must be finite"),
    "plant.torque_limit=-1": ("plant.torque_limit", "must be > 0"),
    "sim.switching=smooth": ("sim.switching", "must be one of corrected, blind"),
    "controller.kind=pid": ("controller.kind", "must be one of observer, difference"),
    "uncertainty.disturbance_scale=nan": ("uncertainty.disturbance_scale", "must be a finite number >= 0"),
}


@pytest.mark.parametrize("override", list(LOAD))
def test_load_names_the_key_the_value_and_what_is_allowed(override):
    key, allowed = LOAD[override]
    with pytest.raises(FjtuneError) as e:
        fjtune.load("single_link", override)
    msg = str(e.value)
    assert e.value.key == key and "\n" not in msg and allowed in msg, msg
    assert msg.startswith(f"{key}=")


@pytest.fixture(scope="module")
def problem():
    return fjtune.load("single_link", SHORT)


def _ref(batch, **kw):
    return batch.replace(ref=dataclasses.replace(batch.ref, **kw))


BATCHES = {
    # name: (make the bad batch from a good batch of 3, the leaf named, what the message says)
    "one member, no batch axis": (lambda p, b: p.params, "params.gains", "must be (B, 6)"),
    "not a SimParams": (lambda p, b: {"gains": b.gains}, "params", "must be a fjtune.SimParams batch"),
    "leaves disagree on B": (
        lambda p, b: b.replace(plant=b.plant.replace(tau=b.plant.tau[:2])),
        "params.plant.tau",
        "must be (B, 2) for robot single_link, with B = 3",
    ),
    "a per-member scalar with an axis too many": (
        lambda p, b: _ref(b, omega=b.ref.omega[:, None]),
        "params.ref.omega",
        "must be (B,)",
    ),
    "another robot's members": (
        lambda p, b: fjtune.load("two_link", SHORT).batch(3),
        "params.plant.theta0",
        "must be (B, 5) for robot single_link",
    ),
    "complex numbers": (
        lambda p, b: b.replace(gains=b.gains.astype(jnp.complex128)),
        "params.gains",
        "must be real numbers",
    ),
    "booleans": (lambda p, b: b.replace(x0=b.x0 > 0), "params.x0", "must be real numbers"),
    "no members": (lambda p, b: p.batch(0), "params.gains", "an empty batch"),
    "a leaf left None": (lambda p, b: b.replace(sample_time=None), "params", "missing: .sample_time"),
}


@pytest.mark.parametrize("case", list(BATCHES))
def test_simulate_refuses_a_malformed_batch_naming_the_leaf(problem, case):
    make, key, allowed = BATCHES[case]
    with pytest.raises(FjtuneError) as e:
        fjtune.simulate(problem, make(problem, problem.batch(3)))
    msg = str(e.value)
    assert e.value.key == key and "\n" not in msg and allowed in msg, msg


def test_simulate_refuses_an_unknown_controller(problem):
    with pytest.raises(FjtuneError) as e:
        fjtune.simulate(problem, problem.batch(2), controller="pid")
    assert e.value.key == "controller" and "must be one of observer, difference" in str(e.value)


def test_integer_leaves_are_numbers_and_run(problem):
    """The check refuses what cannot be a number, not what merely is not float: integer gains
    are the same members as float ones."""
    b = problem.batch(2)
    as_int = b.replace(gains=np.asarray(b.gains).astype(np.int64))
    got = fjtune.simulate(problem, as_int).metrics.rms_error
    np.testing.assert_array_equal(got, fjtune.simulate(problem, b).metrics.rms_error)
