"""Robustness margins: the largest factor by which one quantity of the plants can grow while the
loop's failure probability stays decided below a level (the library half of ``python -m fjtune
margin``).

A direction is one or more per-member keys (:data:`DIRECTIONS`, or any key of
:data:`fjtune.study.axes.KEYS`); factor s multiplies each key's value in every Monte-Carlo draw
(after the draw: a drawn delay is scaled too), except the joint stiffness, which is divided by s
(``uncertainty.stiffness_scale``: the plant's K becomes K / s, nominal and perturbation alike,
while the controller's K0 stays the model's). Draw j is the same plant at every factor (its
numbers depend on (seed, j) alone), so the factors differ by the scaling only.

The search is a multisection on the batch axis: ``batch`` factors x ``draws`` draws are simulated
as one batch (verified verdicts: a failure diverges at two steps inside RK4's region), each
factor's failure probability is decided against the level with its Clopper-Pearson bounds
(:func:`fjtune.study.statements.point_decisions`), then the next batch spans the bracket between
the largest factor decided "passes" below the first decided "fails" and that one, until the
bracket is within ``rtol`` or a batch decides nothing new inside it (the draws cannot decide
there). With ``looks`` L > 1 a batch's draws come in L looks of ceil(draws / L), as a sequential
sweep's do (:mod:`fjtune.study.sequential`): after each look a factor decided above or below the
level (Bonferroni-corrected over the L planned looks) stops drawing, and the next look draws the
next draws of the factors still undecided, in one batch. Draw j is the same plant whichever look
simulates it and the engine's bits do not depend on the batch around a member, so the verdicts
are those of the fixed design's first draws, and the schedule, a function of them, is the same on
every run. A factor at which the model is invalid (K, J not positive, M not positive definite over
the draws' box) is never simulated: it ends the search there, with the reason.

The answer is an interval (:class:`Margin`): the factor that passes, the factor that fails, and
the undecided factors between; it is a statement about the draws' distribution with the
quantity scaled, not a proof over an uncertainty set.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FjtuneError
from ..runtime import float64_scope
from ..sim.montecarlo import Ranges, draw
from ..sim.params import GAIN_NAMES, SimParams, StepControl, batch_size, broadcast
from ..sim.problem import Problem
from ..sim.simulate import simulate
from ..sim.status import Status
from ..sim.uncertainty import check_valid
from .axes import KEYS, SETTERS
from .confidence import (
    Decision,
    bonferroni,
    clopper_pearson,
    decide_quantile,
    failure_upper_bound,
    samples_needed,
)
from .statements import P95, point_decisions

# The shipped directions: name -> the per-member keys the factor scales together.
DIRECTIONS = {
    "delays": ("plant.tau1", "plant.tau2"),
    "tau1": ("plant.tau1",),
    "tau2": ("plant.tau2",),
    "perturbation": ("uncertainty.perturbation_scale",),
    "delayed_terms": ("uncertainty.delayed_term_scale",),
    "disturbance": ("uncertainty.disturbance_scale",),
    "stiffness": ("uncertainty.stiffness_scale",),
}
INVERSE = ("uncertainty.stiffness_scale",)  # divided by the factor: a loss of stiffness grows with it

_SCALE_INDEX = {
    "uncertainty.perturbation_scale": 0,
    "uncertainty.delayed_term_scale": 1,
    "uncertainty.disturbance_scale": 2,
}


def value_of(p: SimParams, key: str):
    """The batch's current value of ``key``, one per member (what the factor multiplies)."""
    B = batch_size(p)
    if key.startswith("gains.") and key != "gains.scale":
        return p.gains[:, GAIN_NAMES.index(key.split(".")[1])]
    if key == "gains.scale":  # the setter multiplies the gains by the value
        return jnp.ones(B, p.gains.dtype)
    if key in ("plant.tau1", "plant.tau2"):
        return p.plant.tau[:, int(key[-1]) - 1]
    if key in _SCALE_INDEX:
        return p.plant.scales[:, _SCALE_INDEX[key]]
    if key == "uncertainty.stiffness_scale":
        s = p.plant.stiffness_scale
        return jnp.ones(B, p.gains.dtype) if s is None else s
    if key == "reference.omega":
        return p.ref.omega
    if key == "controller.sample_time":
        return p.sample_time
    raise KeyError(key)


