"""Robustness margins along a common gain scale beside the measured ultimate bound."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MARGIN_COLORS = {"delays": "tab:blue", "stiffness": "tab:orange"}


def margins_vs_scale(margins: dict[str, list[dict]], band: dict, title: str = ""):
    """Top: each direction's margin interval against ``gains.scale`` (filled: the largest factor
    decided "passes", open: the first decided "fails", a line between; an arrow where no factor
    failed up to the search's end; a cross at 1 where the design fails at the modelled
    uncertainty). Bottom: the measured ultimate bound (median, p5-p95) of ``band``
    (:func:`fjtune.study.tables.bands` along the scale) over the same range."""
    fig, (top, bot) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True)
    scales = sorted({m["scale"] for ms in margins.values() for m in ms})
    shift = {d: 1.0 + 0.04 * (i - (len(margins) - 1) / 2) for i, d in enumerate(margins)}  # side by side
    top_y = 2.0
    for d, ms in margins.items():
        color = MARGIN_COLORS.get(d, None)
        for m in ms:
            x = m["scale"] * shift[d]
            if m.get("below_start"):
                top.plot(x, 1.0, "x", color=color, ms=8)
                continue
            if m.get("passes") is None:
                continue
            top.plot(x, m["passes"], "o", color=color)
            top_y = max(top_y, 2.0 * (m["fails"] or m["passes"]))
            if m.get("fails") is not None:
                top.plot([x, x], [m["passes"], m["fails"]], "-", color=color, lw=1)
                top.plot(x, m["fails"], "o", mfc="none", color=color)
            else:
                top.annotate(
                    "", (x, m["passes"] * 1.5), (x, m["passes"]), arrowprops={"arrowstyle": "->", "color": color}
                )
        top.plot([], [], "o-", color=color, label=f"{d} margin (passes, fails)")
    top.axhline(1.0, color="k", lw=0.8, ls=":")
    top.set_xscale("log")
    top.set_yscale("log")
    top.set_ylim(top=top_y)
    top.set_ylabel("factor on the modelled quantity")
    top.legend(fontsize=7, loc="upper left")
    lo, hi = (min(scales) / 1.3, max(scales) * 1.3) if scales else (0.0, np.inf)
    here = (band["x"] >= lo) & (band["x"] <= hi) & (np.asarray(band["median"], float) > 0)
    if here.any():  # a sweep without these factors (or without a bounded draw) leaves the panel empty
        x = band["x"][here]
        bot.fill_between(x, band["p5"][here], band["p95"][here], color="0.85", label="p5-p95")
        bot.plot(x, band["median"][here], "k.-", label="median")
        bot.set_yscale("log")
        bot.legend(fontsize=7)
    if scales:
        bot.set_xlim(lo, hi)
    bot.set_xlabel("gains.scale (all six gains times it)")
    bot.set_ylabel("ultimate bound (rad)")
    top.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
