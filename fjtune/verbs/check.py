"""``python -m fjtune check``: Theorem 3.1's chain for one configured closed loop.

:func:`validate` rejects bad input before anything is written; :func:`main` computes the
certificate (:func:`fjtune.theory.certificate.certificate`), prints its table and writes
``check.json``. With ``montecarlo.draw`` the plant checked is that draw.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import Config, params_from, problem_from, require_choice, require_positive, robot_of
from ..config import validate as validate_config
from ..errors import FjtuneError
from ..io import write_json
from ..theory.bounds import check_h_bounds, h_bounds_of, min_time_points, theory_unavailable
from ..theory.certificate import CHECK_MODES, certificate, certificate_table
from ..theory.chain import CONSTANT_NAMES, DELTA_MODES
from ..theory.linear import linearise


def _at_least(key: str, v, lo: int) -> None:
    if not (isinstance(v, int) and v >= lo):
        raise FjtuneError(key, v, f"must be an integer >= {lo}")


def validate(cfg: Config) -> None:
    """Every bad input of the verb as one FjtuneError (called before any directory exists)."""
    validate_config(cfg)  # the gains must be positive: the theorem divides by them
    c = cfg.check
    require_choice("check.mode", c.mode, CHECK_MODES)
    require_choice("check.delta_mode", c.delta_mode, DELTA_MODES)
    for name in CONSTANT_NAMES:
        require_positive(f"check.constants.{name}", getattr(c.constants, name))
    for key, lo in (
        ("search_steps", 1),
        ("search_starts", 1),
        ("search_time_grid", 2),
        ("time_grid", 16),
        ("q_grid", 3),
    ):
        _at_least(f"check.{key}", getattr(c, key), lo)
    if c.q_grid % 2 == 0:
        raise FjtuneError("check.q_grid", c.q_grid, "must be odd (the grid then holds q = 0 and +-pi)")
    require_positive("check.margin", c.margin)
    if c.horizon is not None:
        require_positive("check.horizon", c.horizon)
    params = params_from(cfg)
    if c.tau_bar is not None:
        if len(c.tau_bar) != 2:
            raise FjtuneError(
                "check.tau_bar",
                list(c.tau_bar),
                "delay bounds missing: give [tau1_bar, tau2_bar] (or null for the configured delays)",
            )
        for i, (t, tau) in enumerate(zip(c.tau_bar, np.asarray(params.plant.tau))):
            if not (math.isfinite(t) and t >= tau):
                raise FjtuneError(f"check.tau_bar[{i}]", t, f"must be finite and >= plant.tau{i + 1}={tau:g}")
    need = min_time_points(params, c.horizon)
    if c.time_grid < need:
        raise FjtuneError(
            "check.time_grid",
            c.time_grid,
            f"must be >= {need} to resolve the fastest sinusoid over the window (or shorten check.horizon)",
        )
    robot = robot_of(cfg)
    if theory_unavailable(robot) is None:  # without h_bounds check records the bounds and says why it stops
        check_h_bounds(robot.name, h_bounds_of(robot))


def linear_line(lin: dict) -> str:
    """One line on the closed loop linearised at its start (:mod:`fjtune.theory.linear`)."""
    states = ", ".join(f"{name} {w:.2f}" for name, w in lin["dominant_states"])
    verdict = (
        "locally stable" if lin["locally_stable"] else "UNSTABLE: the gains do not stabilise the loop at its start"
    )
    return (
        f"linearised at t = 0 (delay-free part, H1, H2 held): spectral abscissa "
        f"{lin['spectral_abscissa']:+.4g} 1/s, {verdict}; rightmost mode in {states}"
    )


def main(cfg: Config, outdir: Path) -> dict:
    validate(cfg)
    rep = certificate(cfg)
    problem = problem_from(cfg)
    rep["linearisation"] = linearise(
        problem.robot, problem.batch(1), controller=problem.controller, settings=problem.settings
    ).member(0)
    write_json(Path(outdir) / "check.json", rep)
    print(certificate_table(rep))
    print(linear_line(rep["linearisation"]))
    print(f"{cfg.name}: check.json -> {outdir}", flush=True)
    return rep
