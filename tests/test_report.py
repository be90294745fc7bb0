"""The report: theory columns against certify (a regression pin), the theory figures' artists, the CLI without an
experiment, and a tiny report whose README links only images that exist.

The theory runs at check.time_grid=256 and the simulations over 0.2 s in chunks of 8 (the
sweep tests' program shape), so compiled programs come from the persistent cache.
"""

from __future__ import annotations

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.contour import ContourSet

import fjtune
from fjtune.config import jobs
from fjtune.report import curated as report
from fjtune.report import theory_figures
from fjtune.sim.params import GAIN_NAMES
from fjtune.study.confidence import clopper_pearson
from fjtune.study.theory_columns import theory_columns, with_theory
from fjtune.theory import CONSTANT_NAMES, bounds_from_config, certify

FAST_THEORY = "check.time_grid=256"


@pytest.fixture(scope="module")
def cfg():
    return fjtune.config.load_config("single_link", FAST_THEORY)


def test_regression_pin_theory_columns_match_certify(cfg):
    """theory_columns against certify, which it wraps (a pin); the independent part: k4 < 2 k3
    breaks F12's closed-form necessary condition, so that member cannot be certified."""
    paper = np.array([getattr(cfg.gains, g) for g in GAIN_NAMES])
    broken = paper.copy()
    broken[GAIN_NAMES.index("k4")] = 1.0  # k4 > 2 k3 is necessary: this breaks it
    gains = np.stack([paper, 10 * paper, broken])
    got = theory_columns(cfg, gains)
    constants = jnp.asarray([getattr(cfg.check.constants, n) for n in CONSTANT_NAMES])
    want = certify(bounds_from_config(cfg), jnp.asarray(gains), constants, delta_mode=cfg.check.delta_mode)
    assert set(got) == {"certified", "min_ratio", "mu"}
    for k in got:
        assert got[k].shape == (3,)
        np.testing.assert_array_equal(got[k], np.asarray(want[k]))
    assert not got["certified"][2] and np.isnan(got["mu"][2]) and got["min_ratio"][2] < 1
    assert np.all(np.isnan(got["mu"][~got["certified"]]))
    rows = with_theory(cfg, gains, [{"point": p} for p in range(3)])
    assert [r["certified"] for r in rows] == got["certified"].tolist()


def _band(x, failures, unresolved=None):
    """A band as fjtune.study.tables.bands makes it, from its counts (8 samples per value)."""
    med = 1e-2 * x**-1.0
    failures = np.asarray(failures)
    unresolved = np.zeros(len(x), int) if unresolved is None else np.asarray(unresolved)
    lo, hi = clopper_pearson(failures, 8 - unresolved, 0.95)
    return {
        "x": x,
        "median": med,
        "p5": med / 2,
        "p95": med * 2,
        "max": med * 3,
        "failures": failures,
        "unresolved": unresolved,
        "count": np.full(len(x), 8),
        "failure_lo": lo,
        "failure_hi": hi,
    }


def test_bound_and_theory_artists():
    x = np.geomspace(0.5, 8, 5)
    theory = {
        "tight": {
            "certified": np.array([0, 0, 1, 1, 0], bool),
            "min_ratio": np.array([0.1, 0.5, 1.2, 2, 0.9]),
            "mu": np.array([np.nan, np.nan, 1e3, 1e2, np.nan]),
        },
        "printed": {"certified": np.zeros(5, bool), "min_ratio": np.full(5, 1e-3), "mu": np.full(5, np.nan)},
    }
    fig = theory_figures.bound_and_theory(_band(x, [0, 0, 0, 2, 8]), theory, "gains.scale")
    ax, axr, axf = fig.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "theory mu (tight deltas)" in labels
    assert "nothing certified in range (printed deltas)" in labels
    assert "verified failures (failed/total)" in labels
    # median, max, divergence marks, mu (tight), the empty legend entry
    assert len(ax.get_lines()) == 5
    assert len(ax.patches) == 1  # one certified span (x[2]..x[3])
    assert len(axr.get_lines()) == 3  # two modes' ratios and the threshold
    assert ax.get_yscale() == axr.get_xscale() == "log"
    assert "no certified" in fig._suptitle.get_text()


