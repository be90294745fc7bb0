"""The uncertainty set as a box: every plant the Monte-Carlo ranges can draw, at coordinates in [0, 1]^d.

A Monte-Carlo draw (:mod:`.montecarlo`) picks each uncertain number uniformly in its range; the
box is the set of all the numbers it can pick, addressed by one coordinate per number that
changes the plant (0: the range's lower end, 1: its upper end), so that a search (the worst
case, :mod:`fjtune.worst`) can move through it by gradient steps and be projected back onto it
by clipping. The coordinates, in this order:

- ``amp_factor[NAME]``: the factor on perturbation NAME's amplitude (``montecarlo.amp_factor``),
- ``freq_factor[NAME]``: on its frequency (``montecarlo.freq_factor``),
- ``phase[NAME]``: its phase, offset by -J .. +J (``montecarlo.phase_jitter`` = J),
- ``dist_factor[I]``: the factor on disturbance coefficient I (``montecarlo.dist_factor``),
- ``init_offset[I]``: -X .. +X added to q1(0) of joint I (``montecarlo.init_offset`` = X),
- ``tau1``, ``tau2``: the delays, where ``montecarlo.tau1``/``tau2`` give a range.

Numbers that cannot change the plant are left out: the amplitude, frequency and phase of a
parameter with no perturbation (or with ``uncertainty.perturbation_scale`` 0), a coefficient that
is 0, a degenerate range. :meth:`Box.members` is affine in the coordinates and traceable, so
derivatives w.r.t. them are the chain rule through it.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Float

from ..errors import FjtuneError
from ..model import workspace
from ..model.robots import Robot
from .montecarlo import Ranges
from .params import SimParams


@dataclasses.dataclass(frozen=True)
class Group:
    """Coordinates that act on one leaf the same way: ``scale`` multiplies the base value by
    lo + (hi - lo) z, ``add`` adds it, ``set`` replaces the value by it."""

    leaf: str  # pert_amp | pert_freq | pert_phase | dist_coef | x0 | tau
    op: str  # scale | add | set
    positions: tuple[int, ...]  # entries of the leaf
    lo: float
    hi: float
    key: str  # the config key of the range
    names: tuple[str, ...]  # one per coordinate


@dataclasses.dataclass(frozen=True)
class Box:
    groups: tuple[Group, ...]
    prefix: str = "montecarlo"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for g in self.groups for n in g.names)

    @property
    def size(self) -> int:
        return len(self.names)

    def _slices(self):
        start = 0
        for g in self.groups:
            yield g, slice(start, start + len(g.positions))
            start += len(g.positions)

    def members(self, base: SimParams, z: Float[ArrayLike, "B d"]) -> SimParams:
        """The batch of plants at coordinates ``z`` (one row per member) around the single
        member ``base`` (traceable in ``z``). Outside a trace the same arithmetic runs in numpy:
        eagerly, each of JAX's operations here was a program of its own to load, seconds of a
        small job (the elementwise products and sums round alike in both)."""
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((base, z))):
            return self._members(jnp, base, jnp.asarray(z))
        return self._members(np, jax.tree.map(np.asarray, base), np.asarray(z))

    def _members(self, xp, base: SimParams, z) -> SimParams:
        batch = jax.tree.map(lambda x: xp.broadcast_to(x, (z.shape[0],) + xp.shape(x)), base)
        leaves = {k: getattr(batch.plant, k) for k in ("pert_amp", "pert_freq", "pert_phase", "dist_coef", "tau")}
        leaves["x0"] = batch.x0
        for g, cols in self._slices():
            value = g.lo + (g.hi - g.lo) * z[:, cols]
            at = xp.asarray(g.positions)
            old = leaves[g.leaf][:, at]
            new = (old * value if g.op == "scale" else old + value if g.op == "add" else value).astype(old.dtype)
            if xp is np:
                leaves[g.leaf] = leaves[g.leaf].copy()
                leaves[g.leaf][:, at] = new
            else:
                leaves[g.leaf] = leaves[g.leaf].at[:, at].set(new)
        x0 = leaves.pop("x0")
        return batch.replace(plant=batch.plant.replace(**leaves), x0=x0)

    def coordinates(self, base: SimParams, params: SimParams) -> Float[np.ndarray, "B d"]:
        """The coordinates of the plants ``params`` (a batch around ``base``, e.g. Monte-Carlo
        draws of it), clipped to the box: the inverse of :meth:`members`."""
        value = {
            k: np.asarray(getattr(params.plant, k), float)
            for k in ("pert_amp", "pert_freq", "pert_phase", "dist_coef", "tau")
        }
        value["x0"] = np.asarray(params.x0, float)
        ref = {k: np.asarray(getattr(base.plant, k), float) for k in value if k != "x0"}
        ref["x0"] = np.asarray(base.x0, float)
        out = []
        for g, _ in self._slices():
            v, b = value[g.leaf][:, list(g.positions)], ref[g.leaf][list(g.positions)]
            w = v / b if g.op == "scale" else v - b if g.op == "add" else v
            out.append((w - g.lo) / (g.hi - g.lo))
        return np.clip(np.concatenate(out, axis=1), 0.0, 1.0) if out else np.zeros((len(value["x0"]), 0))

    def describe(self, base: SimParams, z: Float[np.ndarray, " d"]) -> dict[str, float]:
        """Each coordinate's physical value at ``z`` (a factor, a phase offset [rad], an
        offset [rad], a delay [s]), by name."""
        vals = np.concatenate([g.lo + (g.hi - g.lo) * np.asarray(z)[cols] for g, cols in self._slices()])
        return dict(zip(self.names, map(float, vals)))


def box_from(robot: Robot, base: SimParams, mc: Ranges, prefix: str = "montecarlo") -> Box:
    """The box of the ranges ``mc`` around the member ``base`` (its amplitudes, coefficients and
    scales decide which numbers can change the plant)."""
    pl = base.plant
    names = robot.plant.param_names
    amp, freq = np.asarray(pl.pert_amp, float), np.asarray(pl.pert_freq, float)
    scales = np.asarray(pl.scales, float)
    perturbed = (amp != 0) & (scales[0] != 0)
    coefs = (np.asarray(pl.dist_coef, float) != 0) & (scales[2] != 0)
    n = robot.n
    groups = []

    def add(leaf, op, mask, lo, hi, key, label):
        pos = tuple(int(i) for i in np.flatnonzero(mask))
        if pos and hi > lo:
            groups.append(Group(leaf, op, pos, float(lo), float(hi), f"{prefix}.{key}", tuple(label(i) for i in pos)))

    add("pert_amp", "scale", perturbed, *mc.amp_factor, "amp_factor", lambda i: f"amp_factor[{names[i]}]")  # type: ignore[call-arg]  # a (lo, hi) pair
    add(
        "pert_freq",
        "scale",
        perturbed & (freq != 0),
        *mc.freq_factor,
        "freq_factor",
        lambda i: f"freq_factor[{names[i]}]",
    )  # type: ignore[call-arg]  # a (lo, hi) pair
    add(
        "pert_phase",
        "add",
        perturbed,
        -mc.phase_jitter,
        mc.phase_jitter,
        "phase_jitter",
        lambda i: f"phase[{names[i]}]",
    )
    add("dist_coef", "scale", coefs, *mc.dist_factor, "dist_factor", lambda i: f"dist_factor[{i}]")  # type: ignore[call-arg]  # a (lo, hi) pair
    add(
        "x0", "add", np.arange(4 * n) < n, -mc.init_offset, mc.init_offset, "init_offset", lambda i: f"init_offset[{i}]"
    )
    for j, rng in enumerate((mc.tau1, mc.tau2)):
        if rng is not None:
            add("tau", "set", np.arange(2) == j, *rng, f"tau{j + 1}", lambda i: f"tau{i + 1}")  # type: ignore[call-arg]  # a (lo, hi) pair
    return Box(tuple(groups), prefix)


def check_valid(robot: Robot, base: SimParams, mc: Ranges, prefix: str = "montecarlo", q_points: int = 17) -> dict:
    """FjtuneError unless the model stays valid over the whole box: the joint stiffness K(theta)
    and the actuator inertia J(theta) positive and the link inertia M(q, theta) positive definite for every theta the perturbations
    reach (theta0_j +- s |amp_j| max(|lo|, |hi|) of montecarlo.amp_factor) and every q of the
    robot's workspace (:func:`fjtune.model.workspace.q_points`: a grid of ``q_points`` per joint,
    or for many joints samples plus a local descent of M's smallest eigenvalue). The extremes are
    taken at the corners of the parameters' box: exact where M and J are affine in the perturbed
    parameters (both of the paper's examples: masses, inertias), where the smallest eigenvalue is
    concave in theta. Returns what was checked: the q points' record and M's smallest eigenvalue."""
    pl = base.plant
    amp = np.abs(np.asarray(pl.pert_amp, float)) * float(np.asarray(pl.scales)[0])
    reach = amp * max(abs(mc.amp_factor[0]), abs(mc.amp_factor[1]))
    theta0 = np.asarray(pl.theta0, float)
    moving = np.flatnonzero(reach > 0)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=len(moving)))) if len(moving) else np.zeros((1, 0))
    thetas = np.tile(theta0, (len(corners), 1))
    thetas[:, moving] += corners * reach[moving]
    n = robot.n
    where = workspace.q_points(robot.workspace, n, q_points)
    qs = where.points
    T, Q = np.repeat(thetas, len(qs), 0), np.tile(qs, (len(thetas), 1))  # every corner at every q
    J = np.asarray(robot.plant.actuator_inertia(jnp.asarray(thetas.T)))  # (n, corners)
    M = np.asarray(robot.plant.inertia(jnp.asarray(Q.T), jnp.asarray(T.T)))  # (n, n, N)
    M = np.moveaxis(M.reshape(n, n, -1), -1, 0)
    eig = np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, 1, 2))).min(axis=1)
    if where.method == "sampled":  # descend from the worst (q, corner) pairs to a local minimum

        def lam_min(q, th):
            Mq = robot.plant.inertia(q, th)
            return jnp.linalg.eigvalsh(0.5 * (Mq + Mq.T))[0]

        worst = np.argsort(eig)[: workspace.LOCAL_STARTS]
        eig = np.concatenate([eig, workspace.local_min(lam_min, Q[worst], where.ranges, T[worst])[1]])
    K = np.asarray(robot.plant.stiffness(jnp.asarray(thetas.T)))  # (n, corners)
    allowed = (
        "the box must keep the joint stiffness K > 0, the actuator inertia J > 0 and the inertia M positive "
        "definite wherever the perturbations reach (theta0 +- uncertainty.perturbation_scale |amp| "
        "max|amp_factor|)"
    )
    key = f"{prefix}.amp_factor"
    if np.any(K <= 0):
        j, c = np.unravel_index(np.argmin(K), K.shape)
        raise FjtuneError(key, list(mc.amp_factor), f"{allowed}; K{j + 1} = {K[j, c]:.3g} at a corner of the box")
    if np.any(J <= 0):
        j, c = np.unravel_index(np.argmin(J), J.shape)
        raise FjtuneError(key, list(mc.amp_factor), f"{allowed}; J{j + 1} = {J[j, c]:.3g} at a corner of the box")
    if np.any(eig <= 0):
        raise FjtuneError(key, list(mc.amp_factor), f"{allowed}; M has eigenvalue {eig.min():.3g} at a corner")
    checked = {"q": where.record(), "min_eig_M": float(eig.min())}
    friction = robot.plant.friction
    sides = [] if friction is None else [(k, getattr(friction, k)) for k in ("link", "motor")]
    for side, fn in sides:
        if fn is None:
            continue
        fc = np.asarray(fn(jnp.asarray(thetas.T)))  # (3, n, corners): Fc, Fv, width
        bad = (fc[:2] < 0).any(axis=(0, 1)) | (fc[2] <= 0).any(axis=0)
        if bad.any():
            raise FjtuneError(
                key,
                list(mc.amp_factor),
                f"the box must keep friction.{side}'s coulomb and viscous >= 0 and its width > 0 wherever the "
                f"perturbations reach; (coulomb, viscous, width) per joint at a corner: "
                f"{np.round(fc[:, :, int(np.argmax(bad))].T, 6).tolist()}",
            )
    return checked