def keys_of(direction: str) -> tuple[str, ...]:
    """The per-member keys of a direction; FjtuneError for one that is neither shipped nor a key."""
    if direction in DIRECTIONS:
        return DIRECTIONS[direction]
    if direction in KEYS:
        return (direction,)
    raise FjtuneError(
        "margin.direction", direction, f"must be one of {', '.join(DIRECTIONS)} or a per-member key: {', '.join(KEYS)}"
    )


def scaled(params: SimParams, keys: tuple[str, ...], factors) -> SimParams:
    """The batch ``params`` with every key of the direction scaled by each member's factor."""
    f = jnp.asarray(factors, params.gains.dtype)
    for key in keys:
        if key == "plant.torque_limit":  # per joint: each joint's own limit times the factor
            params = params.replace(plant=params.plant.replace(torque_limit=params.plant.torque_limit * f[:, None]))
            continue
        v = value_of(params, key)
        params = SETTERS[key](params, v / f if key in INVERSE else v * f)
    return params


def check_direction(member: SimParams, keys: tuple[str, ...]) -> None:
    """FjtuneError where the factor would change nothing (the key's value is 0, or no torque limit)."""
    one = broadcast(member, 1)
    for key in keys:
        if key == "plant.torque_limit":
            if not np.all(np.isfinite(np.asarray(member.plant.torque_limit))):
                raise FjtuneError(
                    "margin.direction",
                    key,
                    "has no limit to scale (plant.torque_limit is null on some joint): set plant.torque_limit",
                )
        elif key not in INVERSE and float(np.asarray(value_of(one, key))[0]) == 0.0:
            raise FjtuneError(
                "margin.direction", key, f"is 0 in this experiment: a factor on it changes nothing (set {key} > 0)"
            )


def draws_to_decide(level: float, confidence: float, looks: int = 1) -> int:
    """The fewest draws with which a factor can be decided "passes" (none of them failing), its
    test at each of ``looks`` looks at the Bonferroni-corrected confidence."""
    return int(samples_needed(level, 1.0 - float(bonferroni(confidence, looks))))


@dataclasses.dataclass(frozen=True)
class Search:
    """The search's numbers: draws per factor, factors per batch, the first batch's span, the
    largest factor ever tried, the bracket's relative width to stop at, the batches at most."""

    draws: int = 64
    batch: int = 12
    start: float = 1.0
    stop: float = 8.0
    max_factor: float = 64.0
    rtol: float = 0.02
    rounds: int = 8
    level: float = 0.05
    confidence: float = 0.95
    bound_max: float | None = None  # the performance margin's bound on the ultimate bound's p95
    seed: int = 0
    looks: int = 1  # sequential stopping: the draws in this many looks (1: every factor gets every draw)

    @property
    def per_look(self) -> int:
        return math.ceil(self.draws / self.looks)

    def check(self) -> None:
        """FjtuneError where the looks cannot be kept or the draws cannot decide any factor (the
        config layer checks the rest)."""
        need = draws_to_decide(self.level, self.confidence, self.looks)
        if failure_upper_bound(0, self.draws, bonferroni(self.confidence, self.looks)) >= self.level:
            looks = f" in margin.looks={self.looks} looks" if self.looks > 1 else ""
            raise FjtuneError(
                "margin.draws",
                self.draws,
                f"cannot decide any factor: with no failure, {need} draws{looks} "
                f"are needed to decide failure probability < sweep.failure_level={self.level:g} at "
                f"sweep.confidence={self.confidence:g}",
            )


@dataclasses.dataclass(frozen=True)
class Bracket:
    """One criterion's answer: the largest factor up to which every factor tried is decided
    "passes", the smallest decided "fails" (None where the search found none), the factors tried
    between (undecided, or passing above one that is not), why the search stopped."""

    criterion: str  # "failure" or "bound"
    passes: float | None
    fails: float | None
    undecided: list[float]
    reason: str  # "rtol", "undecided", "invalid", "max_factor", "rounds", "below_start"
    rounds: list[list[float]]  # the factors of each batch