def test_bound_and_theory_nothing_certified_says_so():
    x = np.geomspace(1, 4, 3)
    none = {"certified": np.zeros(3, bool), "min_ratio": np.full(3, 0.01), "mu": np.full(3, np.nan)}
    fig = theory_figures.bound_and_theory(_band(x, [0, 0, 0]), {"tight": none}, "gains.k2", "t")
    ax = fig.axes[0]
    assert not ax.patches
    assert len(ax.get_lines()) == 3  # median, max, the note
    assert "no certified gains in range" in fig._suptitle.get_text()


def test_bounded_fraction_map():
    x, y = np.geomspace(10, 100, 4), np.geomspace(1, 10, 3)
    ok = np.linspace(0, 1, 12).reshape(3, 4)
    cert = np.zeros((3, 4), bool)
    cert[1:, 2:] = True
    fig = theory_figures.bounded_fraction_map(x, y, ok, cert, "gains.k4", "gains.k2", "m", mark=(40, 3))
    ax = fig.axes[0]
    assert len(ax.texts) == 12  # every cell's fraction
    assert any(type(c).__name__ == "QuadMesh" for c in ax.collections)
    assert any(isinstance(c, ContourSet) for c in ax.collections)  # the certified region's outline
    assert "4/12 points certified" in ax.get_title()
    fig = theory_figures.bounded_fraction_map(x, y, ok, np.zeros((3, 4), bool), "gains.k4", "gains.k2")
    assert "no certified gains in range" in fig.axes[0].get_title()


def test_report_composes_without_experiment():
    (job,) = jobs([], verb="report", experiment_required=False)
    c, out = job.config, job.outdir
    assert c.name == "report" and "report" in str(out)


def test_results_dir_env(monkeypatch, tmp_path):
    monkeypatch.setenv("FJTUNE_RESULTS_DIR", str(tmp_path))
    assert report.results_dir() == tmp_path
    monkeypatch.delenv("FJTUNE_RESULTS_DIR")
    assert report.results_dir() == report.RESULTS_DIR


def test_a_shipped_robots_section_states_its_failure_interval_and_its_linearisation(tmp_path):
    """The report's section of a robot beyond the paper's (the Quanser bench), tiny: its figures
    exist, the histogram's failure interval is the Clopper-Pearson one of its counts (scipy's beta
    quantiles here), and the spectral abscissa stated for its gains is that of the factor 1 of the
    gain scale (two linearisations in one batch) and negative, as its experiment records."""
    from scipy import stats

    sizes = report.Sizes(robot_scale=(0.5, 2.0, 3), robot_scale_seeds=2, robot_seeds=8, chunk=8)
    facts = report.build_report(
        tmp_path,
        sizes,
        cases=("single_link",),
        examples=(),
        robots=("quanser_flexible_joint",),
        overrides=("sim.t_end=0.5", FAST_THEORY),
    )
    r = facts["robots"]["quanser_flexible_joint"]
    mc, sc, lin = r["montecarlo"], r["scale"], r["linearisation"]
    assert mc["samples"] == 8 and len(sc["x"]) == 3 and list(sc["count"]) == [2, 2, 2]
    k, n, a = mc["failed"], mc["samples"] - mc["unresolved"], 1 - mc["confidence"]
    lo = 0.0 if k == 0 else stats.beta.ppf(a / 2, k, n - k + 1)
    hi = 1.0 if k == n else stats.beta.ppf(1 - a / 2, k + 1, n - k)
    assert (mc["failure_lo"], mc["failure_hi"]) == pytest.approx((lo, hi), rel=1e-9, abs=1e-12)
    one = int(np.argmin(np.abs(np.asarray(sc["x"]) - 1.0)))
    assert sc["x"][one] == pytest.approx(1.0, rel=1e-12)
    assert lin["spectral_abscissa"] == pytest.approx(float(sc["abscissa"][one]), rel=1e-9) and lin["locally_stable"]
    assert r["theorem31"] == "not evaluable: the spec gives no h_bounds"
    text = (tmp_path / "README.md").read_text()
    assert "### quanser_flexible_joint (1 joint)" in text and "Not in this report: **panda**" in text
    links = [x for x in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text) if "robot_" in x]
    assert len(links) == 3 and all((tmp_path / x).is_file() for x in links)
    header = (tmp_path / "tables" / "robot_quanser_flexible_joint_scale.csv").read_text().splitlines()[0]
    assert "spectral_abscissa" in header.split(",")


