"""What an adjoint (reverse mode) of the engine's step would cost, beside the forward sensitivities.

    python benchmarks/adjoint.py [--members 256] [--rounds 3]

The tuner's gradient is the forward sensitivities (``tune.gradient=sensitivity``): six tangent
directions carried with the primal, 7-8x the forward run, against a target of 3x. Reverse mode
costs one pass per cotangent whatever the number of gains, so it is the usual way under such a
target. Its per-step cost decides it, and that is what this measures, on one chunk of
``scan.TIME_CHUNK`` steps of the engine's own buffer-free step (``Stepper.advance``; two_link,
dt = 1 ms, float64, the members split over the CPU devices, every program compiled before it
is timed; the delay windows are the last rows the steps wrote, shifted along, so nothing in the
loop is invariant):

  forward      the steps
  tangents     the steps with six tangent directions, the sensitivities' step (``jax.linearize``
               of the step, its linear map vmapped over the directions, the residuals shared)
  residuals    the steps, each by ``jax.vjp``, its residuals stacked: what an adjoint's
               recomputation of a chunk keeps for the reverse pass
  transpose    the reverse pass over those residuals, one cotangent
  carries      the steps, storing each step's carry (an adjoint that keeps no residuals)
  vjp          the reverse pass from those carries, each step's vjp recomputing its primal

An adjoint's gradient is then at least forward + residuals + transpose (or forward + carries +
vjp) forward runs; the sensitivities' is tangents / forward. Both leave out the delay buffer
(its tangent buffer, its cotangent ring), which only adds to either.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()  # before configuring JAX: --help and bad arguments start nothing

    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import lax

    import fjtune

    fjtune.configure()
    from fjtune.sim import compiler, forward, scan, shard
    from fjtune.sim.engine import Engine, _reference_rows
    from fjtune.sim.montecarlo import draw
    from fjtune.sim.step import reference_table
    from fjtune.sim.tangent import _join, _split
    from fjtune.tune.sensitivity import log_gains_setter

    cfg = fjtune.config.load_config("two_link")
    problem = fjtune.config.problem_from(cfg)
    B, T = a.members, scan.TIME_CHUNK
    params = jax.tree.map(
        lambda x: np.asarray(x, np.float64),
        draw(problem.params, cfg.montecarlo, cfg.seed, np.arange(B)),
    )
    stepper = Engine(problem.robot, problem.controller, problem.settings).stepper(problem.settings.dt)
    rows, _ = _reference_rows(params)
    params, rows = shard.place(params, rows)
    set_gains = log_gains_setter(tuple(range(6)))
    theta = jnp.log(jnp.asarray(problem.params.gains, jnp.float64))
    basis = jnp.eye(6, dtype=jnp.float64)

    def setup(params, rows):
        _, c, _, carry = forward.start(stepper, params, rows, None, True)
        table = jax.tree.map(lambda x: x[..., :1], reference_table(stepper.loop, rows, carry.k, T, stepper.span.dt))
        refs = (jax.tree.map(lambda x: x[:, 0], table), jax.tree.map(lambda x: x[:, 1], table))
        core = dataclasses.replace(carry, buf=None)
        return c, core, stepper.windows(c, carry.buf, carry.k), refs

    def step_fn(c, core, refs_j):
        """(reals, windows, theta) -> ((reals, windows), others): one step, the windows shifted on."""
        others = _split(core)[1]

        def f(reals, wins, th):
            new, row = stepper.advance(
                dataclasses.replace(c, p=set_gains(c.p, th)), _join(core, reals, others), wins, refs_j
            )
            nr, no = _split(new)
            return (nr, tuple([row, w[0], w[1]] for w in wins)), no

        return f

    at = lambda refs, j: jax.tree.map(lambda x: x[j], refs)
    jit = compiler.top_level  # the engine's compile options

    def advance(c, refs, j, s, theta):
        core, wins = s
        (nr, wins), no = step_fn(c, core, at(refs, j))(_split(core)[0], wins, theta)
        return _join(core, nr, no), wins

    @jit
    def run_forward(params, rows, theta):
        c, core, wins, refs = setup(params, rows)
        return lax.fori_loop(0, T, lambda j, s: advance(c, refs, j, s, theta), (core, wins))[0].acc

    @jit
    def run_tangents(params, rows, theta):
        c, core, wins, refs = setup(params, rows)
        zeros = lambda tree: jax.tree.map(lambda x: jnp.zeros((6,) + x.shape, x.dtype), tree)

        def body(j, s):
            core, wins, tcr, tw = s
            f = step_fn(c, core, at(refs, j))
            (nr, wins), lin, no = jax.linearize(f, _split(core)[0], wins, theta, has_aux=True)
            leaves, tree = jax.tree.flatten(lin)  # the residuals as whole arrays, as tangent.run keeps them
            tnr, tw = jax.vmap(jax.tree.unflatten(tree, lax.optimization_barrier(leaves)))(tcr, tw, basis)
            return _join(core, nr, no), wins, tnr, tw

        s = (core, wins, zeros(_split(core)[0]), zeros(wins))
        return lax.fori_loop(0, T, body, s)[2]

    @jit
    def run_residuals(params, rows, theta):
        c, core, wins, refs = setup(params, rows)

        def body(s, j):
            core, wins = s
            (nr, wins), pull, no = jax.vjp(step_fn(c, core, at(refs, j)), _split(core)[0], wins, theta, has_aux=True)
            return (_join(core, nr, no), wins), jax.tree.leaves(pull)

        return lax.scan(body, (core, wins), jnp.arange(T))[1]

    def pullback_tree(params, rows, theta):
        c, core, wins, refs = setup(params, rows)
        return jax.tree.structure(jax.vjp(step_fn(c, core, at(refs, 0)), _split(core)[0], wins, theta, has_aux=True)[1])

    def first_cotangent(core, wins):
        return [jnp.ones_like(x) for x in _split(core)[0]], jax.tree.map(jnp.zeros_like, wins)

    @jit
    def run_transpose(params, rows, theta, res):
        _, core, wins, _ = setup(params, rows)
        tree = pullback_tree(params, rows, theta)

        def body(ct, leaves):
            ctr, ctw, ctth = jax.tree.unflatten(tree, leaves)(ct)
            return (ctr, ctw), ctth

        return lax.scan(body, first_cotangent(core, wins), res, reverse=True)[1].sum(0)

    @jit
    def run_carries(params, rows, theta):
        c, core, wins, refs = setup(params, rows)

        def body(s, j):
            return advance(c, refs, j, s, theta), (_split(s[0])[0], s[1])

        return lax.scan(body, (core, wins), jnp.arange(T))[1]

    @jit
    def run_vjp(params, rows, theta, saved):
        c, core, wins, refs = setup(params, rows)

        def body(ct, x):
            j, (reals, w) = x
            ctr, ctw, ctth = jax.vjp(step_fn(c, core, at(refs, j)), reals, w, theta, has_aux=True)[1](ct)
            return (ctr, ctw), ctth

        return lax.scan(body, first_cotangent(core, wins), (jnp.arange(T), saved), reverse=True)[1].sum(0)

    print(
        f"# {platform.processor() or platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
        f"{jax.device_count()} CPU devices, {time.strftime('%Y-%m-%d %H:%M')}, load average "
        f"{os.getloadavg()[0]:.1f}; two_link, dt = 1 ms, float64, {B} members, one chunk of {T} steps",
        flush=True,
    )
    args = (params, rows, theta)
    res = jax.block_until_ready(run_residuals(*args))
    saved = jax.block_until_ready(run_carries(*args))
    jobs = {
        "forward": (run_forward, args),
        "tangents": (run_tangents, args),
        "residuals": (run_residuals, args),
        "transpose": (run_transpose, args + (res,)),
        "carries": (run_carries, args),
        "vjp": (run_vjp, args + (saved,)),
    }
    for fn, x in jobs.values():
        jax.block_until_ready(fn(*x))  # compiled before anything is timed
    kept = sum(r[0].size * r.dtype.itemsize for r in res) / B
    print(
        f"residuals a step keeps: {len(res)} arrays, {kept:.0f} bytes a member "
        f"(the carry: {sum(r[0].size for r in jax.tree.leaves(saved[0])) / B:.0f} numbers a member)"
    )
    times = {k: [] for k in jobs}
    for _ in range(a.rounds):  # in turns, so the machine's drift shows as spread, not as a ratio
        for k, (fn, x) in jobs.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(*x))
            times[k].append(time.perf_counter() - t)
    best = {k: min(v) for k, v in times.items()}
    for k, v in times.items():
        print(
            f"{k:10s} {1e3 * best[k]:8.1f} ms  ({best[k] / best['forward']:5.2f}x forward; rounds "
            + " ".join(f"{1e3 * t:.1f}" for t in v)
            + ")"
        )
    f = best["forward"]
    print(
        f"gradient / forward run: sensitivities {best['tangents'] / f:.2f}x; adjoint at least "
        f"{(f + best['residuals'] + best['transpose']) / f:.2f}x (residuals kept) or "
        f"{(f + best['carries'] + best['vjp']) / f:.2f}x (carries kept)"
    )


if __name__ == "__main__":
    main()
