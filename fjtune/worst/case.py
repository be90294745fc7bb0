"""The worst case of one closed loop over the box of its Monte-Carlo ranges, beside the
Monte-Carlo maximum of the same budget (the library half of ``python -m fjtune worst``, and of
``tune.adversary``'s held-out check; :mod:`.from_config` builds its parts from ``worst.*``).

1. A first batch of Monte-Carlo draws (ids 0 .. first_batch-1 of ``seed``: the sweep's and
   tune's draws) is simulated with the configured step control and verification.
2. Its worst ``starts`` draws that stayed bounded seed the ascent (:func:`.search.ascend`) in
   the box of the ``montecarlo.*`` ranges (:mod:`fjtune.sim.uncertainty`), for the iterations
   the budget leaves, every run at the starts' smallest step, the ultimate bound's stand-in on
   the grid ``worst.save_every`` (saving the trajectory every step costs about a third more). (If a draw of the batch already fails, that failure is the worst case.)
3. The ascent's best point per start, and every plant that failed on the way, are simulated
   again as in 1.: the true measure (or a verified failure) picks the worst plant.
4. With ``worst.compare``, draws first_batch .. budget-1 complete a Monte-Carlo batch of the
   whole budget: its maximum is the figure the search is measured against.

The worst plant replays with ``simulate`` from overrides alone
(:func:`.from_config.replay_overrides`): every number of it is a config key (``plant.pert_amp``
..., ``init.q1``, ``plant.tau1``/``tau2``).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..errors import FjtuneError
from ..sim.metrics import METRIC_NAMES
from ..sim.montecarlo import Ranges, draw
from ..sim.params import SimParams, SimSettings, StepControl
from ..sim.problem import Problem
from ..sim.simulate import simulate
from ..sim.status import Status
from ..sim.uncertainty import box_from
from .measures import check_measure
from .probe import GRADIENTS, Probe
from .search import Ascent, ascend, check_budget, running_max, worst_draws, worst_of

REPORTED = (*METRIC_NAMES, "status", "dt", "verified", "step_margin")  # of the worst plant's final run
FAILED_CANDIDATES = 4  # plants that failed during the ascent, simulated again at most (as the budget allows)


@dataclasses.dataclass(frozen=True)
class Search:
    """How the worst case is searched, checked when built (FjtuneError naming ``search.FIELD``):
    the ``measure`` maximised; the compute ``budget`` in forward runs of one member, of which the
    ``first_batch`` of Monte-Carlo draws seeds the ascent from its worst ``starts``, with
    ``directions`` random directions per start and iteration; the initial ``step`` and the
    forward-difference ``fd_step`` in box units; the ``power`` of the ultimate bound's smooth
    stand-in on the time grid ``save_every``; the directional ``gradient`` (``fd`` or ``jvp``);
    and with ``compare``, the Monte-Carlo maximum of the whole budget beside it."""

    measure: str = "ultimate_bound"
    budget: int = 1000
    first_batch: int = 256
    starts: int = 4
    directions: int = 7
    step: float = 0.25
    fd_step: float = 1e-4
    power: int = 16
    save_every: float = 0.01
    gradient: str = "fd"
    compare: bool = True

    def __post_init__(self):
        check_measure(self.measure, "search.measure")
        if self.gradient not in GRADIENTS:
            raise FjtuneError("search.gradient", self.gradient, f"must be one of {', '.join(GRADIENTS)}")
        for name in ("step", "fd_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise FjtuneError(f"search.{name}", v, "must be in (0, 1] (box units: the box is [0, 1]^d)")
        if not (isinstance(self.power, int) and self.power >= 2):
            raise FjtuneError("search.power", self.power, "must be an integer >= 2")
        if not (isinstance(self.save_every, (int, float)) and self.save_every > 0):
            raise FjtuneError("search.save_every", self.save_every, "must be a number > 0 (seconds)")
        self.iterations  # noqa: B018  # raises unless the budget pays for one iteration

    @property
    def iterations(self) -> int:
        """The ascent's iterations the budget pays for."""
        return check_budget(self.budget, self.first_batch, self.starts, self.directions, "search")


def with_box_delays(settings: SimSettings, base: SimParams, ranges: Ranges) -> SimSettings:
    """``settings`` with a delay buffer that holds every delay of the box."""
    tops = [float(max(r)) for r in (ranges.tau1, ranges.tau2) if r is not None]
    longest = max([float(np.max(np.asarray(base.plant.tau))), *tops])
    return dataclasses.replace(settings, tau_max=max(settings.tau_max, longest))


@dataclasses.dataclass(frozen=True)
class WorstCase:
    measure: str
    coordinates: dict[str, float]  # the box's coordinates of the worst plant, by name (0 .. 1)
    numbers: dict[str, float]  # their physical values (factors, offsets, delays)
    params: SimParams  # the worst plant (one member)
    metrics: dict  # its final run (REPORTED)
    source: str  # "ascent", "failure during the ascent" or "Monte-Carlo draw I"
    montecarlo: dict  # first batch's and the whole budget's maxima
    ascent: Ascent | None
    compute: dict  # members run, by part, against the budget
    seconds: dict  # wall time of each part


def _measures(res, i: int) -> dict:
    m: dict[str, Any] = {k: float(res.metrics.column(k)[i]) for k in REPORTED if k != "status"}
    m["verified"] = bool(res.metrics.verified[i])
    m["status"] = Status(int(res.metrics.status[i])).label
    return m