@dataclasses.dataclass
class Margin:
    direction: str
    keys: tuple[str, ...]
    search: Search
    results: dict[float, dict]  # factor -> {status, ultimate_bound, dt, verified} of its draws
    failure: Bracket
    bound: Bracket | None
    invalid: tuple[float, str] | None  # the first factor tried at which the model is invalid, and why
    members: int  # members simulated (verification re-runs not counted)
    drawn: SimParams  # the draws at factor 1

    def member(self, f: float, j: int) -> SimParams:
        """Draw j at factor f, one member (no batch axis)."""
        one = jax.tree.map(lambda a: a[j : j + 1], self.drawn)
        return jax.tree.map(lambda a: np.asarray(a[0]), scaled(one, self.keys, [f]))

    def counts(self, f: float) -> dict:
        """A factor's draws, verdict counts, Clopper-Pearson interval and decisions."""
        r, s = self.results[f], self.search
        status = r["status"]
        k, u, n = int(Status.is_failure(status).sum()), int((status == Status.UNRESOLVED).sum()), len(status)
        lo, hi = clopper_pearson(k, n - u, s.confidence)
        out = {
            "factor": f,
            "draws": n,
            "failures": k,
            "unresolved": u,
            "failure_lo": float(lo),
            "failure_hi": float(hi),
            "decision": Decision(int(failure_decision(r, s))).label,
            "verified": int(np.sum(r["verified"])),
            "dt_min": float(np.min(r["dt"])),
        }
        ub = np.where(Status.is_ok(status), r["ultimate_bound"], np.inf)
        out["ultimate_bound_median"] = float(np.median(ub))
        out["ultimate_bound_p95_upper"] = float(_p95_upper(ub, s.confidence))
        if s.bound_max is not None:
            out["bound_decision"] = Decision(int(bound_decision(r, s))).label
        return out

    def failing_draw(self) -> int | None:
        """The first draw that fails at the "fails" end (the plant a replay shows)."""
        if self.failure.fails is None:
            return None
        bad = np.flatnonzero(Status.is_failure(self.results[self.failure.fails]["status"]))
        return int(bad[0]) if len(bad) else None


def _p95_upper(values, confidence: float) -> float:
    from .confidence import quantile_upper_bound

    return float(quantile_upper_bound(np.asarray(values, float), P95, confidence))


def failure_decision(r: dict, s: Search) -> int:
    status = r["status"]
    return int(
        point_decisions(
            int(Status.is_failure(status).sum()),
            int((status == Status.UNRESOLVED).sum()),
            len(status),
            s.level,
            s.confidence,
            s.looks,
        )
    )


def bound_decision(r: dict, s: Search) -> int:
    """The ultimate bound's p95 against ``bound_max``, a failed draw's bound infinite: BELOW
    with every unresolved draw infinite too, ABOVE with the unresolved ones left out."""
    assert s.bound_max is not None  # only asked for when a performance margin is
    status, ub = r["status"], np.asarray(r["ultimate_bound"], float)
    ok, unresolved = Status.is_ok(status), status == Status.UNRESOLVED
    pessimistic = np.where(ok, ub, np.inf)
    optimistic = np.where(ok, ub, np.where(unresolved, np.nan, np.inf))
    below = decide_quantile(pessimistic, P95, s.bound_max, s.confidence) == Decision.BELOW
    above = decide_quantile(optimistic, P95, s.bound_max, s.confidence) == Decision.ABOVE
    return int(Decision.BELOW if below else Decision.ABOVE if above else Decision.UNDECIDED)


RESULT_NAMES = ("status", "ultimate_bound", "dt", "verified")


