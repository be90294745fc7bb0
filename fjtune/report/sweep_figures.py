"""Figures of a sweep. Each function takes arrays and returns a matplotlib Figure; saving is
the caller's. Failed samples are drawn as counts, never folded into the statistics."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from jaxtyping import Float  # noqa: E402


def bound_against_axis(band: dict, key: str, log_x: bool, title: str = ""):
    """Ultimate bound against one axis: median line, p5-p95 band, max markers (log y); below,
    the failure rate at each value."""
    x = band["x"]
    fig, (ax, axf) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True, height_ratios=(3, 1))
    ax.fill_between(x, band["p5"], band["p95"], alpha=0.25, label="p5-p95")
    ax.plot(x, band["median"], "o-", lw=1.5, label="median")
    ax.plot(x, band["max"], "v", ms=5, label="max")
    ax.set_yscale("log")
    ax.set_ylabel("ultimate bound |e| (ok samples)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    rate = band["failures"] / np.maximum(band["count"], 1)
    axf.plot(x, rate, "s-", color="tab:red", ms=4, label="verified failures")
    for xi, r, f, n in zip(x, rate, band["failures"], band["count"]):
        if f:
            axf.annotate(f"{f}/{n}", (xi, r), xytext=(0, 3), textcoords="offset points", fontsize=7, ha="center")
    if "unresolved" in band and np.any(band["unresolved"]):  # step-dependent verdicts, apart
        axf.plot(x, band["unresolved"] / np.maximum(band["count"], 1), "$?$", color="tab:orange", ms=8,
                 label="unresolved")
        axf.legend(fontsize=7)
    axf.set_ylim(0, 1.15)
    axf.set_ylabel("fraction")
    axf.set_xlabel(key)
    if log_x:
        axf.set_xscale("log")
        axf.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # no crowded minor labels
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def bound_heatmap(x: Float[np.ndarray, " X"], y: Float[np.ndarray, " Y"], median: Float[np.ndarray, "Y X"],
                  failure_rate: Float[np.ndarray, "Y X"], xkey: str, ykey: str, title: str = ""):
    """Median ultimate bound over a two-axis grid (log colour scale), written in each cell with
    the failure rate where there are failures; cells where every sample failed are hatched."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    finite = median[np.isfinite(median)]
    norm = matplotlib.colors.LogNorm(finite.min(), finite.max()) if finite.size and finite.min() > 0 else None
    im = ax.imshow(median, origin="lower", aspect="auto", norm=norm, cmap="viridis")
    fig.colorbar(im, ax=ax, label="median ultimate bound (ok samples)")
    for (j, i), r in np.ndenumerate(failure_rate):
        if r >= 1:
            ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False, hatch="xx", color="tab:red"))
        label = "" if r >= 1 else f"{median[j, i]:.3g}"
        if r > 0:
            label += f"\n{100 * r:.0f}% failed"
        ax.text(i, j, label.strip(), ha="center", va="center", fontsize=7, color="w" if r == 0 else "tab:red")
    ax.set_xticks(range(len(x)), [f"{v:.3g}" for v in x], fontsize=7)
    ax.set_yticks(range(len(y)), [f"{v:.3g}" for v in y], fontsize=7)
    ax.set_xlabel(xkey)
    ax.set_ylabel(ykey)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def measure_histograms(measures: dict[str, np.ndarray], ok: np.ndarray, title: str = ""):
    """Histograms (log-spaced bins) of each measure over the ok samples; the failures counted in
    each panel's title."""
    fig, axes = plt.subplots(1, len(measures), figsize=(4 * len(measures), 3.6), squeeze=False)
    n_failed = int((~ok).sum())
    for ax, (name, v) in zip(axes[0], measures.items()):
        v = v[ok]
        v = v[v > 0]
        if v.size:
            lo, hi = v.min(), v.max()
            bins = np.geomspace(lo, hi if hi > lo else lo * 1.01, 40)
            ax.hist(v, bins=bins, color="tab:blue", alpha=0.8)
            ax.set_xscale("log")
        ax.set_xlabel(name)
        ax.set_ylabel("samples")
        ax.set_title(f"{v.size} ok, {n_failed} failed", fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig

