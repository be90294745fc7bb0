"""The worst-case search's config edge: ``worst.*`` into a :class:`.case.Search`, checked once
with errors that name the config's keys (``worst.step``) where the library names its fields
(``search.step``), the checks that need the experiment (the grid the stand-in is sampled on,
the model's validity over the box), the search's step control, and the overrides
that replay a plant found. The rest of :mod:`fjtune.worst` never reads the config.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

from ..config import Config, auto_step, gains_of, step_control_from
from ..errors import FjtuneError
from ..sim.params import GAIN_NAMES, SimParams
from ..sim.problem import Problem
from ..sim.uncertainty import box_from, check_valid
from .case import Search, WorstCase, worst_case


def search_from(cfg: Config, key: str = "worst") -> Search:
    """The search of ``cfg.worst``; FjtuneError naming ``{key}.FIELD``."""
    w = cfg.worst
    try:
        return Search(
            measure=w.measure,
            budget=w.budget,
            first_batch=w.first_batch,
            starts=w.starts,
            directions=w.directions,
            step=w.step,
            fd_step=w.fd_step,
            power=w.power,
            save_every=w.save_every,
            gradient=w.gradient,
            compare=w.compare,
        )
    except FjtuneError as e:
        rename = lambda text: text.replace("search.", f"{key}.")
        raise FjtuneError(rename(e.key), e.value, rename(e.allowed)) from None


def validate(cfg: Config, problem: Problem, key: str = "worst") -> Search:
    """Every worst.* value, and the box: its ranges (``fjtune.config.validate`` checked lo <= hi)
    and the model's validity over it; returns the search. FjtuneError on bad input."""
    w = cfg.worst
    search = search_from(cfg, key)
    grid = cfg.sim.save_every if auto_step(cfg) else cfg.sim.dt  # every step of the search divides it
    if not (
        w.save_every <= cfg.sim.t_end
        and abs(w.save_every / grid - round(w.save_every / grid)) < 1e-6 * max(1.0, w.save_every / grid)
    ):
        raise FjtuneError(
            f"{key}.save_every",
            w.save_every,
            f"must be a multiple of {grid:g} s (sim.save_every with sim.dt=auto, else sim.dt) and at most sim.t_end",
        )
    check_valid(problem.robot, problem.params, cfg.montecarlo)
    if not box_from(problem.robot, problem.params, cfg.montecarlo).size:
        raise FjtuneError("montecarlo", "ranges", "leave nothing uncertain: every range is a point (widen one)")
    return search


def worst_case_of(
    cfg: Config,
    problem: Problem,
    *,
    gains: Float[np.ndarray, "6"] | None = None,
    iterations: int | None = None,
    compare: bool | None = None,
    progress: bool = False,
) -> WorstCase:
    """:func:`.case.worst_case` of ``problem`` as ``cfg`` configures it (worst.*, the
    montecarlo.* ranges, the seed, sim.*'s step control verified and memory budget; the delay
    buffer widened to the box's delays unless sim.tau_max sets it)."""
    return worst_case(
        problem,
        validate(cfg, problem),
        cfg.montecarlo,
        seed=cfg.seed,
        settings=problem.settings if cfg.sim.tau_max is not None else None,
        step=step_control_from(cfg, verify_default=True),
        memory_budget_mb=cfg.sim.memory_budget_mb,
        gains=gains,
        iterations=iterations,
        compare=compare,
        progress=progress,
    )


def replay_overrides(cfg: Config, params: SimParams) -> list[str]:
    """The overrides with which ``simulate +experiment=NAME`` simulates ``params`` (one member of
    the config's experiment): every perturbation number, the coefficients, q1(0), the delays,
    and the gains where they are not the config's; the step control verifies as the search's
    final runs did (``sim.verify=true``)."""
    n = len(np.asarray(params.x0)) // 4
    pl = params.plant
    listed = lambda v: "[" + ",".join(repr(float(x)) for x in np.asarray(v).reshape(-1)) + "]"
    out = [f"plant.{k}={listed(getattr(pl, k))}" for k in ("pert_amp", "pert_freq", "pert_phase", "dist_coef")]
    out += [
        f"init.q1={listed(np.asarray(params.x0)[:n])}",
        f"plant.tau1={float(pl.tau[0])!r}",
        f"plant.tau2={float(pl.tau[1])!r}",
    ]
    if not np.array_equal(np.asarray(params.gains, float), gains_of(cfg)):
        out += [f"gains.{g}={float(v)!r}" for g, v in zip(GAIN_NAMES, np.asarray(params.gains))] + ["gains.scale=1"]
    return out + ["sim.verify=true"]
