"""How far a step sits inside RK4's stability region, per member, and the step that keeps it there.

The closed loop's stiffness is read off the eigenvalues of the Jacobian of its full right-hand
side (plant and controller state; delayed states and switching signals held), taken with the
same derivative function the scan integrates (:func:`fjtune.sim.forward.jacobian`). RK4 is
stable for a mode e^{lambda t} when z = h lambda lies in {|R(z)| <= 1},
R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: the complex region, not only the real interval
[-2.785, 0].

The step margin of a member is the factor by which its step could grow before some mode leaves
the region: for a decaying mode (Re lambda <= 0) the ray from 0 through h lambda leaves the
region at r*(arg lambda); the margin is r* / |h lambda|. A growing mode (Re lambda > 0) is the
plant's own instability, which no step removes; only its oscillation must be resolved, so it
counts with its imaginary part against the region's reach along the imaginary axis (2 sqrt 2).
A margin >= 1 means inside, < 1 outside (a "diverged" there may be the integrator's).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from jaxtyping import Complex, Float

IMAGINARY_REACH = 2.0 * math.sqrt(2.0)  # |R(iy)| <= 1 exactly for |y| <= 2 sqrt 2


def amplification(z):
    """RK4's R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (the factor a step applies to e^{lambda t})."""
    return 1 + z * (1 + z * (1 / 2 + z * (1 / 6 + z / 24)))


def _bisect(d, lo, hi, iters: int = 60):
    """The radius in [lo, hi] along directions d where |R| crosses 1 (inside at lo, outside at hi)."""
    for _ in range(iters):
        mid = (lo + hi) / 2
        ok = np.abs(amplification(mid * d)) <= 1 + 1e-12
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return lo


@functools.cache
def _boundary_table(coarse: int = 513, fine: int = 16385) -> tuple[np.ndarray, np.ndarray]:
    """(angles in [pi/2, 3pi/2], r*(angle)): where the ray from 0 first leaves {|R| <= 1}.

    Dense sampling finds the first crossing on a coarse set of angles; bisection then pins it
    down on a fine set, bracketed by the coarse values (a few tens of ms, once per process)."""
    phi = np.linspace(np.pi / 2, 3 * np.pi / 2, coarse)
    d = np.exp(1j * phi)
    r = np.linspace(1e-6, 4.0, 801)
    inside = np.abs(amplification(r[None, :] * d[:, None])) <= 1 + 1e-12
    # the first r at which the ray is outside; on the imaginary axis the region touches |R| = 1
    # from inside, hence the tolerance
    first_out = np.argmax(~inside, axis=1)
    rough = _bisect(d, r[np.maximum(first_out - 1, 0)], r[first_out])
    phi_f = np.linspace(np.pi / 2, 3 * np.pi / 2, fine)
    guess = np.interp(phi_f, phi, rough)
    d_f = np.exp(1j * phi_f)
    return phi_f, _bisect(d_f, 0.97 * guess, np.minimum(1.03 * guess, 4.0))


def boundary_radius(angle: Float[np.ndarray, "..."]) -> Float[np.ndarray, "..."]:
    """r*(angle) for angles in [pi/2, 3pi/2] (decaying directions), by interpolation."""
    phi, rstar = _boundary_table()
    return np.interp(np.mod(angle, 2 * np.pi), phi, rstar)


def stable_step(eigs: Complex[np.ndarray, "*B S"]) -> Float[np.ndarray, "*B"]:
    """The largest step h with every mode inside the region (margin 1): min over the modes of
    r*/|lambda| (decaying) or 2 sqrt 2 / |Im lambda| (growing); inf if no mode limits it."""
    eigs = np.asarray(eigs)
    mag = np.abs(eigs)
    decaying = eigs.real <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        h_decay = boundary_radius(np.angle(eigs)) / mag
        h_grow = IMAGINARY_REACH / np.abs(eigs.imag)
    h = np.where(decaying, h_decay, h_grow)
    h = np.where(np.isfinite(h) & (h > 0), h, np.inf)
    return np.min(h, axis=-1)


def margin(eigs: Complex[np.ndarray, "*B S"], h: Float[np.ndarray, "*B"]) -> Float[np.ndarray, "*B"]:
    """The step margin of each member at step ``h``: its stable step over h (>= 1: inside)."""
    return stable_step(eigs) / np.asarray(h)


def eigenvalues(jacobians: Float[np.ndarray, "*B S S"]) -> Complex[np.ndarray, "*B S"]:
    """Eigenvalues of each member's Jacobian (LAPACK on the host: works whatever the device);
    a non-finite Jacobian (a member that failed) gives nan eigenvalues."""
    J = np.asarray(jacobians, float)
    ok = np.all(np.isfinite(J), axis=(-2, -1))
    out = np.full(J.shape[:-1], np.nan + 0j)
    if ok.any():
        out[ok] = np.linalg.eigvals(J[ok])
    return out


def step_for(stable: Float[np.ndarray, " B"], dt_max: float, grid: float, safety: float) -> Float[np.ndarray, " B"]:
    """The largest step on the ladder grid / (m0 2^j) (grid: save_every; grid / m0 the largest
    step dividing it that is <= dt_max, the accuracy step) that keeps the margin >= 1 / safety;
    members whose stiffness is unknown (inf) get the accuracy step.

    A ladder of halvings, not every divisor of the grid: each distinct step is a compiled
    program and a group of its own, and members within a factor of 2 of each other's stiffness
    then share one (at most 2x the steps a member strictly needs); refinement by 4 stays on it."""
    stable = np.asarray(stable, float)
    m0 = max(1, int(np.ceil(grid / dt_max * (1 - 1e-12))))
    limit = np.where(np.isfinite(stable), safety * stable, np.inf)
    halvings = np.ceil(np.log2(np.maximum(1.0, grid / (m0 * limit)) * (1 - 1e-12)))
    return grid / (m0 * 2.0 ** np.maximum(0, halvings))
