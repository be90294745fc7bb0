"""What a controller is: a small pure object with an ``init`` and a ``step``.

A controller sees only measurements (q1, q2), the reference and the nominal model. It has a
continuous state ``c`` (a tuple of arrays, integrated with the plant; its derivative comes from
``step`` in the same structure) and a
discrete state ``z`` (updated by ``sample`` at grid points, e.g. a sample-and-hold). The plant
never knows which controller drives it. Every function acts elementwise on trailing batch axes
(q1 of shape (n, B)): the engine calls them on whole-batch vectors.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
from jaxtyping import Array, Float

from ..model.reference import RefSample


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Nominal:
    """Diagonals of the nominal K0, J0, B0 (all the controller knows of the actuator side)."""

    K0: Float[Array, " n"]
    J0: Float[Array, " n"]
    B0: Float[Array, " n"]


class Controller(Protocol):
    @property
    def name(self) -> str:
        """The name records and the config's ``controller.kind`` use."""

    def continuous_size(self, n: int) -> int: ...

    def init(self, q1, q2, ref: RefSample, gains, eta0, sample_time) -> tuple[Any, Any]:
        """(c0, z0) at t = 0: the continuous state (a tuple of arrays, () if none) and the
        discrete state."""

    def step(self, q1, q2, c, z, ref: RefSample, gains, nom: Nominal) -> tuple[Array, Any]:
        """(u, dc/dt) at one time; dc/dt has the structure of c."""

    def sample(self, k, dt, q1, q2, z, sample_time) -> Any:
        """Discrete update after the step that ends at grid point k (t = k dt)."""