class _Study:
    """The draws, the cache of simulated factors, the validity of each factor."""

    def __init__(
        self,
        problem: Problem,
        mc: Ranges,
        step: StepControl,
        keys: tuple[str, ...],
        s: Search,
        memory_budget_mb: float,
        progress: bool,
    ):
        self.problem, self.mc, self.step, self.keys, self.s = problem, mc, step, keys, s
        self.memory_budget_mb, self.progress = memory_budget_mb, progress
        self.drawn = draw(problem.params, mc, s.seed, np.arange(s.draws))
        # One buffer for the whole search (a new capacity is a new program): the longest delay a
        # valid factor can reach, at most the run's length (longer ones end the search).
        settings = problem.settings
        grows = any(k in ("plant.tau1", "plant.tau2") for k in keys)
        longest = float(np.max(np.asarray(self.drawn.plant.tau))) * (s.max_factor if grows else 1.0)
        self.settings = dataclasses.replace(settings, tau_max=max(settings.tau_max, min(longest, settings.t_end)))
        self.results: dict[float, dict] = {}
        self.invalid: tuple[float, str] | None = None
        self.members = 0

    def valid(self, f: float) -> bool:
        """False (and the search's end recorded) where the model at factor f is invalid."""
        if self.invalid is not None and f >= self.invalid[0]:
            return False
        base = jax.tree.map(lambda a: a[0], scaled(broadcast(self.problem.params, 1), self.keys, [f]))
        delays = [int(k[-1]) - 1 for k in self.keys if k in ("plant.tau1", "plant.tau2")]
        at_f = np.asarray(scaled(self.drawn, self.keys, np.full(self.s.draws, f)).plant.tau)[:, delays]
        longest = float(np.max(at_f, initial=0.0))
        if longest >= self.problem.settings.t_end:  # the whole run would see the constant initial history
            why = (
                f"a delay reaches {longest:g} s >= sim.t_end={self.problem.settings.t_end:g}: a longer run "
                "decides larger factors"
            )
            self.invalid = (f, why)
            return False
        try:
            check_valid(self.problem.robot, base, self.mc)
        except FjtuneError as e:
            self.invalid = (f, e.allowed.rpartition("; ")[2] or e.allowed)
            return False
        return True

    def drawn_of(self, f: float) -> int:
        return len(self.results[f]["status"]) if f in self.results else 0

    def run(self, factors: list[float], every_draw: bool = False) -> None:
        """Simulate the factors' next draws, look by look (module docstring), each look's as one
        batch, until each factor is decided or has every draw; ``every_draw``: every draw of
        each factor, decided or not (the performance margin's quantile asks for them all)."""
        s = self.s
        while True:
            todo = {}  # factor -> its draws to simulate at this look
            for f in factors:
                n = self.drawn_of(f)
                if n >= s.draws or (
                    n and not every_draw and failure_decision(self.results[f], s) != Decision.UNDECIDED
                ):
                    continue
                todo[f] = np.arange(n, s.draws if every_draw else min(n + s.per_look, s.draws))
            if not todo:
                return
            self._simulate(todo)

    def _simulate(self, todo: dict[float, np.ndarray]) -> None:
        ids = np.concatenate(list(todo.values()))
        factors = np.concatenate([np.full(len(j), f) for f, j in todo.items()])
        batch = scaled(jax.tree.map(lambda a: a[ids], self.drawn), self.keys, factors)
        res = simulate(
            self.problem.robot,
            batch,
            controller=self.problem.controller,
            settings=self.settings,
            step=self.step,
            memory_budget_mb=self.memory_budget_mb,
            dtype=self.problem.dtype,
        )
        self.members += len(ids)
        start = 0
        for f, j in todo.items():
            got = {k: np.asarray(res.metrics.column(k)[start : start + len(j)]) for k in RESULT_NAMES}
            start += len(j)
            before = self.results.get(f)
            self.results[f] = got if before is None else {k: np.concatenate([before[k], got[k]]) for k in got}