def test_tiny_report_readme_links_exist_and_parts_side_by_side_change_no_byte(tmp_path):
    """A tiny report, its parts one after another and then side by side (threads): every table,
    figure and stated number the same to the byte."""
    sizes = report.Sizes(
        scale=(0.5, 300.0, 2),
        scale_seeds=4,
        gain_points=2,
        gain_seeds=4,
        map_points=2,
        map_seeds=2,
        montecarlo_seeds=8,
        certified=(),
        chunk=8,
        margin_scales=(1.0, 2.0),
        margin_directions=(("stiffness", 4.0, 4.0),),
        margin_draws=2,
        margin_looks=1,
        margin_level=0.5,
        margin_confidence=0.5,
        margin_batch=2,
    )
    kw = dict(cases=("single_link",), examples=("single_link",), robots=(), overrides=("sim.t_end=0.2", FAST_THEORY))
    one, side = tmp_path / "one", tmp_path / "side"
    facts = report.build_report(one, sizes, parts_at_once=1, **kw)
    text = (one / "README.md").read_text()
    # where the time went: the parts account for the run, each one's compiling inside its wall time
    parts = facts["parts"]
    assert [q["part"] for q in parts] == [
        "the five cases",
        "the five cases: figures, table",
        "single_link: sweeps",
        "single_link: margins",
        "single_link: theory columns, figures, tables",
    ]
    assert 0.8 * facts["seconds"] <= sum(q["wall_s"] for q in parts) <= facts["seconds"]
    assert all(0 <= q["compile_s"] <= q["wall_s"] for q in parts)
    assert "## Where the time went" in text and "| single_link: sweeps |" in text
    facts2 = report.build_report(side, sizes, parts_at_once=2, **kw)
    assert facts2["parts_at_once"] == 2 and "side by side" in (side / "README.md").read_text()
    # the two parts computed at once: each inside the whole, and its compiling its own thread's
    assert all(0 <= q["compile_s"] <= q["wall_s"] <= facts2["seconds"] for q in facts2["parts"])
    drawn = lambda d: (
        sorted(f.relative_to(d) for f in (d / "figures").iterdir())
        + sorted(f.relative_to(d) for f in (d / "tables").iterdir())
    )
    files = drawn(one)
    assert files == drawn(side) and len(files) >= 20  # the panels, 9 figures of the example, their tables
    for f in files:
        assert (one / f).read_bytes() == (side / f).read_bytes(), f
    stated = lambda d: {
        k: v
        for k, v in json.loads((d / "report.json").read_text()).items()
        if k not in ("seconds", "parts", "parts_at_once")
    }
    assert stated(one) == stated(side)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == 1 + 6 + 1 + 1 + 1 + 1  # panels, scale + six gains, margins, map, histograms
    assert "The stiffness margin: x1: at least 4 (nothing fails up to the search's largest factor)" in text
    for link in links:
        assert (one / link).is_file(), link
    assert "NOT certified" in text
    header = (one / "tables" / "single_link_scale.csv").read_text().splitlines()[0]
    assert {"certified_tight", "min_ratio_tight", "mu_printed"} <= set(header.split(","))


def test_a_part_in_another_thread_computes_in_the_callers_precision():
    """JAX's option contexts are thread-local: a part the report runs in a pool thread enters
    the caller's jax_enable_x64 (without it, the thread computed in the global precision)."""
    from concurrent.futures import ThreadPoolExecutor

    with jax.enable_x64(not jax.config.jax_enable_x64), ThreadPoolExecutor(1) as pool:
        want = jnp.ones(1).dtype
        got, timing = pool.submit(
            report._timed, lambda: jnp.ones(1).dtype, x64=bool(jax.config.jax_enable_x64)
        ).result()
        bare, _ = pool.submit(report._timed, lambda: jnp.ones(1).dtype).result()
    assert got == want and bare != want  # the thread's own default is the other precision
    assert timing["wall_s"] >= timing["compile_s"] >= 0


