"""``python -m fjtune simulate``: one closed loop, its measures, trajectory and paper panels.

Writes ``metrics.json`` (the measures, the status and the provenance: the experiment, the
sections the run used, the package's versions), ``trajectory.npz`` and ``trajectory.png``.
With ``montecarlo.draw=I`` the plant is Monte-Carlo draw I (a sweep's ``seed`` column), drawn
from the config's ``seed`` and ``montecarlo`` ranges exactly as the sweep drew it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..config import Config, problem_from
from ..io import save_figure, write_json, write_npz
from ..provenance import versions
from ..report.panels import paper_panels
from ..sim.metrics import METRIC_NAMES
from ..sim.simulate import simulate
from ..sim.status import Status

# What a simulate run reads of the config (the sweep, check and tune sections it does not).
USED_SECTIONS = ("plant", "gains", "uncertainty", "init", "reference", "controller", "sim")
# Members per device: a batch of one is a program of its own whose last bits differ from any
# batched run's, so the member is run twice per device to give a sweep's numbers to the bit.
COPIES_PER_DEVICE = 2


def validate(cfg: Config) -> None:
    """Nothing beyond the schema's checks (:func:`fjtune.config.validate`): simulate reads only
    the sections every verb shares."""


def provenance(cfg: Config) -> dict:
    """The experiment, the config sections the run used (``montecarlo`` only when it replays a
    draw) with the seed, and the versions of the code."""
    used = USED_SECTIONS + (("montecarlo",) if cfg.montecarlo.draw is not None else ())
    return {
        "experiment": cfg.name,
        "parameters": {"name": cfg.name, **{k: dataclasses.asdict(getattr(cfg, k)) for k in used}, "seed": cfg.seed},
        "versions": versions(),
    }


def main(cfg: Config, outdir: Path) -> dict:
    problem = problem_from(cfg)
    res = simulate(
        problem,
        problem.batch(COPIES_PER_DEVICE * jax.device_count()),
        trajectories=True,
        memory_budget_mb=cfg.sim.memory_budget_mb,
    )
    m: dict[str, Any] = {k: float(res.metrics.column(k)[0]) for k in METRIC_NAMES}
    m["status"] = Status(int(res.metrics.status[0])).label
    m["t_final"] = float(res.metrics.t_final[0])
    # the numerics behind the verdict: the step, its margin inside RK4's region (< 1: outside)
    for k in ("saturated_fraction", "peak_state", "dt", "step_margin", "stable_step", "bound_change"):
        m[k] = float(res.metrics.column(k)[0])
    m["verified"] = bool(res.metrics.verified[0])
    m["ambiguous_start"] = bool(res.metrics.ambiguous_start[0])
    m |= provenance(cfg)
    assert res.trajectories is not None and res.t is not None  # trajectories=True
    tr = {k: np.asarray(v[0]) for k, v in res.trajectories.items()}
    n = problem.robot.n
    # A controller without observers (the baseline) reports eta1 = eta2 = 0, as the references do.
    eta = tr["eta"] if tr["eta"].shape[1] else np.zeros(tr["q1"].shape[:1] + (2 * n,))
    write_npz(
        outdir / "trajectory.npz",
        t=res.t,
        q1=tr["q1"],
        q1d=tr["q1d"],
        q2=tr["q2"],
        q2d=tr["q2d"],
        eta1=eta[:, :n],
        eta2=eta[:, n:],
        u=tr["u"],
        e=tr["q1"] - tr["qr"],
        qr=tr["qr"],
    )
    write_json(outdir / "metrics.json", m)
    drawn = "" if cfg.montecarlo.draw is None else f", Monte-Carlo draw {cfg.montecarlo.draw}"
    print(
        f"{cfg.name}{drawn}: status={m['status']} rms_error={m['rms_error']:.6g} "
        f"ultimate_bound={m['ultimate_bound']:.6g} peak_torque={m['peak_torque']:.6g} "
        f"rms_torque={m['rms_torque']:.6g} dt={m['dt']:.3g} step_margin={m['step_margin']:.3g} -> {outdir}",
        flush=True,
    )
    if m["step_margin"] < 1:
        print(
            f"fjtune: warning: step margin {m['step_margin']:.3g} < 1: sim.dt={m['dt']:g} leaves RK4's stability "
            "region, so this verdict may be the integrator's (use sim.dt=auto, or sim.verify=true)",
            flush=True,
        )
    # The figure last: the numbers and the summary line do not wait for matplotlib.
    save_figure(
        paper_panels(res.t, tr, f"{cfg.name}: {problem.controller.name} controller{drawn}"),
        outdir / "trajectory.png",
        dpi=110,
    )
    return m
