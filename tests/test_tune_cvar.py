"""``tune.cvar_alpha > 0`` end to end: the command line tunes the CVaR of the training members'
costs, not their mean.

The check is independent of the tuner: the training draws are loaded one by one as
``montecarlo.draw=J`` problems, simulated forward at the step tune.json says the training used,
and their CVaR (the mean of the worst half) computed here by hand. Same short configuration
as test_tune.py (two_link, 1 s, 4 training draws), so the compiled programs are shared.
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np

import fjtune
from fjtune.cli import main
from fjtune.sim.params import StepControl, stack

SHORT = ["sim.t_end=1", "sim.progress=false"]
TRAIN, ALPHA, WEIGHT = 4, 0.5, 0.5  # CVaR_0.5 of 4 members: the mean of the 2 costliest


def test_cli_tunes_the_cvar_of_the_training_costs(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the CLI hands its own argv to Hydra
    out = tmp_path / "run"
    main(
        [
            "tune",
            "+experiment=two_link",
            *SHORT,
            "tune.steps=1",
            f"tune.train_seeds={TRAIN}",
            "tune.heldout_seeds=4",
            f"tune.cvar_alpha={ALPHA}",
            f"tune.torque_weight={WEIGHT}",
            f"hydra.run.dir={out}",
        ]
    )
    data = json.loads((out / "tune.json").read_text())
    tr = data["training"]
    assert tr["objective"]["cvar_alpha"] == ALPHA and len(tr["cost"]) == 1

    # The initial members' costs, from a direct forward run of each training draw.
    draws = [fjtune.load("two_link", *SHORT, f"montecarlo.draw={j}") for j in range(TRAIN)]
    p0 = draws[0]
    settings = dataclasses.replace(p0.settings, dt=tr["step"][0])
    m = fjtune.simulate(
        p0.robot,
        stack([d.params for d in draws]),
        controller=p0.controller,
        settings=settings,
        step=StepControl(auto=False),
    ).metrics
    ok = m.ok
    assert ok.all()
    e, u = m.rms_error, m.rms_torque
    costs = e / e.mean() + WEIGHT * u / u.mean()  # tune.normalize: each term over its mean at the start
    worst_half = np.sort(costs)[::-1][: int((1 - ALPHA) * TRAIN)].mean()
    assert abs(tr["initial_cost"] - worst_half) <= 1e-9 * worst_half, (tr["initial_cost"], worst_half, costs)
    assert worst_half > costs.mean() + 1e-3  # the mean (1 + WEIGHT) would not pass
    np.testing.assert_allclose(
        [tr["objective"]["error_scale"], tr["objective"]["torque_scale"]], [e.mean(), u.mean()], rtol=1e-9
    )
