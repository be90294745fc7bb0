"""The model's sin and cos (fjtune.model.trig) against numpy's libm, and their derivatives."""

import jax
import numpy as np
import pytest

from fjtune.model import trig


@pytest.mark.parametrize("scale", [1.0, 10.0, 1e3, 1e6])
def test_sincos_within_two_ulps_of_libm(scale):
    """Uniform arguments up to +-scale, and the multiples of pi/4 where the reduction changes
    quadrant: every value within 2 ulp of 1 (absolute 2.2e-16) of numpy's sin and cos."""
    rng = np.random.default_rng(0)
    edges = (np.pi / 4 * np.arange(-64, 65))[:, None] + np.array([-1e-12, 0.0, 1e-12])
    x = np.concatenate([rng.uniform(-scale, scale, 200_000), edges.ravel()])
    s, c = map(np.asarray, jax.jit(trig.sincos)(x))
    assert s.dtype == np.float64
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=2 * np.spacing(1.0))
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=2 * np.spacing(1.0))


def test_sincos_of_non_finite_is_nan():
    s, c = trig.sincos(np.array([np.inf, -np.inf, np.nan]))
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))


def test_derivatives_are_cos_and_minus_sin():
    x = np.linspace(-20.0, 20.0, 101)
    ds = jax.vmap(jax.grad(trig.sin))(x)
    dc = jax.vmap(jax.grad(trig.cos))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=0, atol=2 * np.spacing(1.0))
    np.testing.assert_allclose(dc, -np.sin(x), rtol=0, atol=2 * np.spacing(1.0))


def test_float32_keeps_its_dtype():
    x = np.linspace(-3.0, 3.0, 7, dtype=np.float32)
    s, c = trig.sincos(x)
    assert s.dtype == np.float32 and c.dtype == np.float32
    np.testing.assert_allclose(s, np.sin(x), atol=1e-6)