def test_certified_path_puts_mu_beside_a_measured_bound(tmp_path):
    """The certified-gains study: the design min_gains_joint finds is certified (checked again
    here by certify with the design's own constants, an independent call), the scaled designs are
    simulated with auto steps and verification, and the figure draws mu above the measured max."""
    overrides = (
        "sim.t_end=0.2",
        FAST_THEORY,
        "check.search_steps=300",
        "check.search_starts=2",
        "check.search_time_grid=64",
    )
    sizes = report.Sizes(certified=(1.0, 2.0), certified_seeds=2, chunk=8)
    tally = {"computed": 0, "reused": 0}
    studies = report.certified_studies("single_link", sizes, overrides, tmp_path / "store", tally)
    assert set(studies) == {"tight", "printed"}
    assert tally == {"computed": 2, "reused": 0}  # one chunk per mode (4 members <= chunk 8)
    report.certified_studies("single_link", sizes, overrides, tmp_path / "store", tally)
    assert tally == {"computed": 2, "reused": 2}  # the rerun loads both from the store
    for mode, (cfg, grid, results, theory, design) in studies.items():
        k = np.array([design["gains"][g] for g in GAIN_NAMES])
        c = jnp.asarray([design["constants"][n] for n in CONSTANT_NAMES])
        again = certify(bounds_from_config(cfg), jnp.asarray(k[None]), c, delta_mode=mode)
        assert bool(again["certified"][0]), mode  # the design is certified
        assert bool(theory["certified"][0])  # and the study's column says so at factor 1
        ok = fjtune.Status.is_ok(results["status"])
        assert ok.all(), fjtune.Status.labels(results["status"])  # bounded at the auto step
        assert np.all(results["dt"] < 1e-3)  # gains in the thousands: smaller steps than 1 ms
        mu = float(theory["mu"][0])
        assert mu > np.max(results["ultimate_bound"][: grid.per_point])  # the bound holds, loosely
    fig = theory_figures.mu_beside_measured(
        report.bands(grid.sample_points[:, 0], results["ultimate_bound"], results["status"]),
        theory,
        mode,
        design["gains"],
        "t",
    )
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("mu" in s for s in labels), labels


def test_a_certified_study_too_stiff_to_simulate_is_skipped_with_its_reason(tmp_path):
    """Past sizes.certified_max_steps the study is not run: the design and the auto step that
    ruled it out are recorded, nothing is simulated, and the README says why."""
    overrides = (
        "sim.t_end=0.2",
        FAST_THEORY,
        "check.search_steps=300",
        "check.search_starts=2",
        "check.search_time_grid=64",
    )
    sizes = report.Sizes(certified=(1.0, 2.0), certified_seeds=2, chunk=8, certified_max_steps=10)
    tally = {"computed": 0, "reused": 0}
    studies = report.certified_studies("single_link", sizes, overrides, tmp_path / "store", tally)
    assert tally["computed"] == 0 and not (tmp_path / "store").exists()
    for mode, study in studies.items():
        dt, steps = report.auto_steps(
            "single_link",
            tuple(f"gains.{g}={v!r}" for g, v in study["gains"].items())
            + (f"check.delta_mode={mode}", "gains.scale=2.0", *overrides),
        )
        assert dt < 1e-3 and steps == pytest.approx(0.2 / dt)
        assert f"{dt:.2g} s" in study["skipped"]


def test_the_margin_sentence_says_which_way_the_intervals_move():
    """A margin grows or shrinks with the gains only where the intervals at the two ends are apart."""
    from fjtune.report.readme import _trend

    row = lambda passes, fails, reason="rtol": {"passes": passes, "fails": fails, "reason": reason}
    assert _trend([row(2.0, 2.5), row(3.0, 3.5)]) == "grows with the gains"
    assert _trend([row(3.0, 3.5), {"below_start": True}]) == "shrinks with the gains"  # fails at x1 at the end
    assert _trend([row(2.0, None, "max_factor"), row(9.6, None, "max_factor")]).startswith("does not change")
    assert _trend([row(2.0, 2.5), row(2.4, 3.0)]).startswith("does not change")  # overlapping intervals
    assert _trend([{"why": "invalid"}, row(2.0, 2.5)]).startswith("cannot be compared")
