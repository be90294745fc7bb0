"""Figures that put Theorem 3.1 beside the measurements. Each function takes arrays and returns a
matplotlib Figure; saving is the caller's.

The theory is drawn only where it says something: mu only where the gains are certified, the
certified range shaded; when nothing in range is certified the legend and title say so, and the
smallest ratio of the chain (certified iff >= 1) shows how far away the certificate is.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from jaxtyping import Bool, Float  # noqa: E402

from .sweep_figures import failure_rate_panel, mark_cells  # noqa: E402

THEORY_COLORS = ("tab:green", "tab:purple", "tab:brown")


def _spans(x: Float[np.ndarray, " X"], mask: Bool[np.ndarray, " X"]) -> list[tuple[float, float]]:
    """Runs of consecutive True as (first x, last x)."""
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if start is not None and (not m or i == len(mask) - 1):
            runs.append((x[start], x[i if m else i - 1]))
            start = None
    return runs


def bound_and_theory(
    band: dict,
    theory: dict[str, dict],
    key: str,
    title: str = "",
    confidence: float = 0.95,
    level: float | None = 0.05,
    *,
    abscissa: np.ndarray | None = None,
):
    """Measured ultimate bound against one axis beside the theorem's mu, on log axes.

    ``band``: :func:`fjtune.study.tables.bands` (x, median, p5, p95, max, failures, unresolved,
    count, failure_lo, failure_hi); ``theory``: per delta mode, ``certified``, ``min_ratio`` and
    ``mu`` at ``band["x"]``. Top: the p5-p95 band, median and max over the bounded samples, a
    cross at the top edge (with failed/total) wherever samples diverge, mu where certified and
    the certified range shaded. Middle: each mode's smallest ratio against the threshold 1.
    Bottom: the failure rate with its Clopper-Pearson interval at ``confidence``, unresolved
    samples in a marker of their own (:func:`fjtune.report.sweep_figures.failure_rate_panel`).
    ``abscissa``: the closed loop's spectral abscissa at each ``x`` for the middle panel instead
    (a robot on which the theorem cannot be evaluated, ``theory`` empty).
    """
    x = band["x"]
    fig, (ax, axr, axf) = plt.subplots(3, 1, figsize=(6.5, 7.5), sharex=True, height_ratios=(3, 2, 1.3))
    ax.fill_between(x, band["p5"], band["p95"], alpha=0.25, label="measured p5-p95")
    ax.plot(x, band["median"], "o-", lw=1.5, label="measured median")
    ax.plot(x, band["max"], "v", ms=5, label="measured max")
    failed = band["failures"] > 0
    if failed.any():
        # axis-relative height: diverged samples have no finite bound to plot
        ax.plot(
            x[failed],
            np.full(failed.sum(), 0.96),
            "x",
            color="tab:red",
            ms=8,
            mew=2,
            transform=ax.get_xaxis_transform(),
            label="verified failures (failed/total)",
        )
        for xi, f, n in zip(x[failed], band["failures"][failed], band["count"][failed]):
            ax.annotate(
                f"{f}/{n}",
                (xi, 0.96),
                xycoords=ax.get_xaxis_transform(),
                xytext=(0, -12),
                textcoords="offset points",
                fontsize=7,
                ha="center",
                color="tab:red",
            )
    unresolved = np.asarray(band.get("unresolved", np.zeros_like(band["failures"]))) > 0
    if unresolved.any():  # the verdict changed with the step: not a failure of the controller
        ax.plot(
            x[unresolved],
            np.full(unresolved.sum(), 0.88),
            "$?$",
            color="tab:orange",
            ms=9,
            transform=ax.get_xaxis_transform(),
            label="unresolved by refinement (n/total)",
        )
        for xi, u, n in zip(x[unresolved], np.asarray(band["unresolved"])[unresolved], band["count"][unresolved]):
            ax.annotate(
                f"{u}/{n}",
                (xi, 0.88),
                xycoords=ax.get_xaxis_transform(),
                xytext=(0, -12),
                textcoords="offset points",
                fontsize=7,
                ha="center",
                color="tab:orange",
            )
    none_certified = []
    for (mode, th), color in zip(theory.items(), THEORY_COLORS):
        cert = np.asarray(th["certified"], bool)
        if cert.any():
            ax.plot(x[cert], th["mu"][cert], "s--", color=color, lw=1.5, label=f"theory mu ({mode} deltas)")
            for lo, hi in _spans(x, cert):
                ax.axvspan(lo, hi, color=color, alpha=0.12)
        else:
            none_certified.append(mode)
        axr.plot(x, th["min_ratio"], "s-", color=color, ms=4, label=f"{mode} deltas")
    if none_certified:
        # an empty line, so the legend says it
        ax.plot([], [], " ", label=f"nothing certified in range ({', '.join(none_certified)} deltas)")
    ax.set_yscale("log")
    ax.set_ylabel("ultimate bound |e| [rad]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower left")
    if abscissa is not None:
        axr.plot(x, abscissa, "o-", color="tab:purple", ms=4, label="linearised at t = 0")
        axr.axhline(0.0, color="k", lw=1, ls=":", label="locally stable below 0")
        axr.set_yscale("symlog", linthresh=1.0)
        axr.set_ylabel("spectral abscissa [1/s]")
    else:
        axr.axhline(1.0, color="k", lw=1, ls=":", label="certified iff >= 1")
        axr.set_yscale("log")
        axr.set_ylabel("theorem's smallest ratio")
    axr.grid(alpha=0.3, which="both")
    axr.legend(fontsize=7)
    failure_rate_panel(axf, band, confidence, level)
    axf.set_xscale("log")
    axf.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axf.set_xlabel(key)
    note = "\n(Theorem 3.1 not evaluable: no A6 functions)" if not theory else "\n(no certified gains in range)"
    fig.suptitle(title + ("" if theory and not none_certified else note), fontsize=10)
    fig.tight_layout()
    return fig


def _edges(v: Float[np.ndarray, " X"]) -> np.ndarray:
    """Cell edges of a log-spaced axis (geometric midpoints, ends mirrored)."""
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] / 1.5, v[0] * 1.5])
    mid = np.sqrt(v[1:] * v[:-1])
    return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])


def bounded_fraction_map(
    x: Float[np.ndarray, " X"],
    y: Float[np.ndarray, " Y"],
    ok_fraction: Float[np.ndarray, "Y X"],
    certified: Bool[np.ndarray, "Y X"],
    xkey: str,
    ykey: str,
    title: str = "",
    mark: tuple[float, float] | None = None,
    *,
    failure_lo: Float[np.ndarray, "Y X"] | None = None,
    failure_hi: Float[np.ndarray, "Y X"] | None = None,
    unresolved: Float[np.ndarray, "Y X"] | None = None,
    level: float = 0.05,
    confidence: float = 0.95,
):
    """Fraction of samples that stay bounded over two log axes, the certified region outlined
    (or a note when it is empty in range); ``mark``: a point to star (the paper's gains). With
    the failure probability's Clopper-Pearson interval (``failure_lo``, ``failure_hi`` at
    ``confidence``) each cell also shows the interval on its bounded fraction, and the cells
    where "all bounded" is not significant at ``level`` are outlined; cells with unresolved
    samples get a marker of their own (:func:`fjtune.report.sweep_figures.mark_cells`)."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    mesh = ax.pcolormesh(_edges(x), _edges(y), ok_fraction, vmin=0, vmax=1, cmap="RdYlGn")
    fig.colorbar(mesh, ax=ax, label="fraction of samples bounded (status ok)")
    for (j, i), f in np.ndenumerate(ok_fraction):
        text = f"{f:.2f}"
        if failure_lo is not None and failure_hi is not None:
            text += f"\n[{1 - failure_hi[j, i]:.2f}, {1 - failure_lo[j, i]:.2f}]"
        ax.text(x[i], y[j], text, ha="center", va="center", fontsize=6 if failure_lo is not None else 7)
    notes = mark_cells(ax, failure_hi, unresolved, level, edges=(_edges(x), _edges(y)))
    cert = np.asarray(certified, bool)
    if cert.all():
        note = "every point certified"
    elif cert.any():
        ax.contour(x, y, cert.astype(float), levels=[0.5], colors="k", linewidths=2)
        ax.plot([], [], "k-", lw=2, label="certified region boundary")
        note = f"{int(cert.sum())}/{cert.size} points certified"
    else:
        note = "no certified gains in range"
    if mark is not None:
        ax.plot(*mark, "*", color="tab:blue", ms=14, mec="k", label="paper's gains")
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # no crowded minor labels
    ax.set_xlabel(xkey)
    ax.set_ylabel(ykey)
    if ax.get_legend_handles_labels()[0]:  # below the map: no cell hidden
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    if failure_lo is not None:
        note += f"; [ ]: {100 * confidence:g} % interval"
    note = "; ".join([note, *notes])
    ax.set_title(f"{title}\n({note})", fontsize=9)
    fig.tight_layout()
    return fig


