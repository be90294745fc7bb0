"""Reference trajectories and the feedforward F0 of eq. (10).

qr_i(t) = offset_i + amplitude_i sin(omega t + phase_i); every time derivative (to the 4th order,
which F0'' needs) comes from nested forward-mode autodiff, never from hand-written formulas.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .plant import Plant, matvec


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Reference:
    omega: Float[Array, ""]
    amplitude: Float[Array, " n"]
    phase: Float[Array, " n"]
    offset: Float[Array, " n"]

    # The engine calls it on a batch-last reference (fields (n, B), t (B,)): the trailing axes follow.
    def __call__(self, t: Float[Array, "*batch"]) -> Float[Array, " n *batch"]:
        return self.offset + self.amplitude * jnp.sin(self.omega * t + self.phase)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RefSample:
    """What the controller needs of the reference at one time."""

    qr: Float[Array, " n"]
    qr_d: Float[Array, " n"]
    F0: Float[Array, " n"]
    F0_d: Float[Array, " n"]
    F0_dd: Float[Array, " n"]


def time_derivative(f: Callable) -> Callable:
    """t -> d/dt f(t), by a forward-mode jvp."""
    return lambda t: jax.jvp(f, (t,), (jnp.ones_like(t),))[1]


def time_derivatives(f: Callable, t, order: int) -> list:
    """[f(t), f'(t), ..., f^(order)(t)] by nested jvp (XLA merges the repeated terms)."""
    out, g = [], f
    for _ in range(order + 1):
        out.append(g(t))
        g = time_derivative(g)
    return out


def feedforward(plant: Plant, ref: Reference, theta0) -> Callable:
    """t -> F0(t) = M0(qr) qr'' + C0(qr, qr') qr' + G0(qr) + K0 qr   (eq. 10).

    A plant with ``inverse_dynamics`` gives the first three terms in one call, so F0' and F0''
    are jvps of it, never of M's Christoffel symbols."""
    inverse = plant.inverse_dynamics
    if inverse is not None:

        def F0_id(t):
            qr, qr_d, qr_dd = time_derivatives(ref, t, 2)
            return inverse(qr, qr_d, qr_dd, theta0) + plant.stiffness(theta0) * qr

        return F0_id

    def F0(t):
        qr, qr_d, qr_dd = time_derivatives(ref, t, 2)
        M0 = plant.inertia(qr, theta0)
        C0 = plant.coriolis(qr, qr_d, theta0)
        return matvec(M0, qr_dd) + matvec(C0, qr_d) + plant.gravity(qr, theta0) + plant.stiffness(theta0) * qr

    return F0


# A nested jit (XLA inlines it): traced once per plant and shape, and reused by every program of
# the process that asks for the same shape (the nested derivatives are the largest part of a
# program's tracing time).
@partial(jax.jit, static_argnums=0)
def reference_sample(plant: Plant, ref: Reference, theta0, t) -> RefSample:
    """qr, qr', F0, F0', F0'' at t (F0'' uses qr'''' through the nested derivatives)."""
    qr, qr_d = time_derivatives(ref, t, 1)
    F0, F0_d, F0_dd = time_derivatives(feedforward(plant, ref, theta0), t, 2)
    return RefSample(qr=qr, qr_d=qr_d, F0=F0, F0_d=F0_d, F0_dd=F0_dd)
