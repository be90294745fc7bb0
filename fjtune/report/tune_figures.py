"""Figures of a tuning run: the descent's cost, and the closed loops before and after."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def cost_history(costs: np.ndarray, best_step: int, title: str = ""):
    """Training cost against iteration (log scale), the best iterate marked."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    k = np.arange(len(costs))
    ax.semilogy(k, costs, "o-", ms=3, lw=1)
    ax.semilogy([best_step], [costs[best_step]], "r*", ms=10, label=f"best: {costs[best_step]:.4g} (step {best_step})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("training cost")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def closed_loops(t: np.ndarray, runs: dict, title: str = "", settle: float | None = None):
    """|q1 - qr| (log scale) and the torques u against time, one colour per gain set; the
    settle window (where the RMS error is measured) shaded."""
    fig, (ax_e, ax_u) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    top = 0.0
    for (label, tr), color in zip(runs.items(), ("C0", "C3", "C2", "C1")):
        err = np.linalg.norm(tr["q1"] - tr["qr"], axis=-1)
        top = max(top, float(np.max(err)))
        ax_e.semilogy(t, err, color=color, lw=1, label=label)
        n = tr["u"].shape[-1]
        for j in range(n):
            ax_u.plot(t, tr["u"][:, j], color=color, lw=1, ls=("-", "--", ":")[j % 3],
                      label=f"{label} u{j + 1}" if n > 1 else label)
    ax_e.set_ylim(bottom=1e-4 * top)  # the error starts at 0 when q1(0) = qr(0)
    ax_e.set_ylabel("tracking error |q1 - qr| [rad]")
    if settle is not None:
        for ax in (ax_e, ax_u):
            ax.axvspan(settle, t[-1], color="0.9", zorder=0)
    ax_u.set_ylabel("torque u [Nm]")
    ax_u.set_xlabel("t [s]")
    for ax in (ax_e, ax_u):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