def mu_beside_measured(band: dict, theory: dict, mode: str, design: dict, title: str = ""):
    """Theorem 3.1's ultimate bound mu and the measured ultimate bound on one log axis along a
    ray of certified gains (``band["x"]``: the factor on the certified design ``design``).

    Measured: the p5-p95 band, median and max over the bounded samples; physical failures and
    unresolved samples marked separately. mu where certified, with how many orders of magnitude
    it lies above the measured max written beside each point.
    """
    x = band["x"]
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    ax.fill_between(x, band["p5"], band["p95"], alpha=0.25, label="measured p5-p95")
    ax.plot(x, band["median"], "o-", lw=1.5, label="measured median")
    ax.plot(x, band["max"], "v", ms=5, label="measured max")
    cert = np.asarray(theory["certified"], bool)
    mu = np.asarray(theory["mu"], float)
    if cert.any():
        ax.plot(x[cert], mu[cert], "s--", color="tab:green", lw=1.5, label=f"Theorem 3.1 mu ({mode})")
        for xi, m, top in zip(x[cert], mu[cert], np.asarray(band["max"])[cert]):
            if np.isfinite(top) and top > 0:
                ax.annotate(
                    f"x10^{np.log10(m / top):.1f}",
                    (xi, m),
                    xytext=(4, 4),
                    textcoords="offset points",
                    fontsize=7,
                    color="tab:green",
                )
    else:
        ax.plot([], [], " ", label="the scaled design is not certified here")
    for key, marker, color, label in (
        ("failures", "x", "tab:red", "samples failed (failed/total)"),
        ("unresolved", "$?$", "tab:orange", "unresolved by refinement"),
    ):
        hit = np.asarray(band[key]) > 0
        if hit.any():
            ax.plot(
                x[hit],
                np.full(hit.sum(), 0.96 if key == "failures" else 0.9),
                marker,
                color=color,
                ms=8,
                transform=ax.get_xaxis_transform(),
                label=label,
            )
            for xi, f, n in zip(x[hit], np.asarray(band[key])[hit], band["count"][hit]):
                ax.annotate(
                    f"{f}/{n}",
                    (xi, 0.96 if key == "failures" else 0.9),
                    xycoords=ax.get_xaxis_transform(),
                    xytext=(0, -12),
                    textcoords="offset points",
                    fontsize=7,
                    ha="center",
                    color=color,
                )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xticks(x, [f"{v:g}" for v in x])  # the few factors simulated, each labelled
    ax.set_xlabel("factor on the smallest certified gains")
    ax.set_ylabel("ultimate bound |e| [rad]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="center right")
    k = " ".join(f"{g}={v:.3g}" for g, v in design.items())
    ax.set_title(f"{title}\ncertified design ({mode}): {k}", fontsize=8)
    fig.tight_layout()
    return fig
