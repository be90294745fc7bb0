"""Searches over the free constants and the gains (spec level F, F12), in log space.

All of them run seeded multi-start Adam (optax) on the chain of :mod:`.chain`, jitted and
vmapped over the starts, in two phases:

1. feasibility: maximise a soft minimum of the log ratios actual/required;
2. size: minimise a size (sum of log gains, or log mu) with a hinge penalty that keeps every
   log ratio above log(1 + margin).

- :func:`search_constants`: at fixed gains, phase 1 over the constants; when that certifies,
  phase 2 makes mu small.
- :func:`min_gains_joint`: gains and constants together, size sum(log k).
- :func:`sequential_gains`: the paper's procedure, gains chosen in the order k1, k2, k01, k3,
  k4, k02 from (45) at fixed constants (given, or those of the joint search).

The margin lets a result found on the search's coarse time grid survive the re-check on the
full grid (:func:`fjtune.theory.certificate.certificate` re-evaluates and reports what the full grid says).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, Float

from .bounds import Bounds
from .chain import ChainLevels, evaluate, k02_interval

LEARNING_RATE = 0.05
SOFTMIN_TEMPERATURE = 0.02  # in log-ratio units
PENALTY = 10.0  # weight of the hinge on log-ratio shortfalls
HINGE_WIDTH = 0.01


def _log(x):
    return jnp.log(jnp.maximum(x, 1e-300))


def _adam(loss: Callable, x0s: Float[Array, "S d"], data, steps: int) -> Float[Array, "S d"]:
    """``steps`` Adam iterations of ``loss(x, data)`` from each start (vmapped, one jitted scan).

    ``data`` (bounds and fixed vectors) is a jit argument, not a closure constant, so the
    compiled program does not depend on its values (and the compilation cache can hit)."""
    opt = optax.adam(LEARNING_RATE)

    def run(x0, data):
        def step(carry, _):
            x, st = carry
            g = jnp.nan_to_num(jax.grad(loss)(x, data))
            u, st = opt.update(g, st)
            return (optax.apply_updates(x, u), st), None

        (x, _), _ = jax.lax.scan(step, (x0, opt.init(x0)), None, length=steps)
        return x

    return jax.jit(jax.vmap(run, in_axes=(0, None)))(x0s, data)


def _starts(x0: Float[Array, " d"], key, starts: int) -> Float[Array, "S d"]:
    """x0 and starts - 1 seeded N(0, 1) perturbations of it (log space: factors of about e)."""
    return x0 + jax.random.normal(key, (starts, x0.shape[0])).at[0].set(0.0)


def _optimise(
    log_ratios: Callable,
    size: Callable,
    x0s: Float[Array, "S d"],
    data,
    *,
    steps: int,
    margin: float,
    sized: bool = True,
) -> tuple[Float[Array, " d"], Array]:
    """Phase 1 (feasibility) then, if ``sized``, phase 2 (size under the hinge) from each start;
    ``log_ratios(x, data)`` and ``size(x, data)``.

    Returns the best point and its smallest log ratio: the smallest size among points with every
    ratio >= 1 + margin/2, else the point with the largest smallest ratio."""

    def soft_min(x, data):
        return -SOFTMIN_TEMPERATURE * jax.nn.logsumexp(-log_ratios(x, data) / SOFTMIN_TEMPERATURE)

    xs = _adam(lambda x, data: -soft_min(x, data), x0s, data, steps)
    if sized:
        target = jnp.log1p(margin) + HINGE_WIDTH

        def penalised(x, data):
            short = (target - log_ratios(x, data)) / HINGE_WIDTH
            return size(x, data) + PENALTY * HINGE_WIDTH * jnp.sum(jax.nn.softplus(short))

        xs = _adam(penalised, xs, data, steps)

    @jax.jit
    def pick(xs, data):
        worst = jax.vmap(lambda x: jnp.min(log_ratios(x, data)))(xs)
        worst = jnp.where(jnp.isnan(worst), -jnp.inf, worst)
        ok = worst >= jnp.log1p(0.5 * margin)
        sizes = jax.vmap(lambda x: size(x, data))(xs)
        i = jnp.where(jnp.any(ok) & sized, jnp.argmin(jnp.where(ok, sizes, jnp.inf)), jnp.argmax(worst))
        return xs[i], worst[i]

    return pick(xs, data)


def _ratios(out: ChainLevels) -> Array:
    """The six (45) ratios and the preconditions: every quantity certification needs above 1."""
    return jnp.concatenate([out.ratios, out.preconditions])


def search_constants(
    b: Bounds,
    gains: Float[Array, "6"],
    c0: Float[Array, "22"],
    key,
    *,
    steps: int,
    starts: int,
    margin: float,
    delta_mode: str,
    verbatim: bool,
) -> tuple[Float[Array, "22"], Array]:
    """Free constants maximising the smallest ratio at ``gains``; when that certifies with the
    margin, the constants that then make mu smallest. Returns (constants, smallest ratio)."""

    def ev(logc, data):
        b, gains = data
        return evaluate(b, gains, jnp.exp(logc), delta_mode=delta_mode, verbatim=verbatim)

    def log_ratios(logc, data):
        return _log(ev(logc, data).ratios)

    def log_mu_sq(logc, data):  # mu^2 = (eps0 + 2 rho^2 eps_d^2) / lambda_q, (46)
        out = ev(logc, data)
        return _log(out.eps0 + 2 * jnp.exp(2 * logc[-1]) * out.eps_d**2) - _log(out.lambda_q)

    data = (b, jnp.asarray(gains))
    x, worst = _optimise(
        log_ratios, log_mu_sq, _starts(jnp.log(c0), key, starts), data, steps=steps, margin=margin, sized=False
    )
    if float(worst) >= float(jnp.log1p(margin)):
        x, worst = _optimise(log_ratios, log_mu_sq, x[None], data, steps=steps, margin=margin)
    return jnp.exp(x), jnp.exp(worst)


def min_gains_joint(
    b: Bounds,
    k0: Float[Array, "6"],
    c0: Float[Array, "22"],
    key,
    *,
    steps: int,
    starts: int,
    margin: float,
    delta_mode: str,
    verbatim: bool,
) -> tuple[Float[Array, "6"], Float[Array, "22"]]:
    """Smallest certified gains (by sum of log k) over gains and free constants together."""

    def log_ratios(x, b):
        return _log(_ratios(evaluate(b, jnp.exp(x[:6]), jnp.exp(x[6:]), delta_mode=delta_mode, verbatim=verbatim)))

    x0s = _starts(jnp.log(jnp.concatenate([k0, c0])), key, starts)
    x, _ = _optimise(log_ratios, lambda x, b: jnp.sum(x[:6]), x0s, b, steps=steps, margin=margin)
    return jnp.exp(x[:6]), jnp.exp(x[6:])


def sequential_gains(
    b: Bounds, c: Float[Array, "22"], *, margin: float, delta_mode: str, verbatim: bool, sweeps: int = 4
) -> Float[Array, "6"]:
    """The paper's procedure (45) at fixed constants: k1, k2, k01, k3, k4 in turn set to
    (1 + margin) times their required value (at least the preconditions' 1 + margin), then k02
    to the lower end of its interval for (1 + margin) O6 (F1). Gauss-Seidel sweeps settle the
    self-dependences (k1 through R, the tight deltas through k3). Where the k02 interval is
    empty, k02 is the parabola's vertex (the best k02 there is), which leaves ratio6 < 1."""
    floor = 1.0 + margin
    pre = jnp.array([floor, floor, 0.0, floor, 0.0])  # k1, k2 > 1 and k3 > 1 (covers k2 k3 > 1)
    ev = lambda k: evaluate(b, k, c, delta_mode=delta_mode, verbatim=verbatim)

    def gain(i, k):  # k1..k4 by (45)
        return k.at[i].set(jnp.maximum(floor * ev(k).required[i], pre[i]))

    def sweep(k, _):
        k = jax.lax.fori_loop(0, 5, gain, k)
        al4, al5, a12, cc, O6_rest = ev(k).k02_terms
        lo = k02_interval(al4, al5 / floor, a12, cc, O6_rest)[0]
        vertex = (al5 / floor - al4 * cc / (2 * a12)) * 2 * a12 / al4**2
        return k.at[5].set(jnp.where(jnp.isnan(lo), jnp.maximum(vertex, 1.0), lo)), None

    k, _ = jax.lax.scan(sweep, jnp.array([floor, floor, 1.0, floor, 1.0, 1.0]), None, length=sweeps)
    return k
