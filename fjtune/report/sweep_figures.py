"""Figures of a sweep. Each function takes arrays and returns a matplotlib Figure; saving is
the caller's. Failed samples are drawn as counts, never folded into the statistics."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from jaxtyping import Float  # noqa: E402

from ..sim.status import Status  # noqa: E402

UNRESOLVED_STYLE = dict(marker="D", color="tab:orange", ls="none", ms=5)  # never a failure's marker
NOT_SIGNIFICANT_COLOR = "tab:purple"


def failure_rate_panel(ax, band: dict, confidence: float, level: float | None) -> None:
    """The failure rate at each value with its Clopper-Pearson interval as error bars, the
    level "all bounded" is tested against, and the unresolved samples' rate in a marker of
    their own. ``band``: :func:`fjtune.study.tables.bands`."""
    x, count = band["x"], np.maximum(band["count"], 1)
    resolved = np.maximum(band["count"] - band["unresolved"], 1)
    rate = band["failures"] / resolved
    lo, hi = band["failure_lo"], band["failure_hi"]
    ax.errorbar(
        x,
        rate,
        yerr=[np.maximum(rate - lo, 0), np.maximum(hi - rate, 0)],
        fmt="s-",
        color="tab:red",
        ms=4,
        capsize=3,
        lw=1,
        label=f"failure rate, {100 * confidence:g} % interval",
    )
    for xi, r, f, n in zip(x, rate, band["failures"], band["count"]):
        if f:
            ax.annotate(f"{f}/{n}", (xi, r), xytext=(0, 3), textcoords="offset points", fontsize=7, ha="center")
    unres = band["unresolved"] > 0
    if unres.any():
        ax.plot(x[unres], (band["unresolved"] / count)[unres], label="unresolved (numerics)", **UNRESOLVED_STYLE)
    if level is not None:
        ax.axhline(level, color=NOT_SIGNIFICANT_COLOR, lw=0.8, ls=":", label=f"level {level:g}")
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("failure rate")
    ax.legend(fontsize=6, loc="upper left")


def bound_against_axis(
    band: dict, key: str, log_x: bool, title: str = "", confidence: float = 0.95, level: float | None = 0.05
):
    """Ultimate bound against one axis: median line, p5-p95 band, max markers (log y); below,
    the failure rate at each value with its Clopper-Pearson interval (:func:`failure_rate_panel`)."""
    x = band["x"]
    fig, (ax, axf) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True, height_ratios=(3, 1))
    ax.fill_between(x, band["p5"], band["p95"], alpha=0.25, label="p5-p95")
    ax.plot(x, band["median"], "o-", lw=1.5, label="median")
    ax.plot(x, band["max"], "v", ms=5, label="max")
    ax.set_yscale("log")
    ax.set_ylabel("ultimate bound |e| (ok samples)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    failure_rate_panel(axf, band, confidence, level)
    axf.set_xlabel(key)
    if log_x:
        axf.set_xscale("log")
        axf.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # no crowded minor labels
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def mark_cells(
    ax,
    failure_hi: Float[np.ndarray, "Y X"] | None,
    unresolved: Float[np.ndarray, "Y X"] | None,
    level: float,
    edges=None,
) -> list[str]:
    """Outline (dashed) the cells where "all bounded" is not yet significant (the failure
    probability's Clopper-Pearson upper end above ``level``) and put a diamond in the cells with
    unresolved samples (in the cell's lower left corner, clear of its text); returns the notes for
    the title. ``edges``: (x edges, y edges) of the cells (default: unit cells around the indices)."""
    notes = []
    shape = np.shape(failure_hi if failure_hi is not None else unresolved)  # type: ignore[arg-type]  # one is given
    xe, ye = edges if edges is not None else (np.arange(shape[1] + 1) - 0.5, np.arange(shape[0] + 1) - 0.5)
    if failure_hi is not None:
        weak = np.asarray(failure_hi, float) > level
        xe, ye = np.asarray(xe, float), np.asarray(ye, float)
        for j, i in zip(*np.nonzero(weak)):  # inset a little: neighbours' outlines stay apart
            (x0, x1), (y0, y1) = (_inset(xe[i], xe[i + 1]), _inset(ye[j], ye[j + 1]))
            ax.add_patch(
                plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=1.5, ec=NOT_SIGNIFICANT_COLOR)
            )
        if weak.any():
            ax.plot(
                [],
                [],
                ls="--",
                color=NOT_SIGNIFICANT_COLOR,
                label=f"failure upper end > {level:g}: all bounded not significant",
            )
            notes.append(f"{int(weak.sum())} of {weak.size} cells not significant at {level:g}")
    if unresolved is not None and np.any(np.asarray(unresolved) > 0):
        j, i = np.nonzero(np.asarray(unresolved) > 0)
        xe, ye = np.asarray(xe, float), np.asarray(ye, float)
        corner = lambda e, k: e[k] + 0.15 * (e[k + 1] - e[k])
        ax.plot(corner(xe, i), corner(ye, j), label="has unresolved samples", **UNRESOLVED_STYLE)
    return notes


def _inset(a: float, b: float, frac: float = 0.03) -> tuple[float, float]:
    return a + frac * (b - a), b - frac * (b - a)


def bound_heatmap(
    x: Float[np.ndarray, " X"],
    y: Float[np.ndarray, " Y"],
    median: Float[np.ndarray, "Y X"],
    failure_rate: Float[np.ndarray, "Y X"],
    xkey: str,
    ykey: str,
    title: str = "",
    *,
    failure_lo: Float[np.ndarray, "Y X"] | None = None,
    failure_hi: Float[np.ndarray, "Y X"] | None = None,
    unresolved: Float[np.ndarray, "Y X"] | None = None,
    level: float = 0.05,
    confidence: float = 0.95,
):
    """Median ultimate bound over a two-axis grid (log colour scale), written in each cell with
    the failure rate and its Clopper-Pearson interval where there are failures; cells where
    every sample failed are hatched, cells where "all bounded" is not significant at ``level``
    outlined, cells with unresolved samples marked apart (:func:`mark_cells`)."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    finite = median[np.isfinite(median)]
    norm = matplotlib.colors.LogNorm(finite.min(), finite.max()) if finite.size and finite.min() > 0 else None
    im = ax.imshow(median, origin="lower", aspect="auto", norm=norm, cmap="viridis")
    fig.colorbar(im, ax=ax, label="median ultimate bound (ok samples)")
    for (j, i), r in np.ndenumerate(failure_rate):
        if r >= 1:
            ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, fill=False, hatch="xx", color="tab:red"))
        label = "" if r >= 1 else f"{median[j, i]:.3g}" if np.isfinite(median[j, i]) else "no ok sample"
        if r > 0:
            label += f"\n{100 * r:.0f}% failed"
            if failure_lo is not None and failure_hi is not None:
                label += f"\n[{100 * failure_lo[j, i]:.0f}, {100 * failure_hi[j, i]:.0f}]%"
        ax.text(i, j, label.strip(), ha="center", va="center", fontsize=6, color="w" if r == 0 else "tab:red")
    notes = mark_cells(ax, failure_hi, unresolved, level)
    ax.set_xticks(range(len(x)), [f"{v:.3g}" for v in x], fontsize=7)
    ax.set_yticks(range(len(y)), [f"{v:.3g}" for v in y], fontsize=7)
    ax.set_xlabel(xkey)
    ax.set_ylabel(ykey)
    if ax.get_legend_handles_labels()[0]:  # below the map: no cell hidden
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    ax.set_title(title + (f"\n({100 * confidence:g} % intervals; {'; '.join(notes)})" if notes else ""), fontsize=9)
    fig.tight_layout()
    return fig


HISTOGRAM_MEASURES = ("ultimate_bound", "rms_error", "peak_torque")  # what a study's histograms show


def sample_histograms(results: dict[str, np.ndarray], title: str = ""):
    """:func:`measure_histograms` of a study's samples (a sweep's results by column): the
    :data:`HISTOGRAM_MEASURES` over the samples that are ok."""
    return measure_histograms({m: results[m] for m in HISTOGRAM_MEASURES}, Status.is_ok(results["status"]), title)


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
