"""``python -m fjtune simulate``: one closed loop, its measures, trajectory and figure."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..config import Config, build
from ..io import save_figure, write_json, write_npz
from ..report.figures import paper_panels
from .metrics import METRIC_NAMES, STATUS_NAMES
from .problem import broadcast
from .simulate import simulate


def run(cfg: Config, outdir: Path) -> dict:
    robot, controller, params, settings = build(cfg)
    res = simulate(robot, broadcast(params, 1), controller=controller, settings=settings,
                   trajectories=True, dtype=_dtype(cfg))
    m = {k: float(res.metrics[k][0]) for k in METRIC_NAMES}
    m["status"] = STATUS_NAMES[int(res.metrics["status"][0])]
    m["t_final"] = float(res.metrics["t_final"][0])
    m["parameters"] = dataclasses.asdict(cfg)
    tr = {k: np.asarray(v[0]) for k, v in res.trajectories.items()}
    n = robot.n
    # A controller without observers (the baseline) reports eta1 = eta2 = 0, as the references do.
    eta = tr["eta"] if tr["eta"].shape[1] else np.zeros(tr["q1"].shape[:1] + (2 * n,))
    write_npz(outdir / "trajectory.npz", t=res.t, q1=tr["q1"], q1d=tr["q1d"], q2=tr["q2"],
              q2d=tr["q2d"], eta1=eta[:, :n], eta2=eta[:, n:], u=tr["u"], e=tr["q1"] - tr["qr"],
              qr=tr["qr"])
    write_json(outdir / "metrics.json", m)
    save_figure(paper_panels(res.t, tr, f"{cfg.name}: {controller} controller"), outdir / "trajectory.png", dpi=110)
    print(f"{cfg.name}: status={m['status']} rms_error={m['rms_error']:.6g} "
          f"ultimate_bound={m['ultimate_bound']:.6g} peak_torque={m['peak_torque']:.6g} "
          f"rms_torque={m['rms_torque']:.6g} -> {outdir}")
    return m


def _dtype(cfg: Config):
    import jax.numpy as jnp

    return jnp.float32 if cfg.sim.precision == "float32" else jnp.float64