def worst_case(
    problem: Problem,
    search: Search,
    ranges: Ranges,
    *,
    seed: int = 0,
    settings: SimSettings | None = None,
    step: StepControl | None = None,
    memory_budget_mb: float = 2048.0,
    gains: Float[np.ndarray, "6"] | None = None,
    iterations: int | None = None,
    compare: bool | None = None,
    progress: bool = False,
) -> WorstCase:
    """The worst case of ``problem``'s member over the box of the Monte-Carlo ``ranges``
    (module docstring), its draws those of ``seed``. ``settings``: the runs' (default: the
    problem's, with a delay buffer for the box's delays); ``step``: the step control (default:
    the problem's, verified); ``gains``: other gains than the problem's (tune's designs);
    ``iterations``: fewer ascent steps than the budget's; ``compare``: instead of the search's."""
    w = search
    iterations = w.iterations if iterations is None else iterations
    compare = w.compare if compare is None else compare
    robot, controller = problem.robot, problem.controller
    base = (
        problem.params
        if gains is None
        else problem.params.replace(gains=jnp.asarray(gains, problem.params.gains.dtype))
    )
    settings = with_box_delays(problem.settings, base, ranges) if settings is None else settings
    step = dataclasses.replace(problem.step, verify=True) if step is None else step
    run = lambda batch: simulate(
        robot,
        batch,
        controller=controller,
        settings=settings,
        step=step,
        memory_budget_mb=memory_budget_mb,
        dtype=problem.dtype,
    )
    box = box_from(robot, base, ranges)
    seconds, t0 = {}, time.perf_counter()
    first = draw(base, ranges, seed, np.arange(w.first_batch))
    res0 = run(first)
    seconds["first_batch"] = time.perf_counter() - t0
    true0, status0 = res0.metrics.column(w.measure), res0.metrics.status
    ascent, source = None, None
    compute = {"budget": w.budget, "first_batch": w.first_batch, "ascent": 0, "final": 0}
    if Status.is_failure(status0).any():  # a draw fails already: that is the worst case
        i = worst_of(true0, status0)
        z = box.coordinates(base, jax.tree.map(lambda a: a[i : i + 1], first))
        final, pick, source = res0, i, f"Monte-Carlo draw {i}"
        params = jax.tree.map(lambda a: np.asarray(a[i]), first)
    else:
        starts = worst_draws(true0, status0, w.starts)
        z0 = box.coordinates(base, jax.tree.map(lambda a: a[starts], first))
        dt = float(np.min(res0.metrics.dt[starts]))  # one step for every run of the search
        probe = Probe(
            robot,
            controller,
            dataclasses.replace(settings, dt=dt, save_every=float(w.save_every)),
            base,
            box,
            w.measure,
            w.power,
            memory_budget_mb,
        )
        t0 = time.perf_counter()
        ascent = ascend(
            probe,
            z0,
            iterations,
            directions=w.directions,
            step=w.step,
            fd_step=w.fd_step,
            gradient=w.gradient,
            seed=seed,
            progress=progress,
        )
        seconds["ascent"] = time.perf_counter() - t0
        compute["ascent"] = probe.members_run + probe.jvp_members_run
        compute["ascent_jvp_members"] = probe.jvp_members_run
        room = w.budget - w.first_batch - compute["ascent"]  # >= 2 starts by the budget's iterations
        points = ascent.candidates[: max(len(ascent.best), min(room, 2 * w.starts + FAILED_CANDIDATES))]
        t0 = time.perf_counter()
        candidates = box.members(base, points)
        final = run(candidates)
        seconds["final"] = time.perf_counter() - t0
        compute["final"] = len(points)
        pick = worst_of(final.metrics.column(w.measure), final.metrics.status)
        climbed = len(ascent.best) + int(np.any(ascent.top != ascent.best, axis=1).sum())  # then the failures
        source = "ascent" if pick < climbed else "failure during the ascent"
        z = points[pick : pick + 1]
        params = jax.tree.map(lambda a: np.asarray(a[pick]), candidates)
    mc: dict[str, Any] = {
        "first_batch": {
            "draws": w.first_batch,
            "max": _max(true0, status0),
            "failures": int(Status.is_failure(status0).sum()),
            "worst_draw": int(worst_of(true0, status0)),
        }
    }
    if compare:
        t0 = time.perf_counter()
        rest = run(draw(base, ranges, seed, np.arange(w.first_batch, w.budget))) if w.budget > w.first_batch else None
        seconds["compare"] = time.perf_counter() - t0 + seconds["first_batch"]
        true = np.concatenate([true0, rest.metrics.column(w.measure)]) if rest else true0
        status = np.concatenate([status0, rest.metrics.status]) if rest else status0
        mc["budget"] = {
            "draws": w.budget,
            "max": _max(true, status),
            "failures": int(Status.is_failure(status).sum()),
            "worst_draw": int(worst_of(true, status)),
            "running_max": running_max(true, status),
        }
    return WorstCase(
        measure=w.measure,
        coordinates=dict(zip(box.names, map(float, z[0]))),
        numbers=box.describe(base, z[0]),
        params=params,
        metrics=_measures(final, pick),
        source=source,
        montecarlo=mc,
        ascent=ascent,
        compute=compute,
        seconds=seconds,
    )


def _max(true, status) -> float:
    """The largest measure of the ok draws (inf if any failed)."""
    if Status.is_failure(status).any():
        return float("inf")
    ok = Status.is_ok(status)
    return float(np.max(np.asarray(true)[ok])) if ok.any() else float("nan")
