"""What one closed-loop run is: per-member numbers (dynamic), batch-wide settings, and what of
those the compiled step depends on (:class:`StepSettings`, static) or reads as data (:class:`Span`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float, Int

from ..errors import FjtuneError
from ..model.plant import PlantParams
from ..model.reference import Reference
from ..runtime import host_array

GAIN_NAMES = ("k1", "k2", "k01", "k3", "k4", "k02")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimParams:
    """Every number of one closed loop. A batch is the same pytree with a leading axis."""

    plant: PlantParams
    gains: Float[Array, "6"]  # k1, k2, k01, k3, k4, k02
    x0: Float[Array, " 4n"]  # q1, q1', q2, q2' at t = 0 (and before: constant history)
    eta0: Float[Array, " 2n"]  # eta10, eta20 of Theorem 3.1's initialisation
    ref: Reference
    sample_time: Float[Array, ""]  # backward-difference baseline's T (unused by the observer)

    def replace(self, **kw) -> SimParams:
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Batch-wide settings. The buffer's length (tau_max / dt, rounded up to a power of two),
    switching and, for a saved trajectory, save_every / dt and t_end recompile (:meth:`program`,
    the output's shape); dt, t_end, settle and divergence_threshold are otherwise data
    (:meth:`span`)."""

    dt: float = 1e-3
    t_end: float = 20.0
    settle: float | None = None  # start of the measuring window; None: t_end / 2
    save_every: float = 1e-3
    tau_max: float = 2.0  # delays up to this fit the ring buffer (rounded up to a power of 2)
    divergence_threshold: float = 1e6
    switching: str = "corrected"  # "corrected": switches placed inside the step; "blind"

    def __post_init__(self):
        # Only the buffer's capacity matters to the compiled program: delays that fit the same
        # capacity share one program (and one cache entry).
        need = int(math.ceil(self.tau_max / self.dt)) + 4
        capacity = ((1 << (need - 1).bit_length()) - 4) * self.dt
        object.__setattr__(self, "tau_max", capacity)

    @property
    def n_steps(self) -> int:
        return whole_steps("sim.t_end", self.t_end, self.dt)

    @property
    def save_stride(self) -> int:
        return whole_steps("sim.save_every", self.save_every, self.dt)

    @property
    def save_points(self) -> int:
        """Points of a saved trajectory: t = 0 and every save_every after it (the output's shape)."""
        return self.n_steps // self.save_stride + 1

    @property
    def settle_time(self) -> float:
        return self.t_end / 2 if self.settle is None else self.settle

    @property
    def buffer_len(self) -> int:
        return self.program().buffer_len

    def program(self) -> StepSettings:
        """What the compiled step depends on (the rest is data: :meth:`span`)."""
        # Room for the longest delay plus the 3-point read window: a power of two (__post_init__),
        # so that nearby delays, and steps given the same capacity, share one compiled program.
        return StepSettings(buffer_len=int(round(self.tau_max / self.dt)) + 4, switching=self.switching)

    def span(self) -> Span:
        """The step, the run's length, measuring window and threshold, as data for the compiled
        program."""
        return Span(
            dt=float(self.dt),  # type: ignore[arg-type]
            n_steps=np.int32(self.n_steps),  # type: ignore[arg-type]
            settle_time=float(self.settle_time),  # type: ignore[arg-type]  # host scalars as leaves
            threshold=float(self.divergence_threshold),  # type: ignore[arg-type]
        )  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class StepSettings:
    """The batch-wide settings a compiled step depends on (static): a new value recompiles. The
    step itself is data (:class:`Span`): runs at different steps whose buffers have the same
    length share a program."""

    buffer_len: int  # grid points the delay ring buffer holds
    switching: str


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Span:
    """The run's step and extent as data, so that runs differing only in their step (with the
    same buffer length), length, measuring window or threshold share one compiled program
    (Python floats: they take the run's precision)."""

    dt: Float[Array, ""]  # the step [s]
    n_steps: Int[Array, ""]
    settle_time: Float[Array, ""]  # start of the measuring window [t_s, t_end]
    threshold: Float[Array, ""]  # |x| above it is growth (SimSettings.divergence_threshold)