def _multisection(study: _Study, decide: Callable[[dict], int], criterion: str, every_draw: bool = False) -> Bracket:
    """The bracket of one criterion (module docstring); factors geometric in each batch.
    ``every_draw``: the criterion decides factors with every draw only (run so)."""
    s = study.s
    rounds: list[list[float]] = []
    factors = [float(f) for f in np.geomspace(s.start, s.stop, s.batch)]
    last = None
    while True:
        valid = []
        for f in factors:
            if not study.valid(f):
                break  # every larger factor of the batch is past the model's end too
            valid.append(f)
        study.run(valid, every_draw)
        rounds.append(valid)
        dec = {
            f: decide(study.results[f]) for f in sorted(study.results) if not every_draw or study.drawn_of(f) == s.draws
        }
        tried = sorted(dec)
        fails = [f for f in tried if dec[f] == Decision.ABOVE]
        F = fails[0] if fails else None
        top = F if F is not None else (study.invalid[0] if study.invalid else math.inf)
        passes = []  # "passes" holds for every factor tried up to it
        for f in tried:
            if f >= top or dec[f] != Decision.BELOW:
                break
            passes.append(f)
        P = passes[-1] if passes else None
        between = [f for f in tried if (P is None or f > P) and f < top]
        if study.progress:
            print(
                f"margin ({criterion}): batch {len(rounds)} of {len(valid)} factors x up to {s.draws} draws; passes "
                f"{P}, fails {F}",
                flush=True,
            )
        done = lambda reason, P=P, F=F, between=between: Bracket(criterion, P, F, between, reason, rounds)
        if tried and dec[tried[0]] == Decision.ABOVE and tried[0] <= s.start:
            return done("below_start")
        if len(rounds) >= s.rounds:
            return done("rounds")
        if F is None:
            if study.invalid is not None:  # narrow the bracket up to the model's end
                end = study.invalid[0]
                if P is None or end / P - 1 <= s.rtol or last == (P, end):
                    return done("invalid")
                last = (P, end)
                factors = [float(f) for f in np.geomspace(P, end, s.batch + 2)[1:-1]]
                continue
            hi = max(tried) if tried else s.start
            if hi >= s.max_factor:
                return done("max_factor")
            grow = s.stop / s.start  # the first batch's span again, above its top
            factors = [float(f) for f in np.geomspace(hi, min(hi * grow, s.max_factor), s.batch + 1)[1:]]
            continue
        if P is None or F / P - 1 <= s.rtol:
            return done("rtol" if P is not None else "undecided")
        if last == (P, F):  # the batch inside the bracket decided nothing new
            return done("undecided")
        last = (P, F)
        factors = [float(f) for f in np.geomspace(P, F, s.batch + 2)[1:-1]]


def margin(
    problem: Problem,
    mc: Ranges,
    step: StepControl,
    direction: str,
    search: Search,
    memory_budget_mb: float = 2048.0,
    progress: bool = False,
) -> Margin:
    """The margin of ``problem``'s design in ``direction`` over ``search.draws`` draws of ``mc``
    (module docstring); FjtuneError on bad input, or where the design fails at ``search.start``
    already (the margin is below it)."""
    search.check()
    keys = keys_of(direction)
    check_direction(problem.params, keys)
    with float64_scope(problem.dtype):
        return _margin(problem, mc, step, direction, keys, search, memory_budget_mb, progress)


def _margin(problem, mc, step, direction, keys, search, memory_budget_mb, progress) -> Margin:
    study = _Study(problem, mc, step, keys, search, memory_budget_mb, progress)
    if not study.valid(search.start):
        why = study.invalid[1] if study.invalid else "invalid"
        raise FjtuneError("margin.start", search.start, f"the model is invalid there ({why})")
    failure = _multisection(study, lambda r: failure_decision(r, search), "failure")
    if failure.reason == "below_start":
        c = study_counts(study, search.start)
        raise FjtuneError(
            "margin.start",
            search.start,
            f"the design fails there ({c}): the margin is below {search.start:g}; lower margin.start to bracket it",
        )
    bound = None
    if search.bound_max is not None:
        bound = _multisection(study, lambda r: bound_decision(r, search), "bound", every_draw=True)
    return Margin(
        direction,
        keys,
        search,
        dict(sorted(study.results.items())),
        failure,
        bound,
        study.invalid,
        study.members,
        study.drawn,
    )


def study_counts(study: _Study, f: float) -> str:
    """A factor's verdicts in words, for the error that the design fails at the start."""
    st = study.results[f]["status"]
    return f"{int(Status.is_failure(st).sum())} of {len(st)} draws fail at factor {f:g}"