@dataclasses.dataclass(frozen=True)
class StepControl:
    """How each member's step is chosen and how verdicts are checked (host-side policy)."""

    auto: bool = True  # the accuracy step dt_max unless stability needs a smaller one
    dt_max: float = 1e-3  # the accuracy step (meets the paper cases' 1e-5 rad)
    grid: float | None = (
        None  # auto steps are grid / (m0 2^j), halvings of the accuracy step; None: settings.save_every
    )
    safety: float = 0.8  # auto steps keep every mode inside safety x the region's boundary
    jac_points: int = 3  # Jacobians taken along the run (besides t = 0)
    verify: bool = False  # re-run failed, thin-margin and sampled members at smaller steps
    refine_factor: int = 4  # each refinement divides the step by this
    refine_levels: int = 2  # at most this many refinements (dt/4, dt/16)
    sample_fraction: float = 0.02  # ok members re-run at random (an error bar on the numerics)
    rtol: float = 0.01  # an ok member's ultimate bound must agree across two steps to this
    thin_margin: float = 1.25  # members whose margin along the run is below this are verified

    def __post_init__(self):
        if not (isinstance(self.refine_factor, int) and self.refine_factor >= 2):
            raise FjtuneError("sim.refine_factor", self.refine_factor, "must be an integer >= 2")
        if not (isinstance(self.refine_levels, int) and self.refine_levels >= 1):
            raise FjtuneError("sim.refine_levels", self.refine_levels, "must be an integer >= 1")
        if not 0 <= self.sample_fraction <= 1:
            raise FjtuneError("sim.verify_fraction", self.sample_fraction, "must be in [0, 1]")
        if not (math.isfinite(self.rtol) and self.rtol > 0):
            raise FjtuneError("sim.verify_rtol", self.rtol, "must be a finite number > 0")
        if not 0 < self.safety <= 1:
            raise FjtuneError("sim.stability_safety", self.safety, "must be in (0, 1]")


def whole_steps(key: str, value: float, dt: float) -> int:
    """``value / dt`` as a positive whole number (FjtuneError naming ``key`` if it is not one)."""
    k = value / dt
    r = int(round(k))
    if r < 1 or abs(k - r) > 1e-6 * max(1.0, k):
        raise FjtuneError(key, value, f"must be a positive multiple of sim.dt={dt}")
    return r


def stack(members: list[SimParams]) -> SimParams:
    """A batch from a list of single-member parameters."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *members)


def broadcast(params: SimParams, batch: int) -> SimParams:
    """Repeat one member ``batch`` times (then vary leaves with ``replace``)."""

    def repeat(x):
        # Outside a trace, numpy repeats a leaf without compiling a program; a weak-typed leaf
        # keeps JAX's broadcast, which keeps the weak type (numpy has none).
        if isinstance(x, jax.core.Tracer) or getattr(x, "weak_type", False):
            return jnp.broadcast_to(x, (batch,) + jnp.shape(x))
        return host_array(np.broadcast_to(np.asarray(x), (batch,) + np.shape(x)))

    return jax.tree.map(repeat, params)


def with_gains(params: SimParams, gains: Float[ArrayLike, "6"]) -> SimParams:
    """Every member of the batch ``params`` given the same ``gains`` (traceable)."""
    return params.replace(gains=jnp.broadcast_to(jnp.asarray(gains, params.gains.dtype), params.gains.shape))


def with_each_gains(params: SimParams, gains: Iterable[Float[ArrayLike, "6"]]) -> SimParams:
    """The batch ``params`` (B members) once per gain set: n * B members, set by set (member
    i * B + b is member b with ``gains[i]``), so a (n * B,) result reshapes to (n, B)."""
    return jax.tree.map(lambda *a: jnp.concatenate(a), *[with_gains(params, g) for g in gains])


def batch_size(params: SimParams) -> int:
    return int(np.shape(params.gains)[0])


def padded_chunks(params: SimParams, size: int) -> list[tuple[int, SimParams]]:
    """The batch cut into chunks of ``size`` members: (members that are real, chunk). The last
    chunk is padded with copies of its last member, so one compiled program serves them all
    (host numpy: this is bookkeeping, not a computation to compile)."""
    out = []
    for i in range(0, batch_size(params), size):
        chunk = jax.tree.map(lambda a: a[i : i + size], params)  # noqa: B023 called within the iteration
        m = batch_size(chunk)
        if m < size:
            chunk = jax.tree.map(lambda a: np.concatenate([a, np.repeat(a[-1:], size - m, 0)]), chunk)  # noqa: B023 called within the iteration
        out.append((m, chunk))
    return out
