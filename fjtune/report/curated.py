"""The curated report (``results/``) of both examples: :func:`build_report` (the library half of
``python -m fjtune report``).

Every figure of the tool, from fresh simulations: the paper panels of the five cases, the
measured ultimate bound beside Theorem 3.1 along a common gain scale and along each single gain,
a two-gain map of the fraction of samples that stay bounded with the certified region, the
Monte-Carlo histograms; small CSV/JSON tables and a README (:mod:`.readme`) that shows and
explains each figure.

Every sweep runs through the sweep's own steps (:mod:`fjtune.study.sweep`) in chunks of one
size, at the experiments' own t_end and dt, so one compiled program per example serves all of
them; chunks are stored (``sweep.store``) and reused on rerun. The computing parts run side by
side in threads (:data:`PARTS_AT_ONCE`), the drawing in the caller's thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import time
import types
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, gains_of, load, load_config, problem_from, step_control_from
from ..errors import FjtuneError
from ..io import INSTALLED, PACKAGE, save_figure, write_json, write_text
from ..sim.engine import Engine
from ..sim.params import GAIN_NAMES, stack
from ..sim.simulate import auto_dt
from ..sim.status import Status
from ..study.margin import Search, margin
from ..study.tables import bands, csv_text, gains_per_point, point_rows
from ..study.theory_columns import THEORY_COLUMNS, theory_columns
from ..study.timing import measured
from ..theory import CONSTANT_NAMES, bounds_from_config, certify
from ..theory.certificate import constants_of, mode_point
from . import margin_figures, sweep_figures, theory_figures
from .panels import paper_panels
from .readme import readme
from .robot_section import LEFT_OUT, ROBOTS, robot_report, robot_studies
from .studies import Sizes, around, case_runs, sweep
from .tune_figures import trade_off_front

# The repository's results/ in a checkout; an installed fjtune writes its report under the working directory.
RESULTS_DIR = Path("results") if INSTALLED else PACKAGE.parent / "results"
CASES = ("single_link", "single_link_nominal", "single_link_fast", "two_link", "two_link_diff")
EXAMPLES = ("single_link", "two_link")
DELTA_MODES = ("tight", "printed")
MAP_KEYS = ("gains.k2", "gains.k4")
DPI = 90  # the report is committed: small PNGs
# The trade-off front takes 10-15 min on two cores, more than the rest of the report: it is its
# own run, kept under results/ (FRONT_COMMAND), and the report draws and describes what it wrote.
FRONT_RUN = Path("tune") / "two_link_front"
FRONT_COMMAND = (
    "python -m fjtune tune +experiment=two_link tune.front=5 tune.random_search=true "
    f"hydra.run.dir=results/{FRONT_RUN.as_posix()}"
)


def results_dir() -> Path:
    """``FJTUNE_RESULTS_DIR`` if set (tests), else the repository's ``results/``."""
    return Path(os.environ.get("FJTUNE_RESULTS_DIR") or RESULTS_DIR)


# ---- computing ----------------------------------------------------------------------------------


def example_studies(example: str, sizes: Sizes, overrides: tuple[str, ...], store: Path, tally: dict) -> dict:
    """Every sweep of one example: name -> (config, grid, results)."""
    base = load_config(example, *overrides)
    paper = {g: float(getattr(base.gains, g)) for g in GAIN_NAMES}  # the axes are config keys
    lo, hi, n = sizes.scale
    specs = {"scale": ({"gains.scale": np.geomspace(lo, hi, n)}, sizes.scale_seeds)}
    specs |= {g: ({f"gains.{g}": around(paper[g], sizes, sizes.gain_points)}, sizes.gain_seeds) for g in GAIN_NAMES}
    specs["map"] = ({k: around(paper[k.split(".")[1]], sizes, sizes.map_points) for k in MAP_KEYS}, sizes.map_seeds)
    specs["montecarlo"] = ({}, sizes.montecarlo_seeds)
    looks = {"map": sizes.map_looks}
    return {
        name: sweep(example, f"report_{name}", axes, seeds, sizes, overrides, store, tally, looks.get(name, 0))
        for name, (axes, seeds) in specs.items()
    }


def certified_design(example: str, mode: str, overrides: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(gains, free constants) of the smallest design Theorem 3.1 certifies in delta mode
    ``mode``: ``check.mode=min_gains_joint`` (gains and constants searched together)."""
    cfg = load_config(example, "check.mode=min_gains_joint", f"check.delta_mode={mode}", *overrides)
    bounds = bounds_from_config(cfg)
    k, c, _ = mode_point(cfg, bounds, jnp.asarray(gains_of(cfg)), constants_of(cfg))
    # The search runs on a coarser time grid than the check: walk out along the ray (2 % a step)
    # until the full check certifies the design too.
    for _ in range(40):
        if bool(certify(bounds, k[None], c, delta_mode=mode, verbatim=cfg.check.verbatim)["certified"][0]):
            break
        k = k * 1.02
    return np.asarray(k), np.asarray(c)


def certified_studies(example: str, sizes: Sizes, overrides: tuple[str, ...], store: Path, tally: dict) -> dict:
    """Per delta mode: the certified design scaled up along its ray, Monte-Carlo draws at each
    factor (auto steps, verification on: these gains are in the thousands), and the theorem's
    columns with the design's own constants. mode -> (config, grid, results, theory, design)."""
    out: dict[str, Any] = {}
    for mode in DELTA_MODES:
        k, c = certified_design(example, mode, overrides)
        gains = [f"gains.{g}={float(v)!r}" for g, v in zip(GAIN_NAMES, k)]
        consts = [f"check.constants.{n}={float(v)!r}" for n, v in zip(CONSTANT_NAMES, c)]
        horizon = [f"sim.t_end={t!r}" for m, t in sizes.certified_t_end if m == mode]
        over = (*gains, *consts, f"check.delta_mode={mode}", *horizon, *overrides)
        design = {"gains": dict(zip(GAIN_NAMES, map(float, k))), "constants": dict(zip(CONSTANT_NAMES, map(float, c)))}
        dt, steps = auto_steps(example, (*over, f"gains.scale={max(sizes.certified)!r}"))
        if steps > sizes.certified_max_steps:
            out[mode] = {
                **design,
                "skipped": f"at x{max(sizes.certified):g} the auto step is {dt:.2g} s, {steps:.2g} steps "
                f"per run (more than the report's {sizes.certified_max_steps:.2g})",
            }
            continue
        cfg, grid, results = sweep(
            example,
            f"report_certified_{mode}",
            {"gains.scale": np.asarray(sizes.certified)},
            sizes.certified_seeds,
            sizes,
            over,
            store,
            tally,
        )
        theory = theory_columns(cfg, grid.per_point_value(results["gains"]))
        out[mode] = (cfg, grid, results, theory, design)
    return out


def margin_studies(example: str, sizes: Sizes, overrides: tuple[str, ...]) -> dict[str, Any]:
    """Per direction of ``sizes.margin_directions`` (under ``directions``): the margin
    (:func:`fjtune.study.margin.margin`) at each gain factor of ``sizes.margin_scales``, its
    interval's ends, why it stopped, the runs; beside them the search's numbers."""
    out: dict[str, list[dict]] = {}
    horizon = () if sizes.margin_t_end is None else (f"sim.t_end={sizes.margin_t_end!r}",)
    for direction, stop, top in sizes.margin_directions:
        out[direction] = []
        for scale in sizes.margin_scales:
            cfg = load_config(example, f"gains.scale={scale!r}", "sim.progress=false", *horizon, *overrides)
            problem = problem_from(cfg)
            search = Search(
                draws=sizes.margin_draws,
                batch=sizes.margin_batch,
                stop=stop,
                max_factor=top,
                rtol=0.02,
                rounds=sizes.margin_rounds,
                level=sizes.margin_level,
                confidence=sizes.margin_confidence,
                seed=cfg.seed,
                looks=sizes.margin_looks,
            )
            row: dict[str, Any] = {"scale": scale, "t_end": cfg.sim.t_end}
            try:
                m = margin(
                    problem,
                    cfg.montecarlo,
                    step_control_from(cfg, verify_default=True),
                    direction,
                    search,
                    cfg.sim.memory_budget_mb,
                )
            except FjtuneError as e:  # fails at the modelled uncertainty, or its model is invalid there
                out[direction].append(row | {"below_start": "the margin is below" in e.allowed, "why": e.allowed})
                continue
            b = m.failure
            row |= {"passes": b.passes, "fails": b.fails, "reason": b.reason, "members": m.members}
            row["members_fixed"] = search.draws * len(m.results)
            row["invalid"] = None if m.invalid is None else m.invalid[0]
            row["at_fails"] = None if b.fails is None else m.counts(b.fails)
            out[direction].append(row)
    return {
        "directions": out,
        "draws": sizes.margin_draws,
        "looks": sizes.margin_looks,
        "level": sizes.margin_level,
        "confidence": sizes.margin_confidence,
        "t_end": sorted({r["t_end"] for rows in out.values() for r in rows}),
    }


def margins_report(example: str, margins: dict, band: dict, figdir: Path) -> dict:
    """The margins-versus-gains figure; returns the margins with the measured median bound at
    each of their gain factors (from the common-scale sweep, where it has that factor)."""
    fig = margin_figures.margins_vs_scale(
        margins["directions"],
        band,
        f"{example}: margins along the gain scale beside the measured bound\n(up to {margins['draws']} draws "
        f"in {margins['looks']} looks, failure level {margins['level']:g} at confidence {margins['confidence']:g})",
    )
    save_figure(fig, figdir / f"{example}_margins_vs_scale.png", dpi=DPI)
    scales = sorted({r["scale"] for rows in margins["directions"].values() for r in rows})
    near = lambda s: next((float(m) for x, m in zip(band["x"], band["median"]) if np.isclose(x, s)), None)
    return margins | {"scales": scales, "bound_median": [near(s) for s in scales]}


def auto_steps(example: str, overrides: tuple[str, ...]) -> tuple[float, float]:
    """(the auto step of the nominal member of ``example`` with ``overrides``, the steps of its run)."""
    problem = load(example, *overrides)
    st, settings = problem.step, problem.settings
    stable = Engine(problem.robot, problem.controller, settings).start_stiffness(stack([problem.params]), st.jac_points)
    dt = float(auto_dt(st, settings, stable)[0])
    return dt, settings.t_end / dt


def theory_by_mode(cfg: Config, gains: np.ndarray) -> dict[str, dict]:
    """theory_columns in every delta mode (one certify call each over all the gain vectors)."""
    bounds = bounds_from_config(cfg)
    return {
        mode: theory_columns(
            dataclasses.replace(cfg, check=dataclasses.replace(cfg.check, delta_mode=mode)), gains, bounds
        )
        for mode in DELTA_MODES
    }


def summary_rows(grid, results: dict, theory: dict[str, dict], looks: int = 1) -> list[dict]:
    rows = point_rows(grid, results, looks=looks)
    return [
        r | {f"{c}_{mode}": th[c][p].item() for mode, th in theory.items() for c in THEORY_COLUMNS}
        for p, r in enumerate(rows)
    ]


# ---- the report ---------------------------------------------------------------------------------


def cases_report(runs: dict, figdir: Path, tabdir: Path) -> dict:
    """The five cases' panels and table (:func:`case_runs`' runs); returns each case's measures."""
    for name, (controller, tr, _) in runs.items():
        save_figure(
            paper_panels(tr["t"], tr, f"{name}: {controller} controller"), figdir / f"{name}_panels.png", dpi=DPI
        )
    write_text(tabdir / "cases.csv", csv_text([{"case": n, "controller": c, **m} for n, (c, _, m) in runs.items()]))
    return {n: m for n, (_, _, m) in runs.items()}


def example_report(example: str, studies: dict, figdir: Path, tabdir: Path) -> dict:
    """Figures and tables of one example; returns the numbers the README states."""
    cfg0 = studies["scale"][0]
    names = [n for n in studies if n not in ("certified", "margins")]
    gains = [gains_per_point(studies[n][1], studies[n][2]) for n in names]
    paper = gains_of(cfg0)[None]  # as simulated
    # one certify call per mode for every point of every study, plus the paper's gains
    flat = theory_by_mode(cfg0, np.concatenate([*gains, paper]))
    cuts = np.cumsum([0, *(len(g) for g in gains)])
    theory = {
        n: {m: {c: v[cuts[i] : cuts[i + 1]] for c, v in th.items()} for m, th in flat.items()}
        for i, n in enumerate(names)
    }
    facts: dict[str, Any] = {
        "paper": {m: {c: th[c][-1].item() for c in THEORY_COLUMNS} for m, th in flat.items()},
        "any_certified": bool(any(th["certified"].any() for th in flat.values())),
    }
    for name in names:
        cfg, grid, results = studies[name]
        rows = summary_rows(grid, results, theory[name], max(cfg.sweep.stop_looks, 1))
        write_text(tabdir / f"{example}_{name}.csv", csv_text(rows))
    title = lambda what: f"{example}: {what}"
    for name in ("scale", *GAIN_NAMES):
        cfg, grid, results = studies[name]
        key = grid.keys[0]
        band = bands(grid.sample_points[:, 0], results["ultimate_bound"], results["status"])
        fig = theory_figures.bound_and_theory(
            band, theory[name], key, title(f"ultimate bound vs {key} ({grid.per_point} plants per point)")
        )
        save_figure(fig, figdir / f"{example}_bound_vs_{name}.png", dpi=DPI)
        if name == "scale":
            ok_all = band["failures"] == 0
            change = np.asarray(results.get("bound_change", np.full(1, np.nan)), float)
            facts["scale"] = {
                "x": band["x"],
                "median": band["median"],
                "failures": band["failures"],
                "count": band["count"],
                "unresolved": band["unresolved"],
                "verified": int(np.sum(results.get("verified", 0))),
                "dt_min": float(np.min(results["dt"])) if "dt" in results else None,
                "bound_change_max": float(np.nanmax(change)) if np.isfinite(change).any() else None,
                "all_ok": [float(band["x"][ok_all].min()), float(band["x"][ok_all].max())] if ok_all.any() else None,
                "min_ratio": {m: float(np.max(th["min_ratio"])) for m, th in theory[name].items()},
            }
    if studies.get("margins"):
        _, grid, results = studies["scale"]
        band = bands(grid.sample_points[:, 0], results["ultimate_bound"], results["status"])
        facts["margins"] = margins_report(example, studies["margins"], band, figdir)
    cfg, grid, results = studies["map"]
    shape = tuple(len(v) for v in grid.values)
    sw = cfg.sweep
    rows = point_rows(grid, results, sw.confidence, sw.failure_level, max(sw.stop_looks, 1))
    grab = lambda name: np.array([r[name] for r in rows], float).reshape(shape)
    ok = 1.0 - grab("failure_rate")
    cert = np.logical_or.reduce([th["certified"] for th in theory["map"].values()]).reshape(shape)
    mark = tuple(float(getattr(cfg0.gains, k.split(".")[1])) for k in (grid.keys[1], grid.keys[0]))
    fig = theory_figures.bounded_fraction_map(
        grid.values[1],
        grid.values[0],
        ok,
        cert,
        grid.keys[1],
        grid.keys[0],
        title(
            f"bounded fraction (up to {grid.per_point} plants a cell, {sw.stop_looks} looks)"
            if sw.stop_looks
            else f"bounded fraction ({grid.per_point} plants per point)"
        ),
        mark,  # type: ignore[arg-type]  # two gains
        failure_lo=grab("failure_lo"),
        failure_hi=grab("failure_hi"),
        unresolved=grab("unresolved"),
        level=sw.failure_level,
        confidence=sw.confidence,
    )
    save_figure(fig, figdir / f"{example}_map.png", dpi=DPI)
    at_paper = [r["decision"] for r in rows if all(np.isclose(r[k], getattr(cfg0.gains, k[6:])) for k in grid.keys)]
    facts["map"] = {
        "ok_min": float(ok.min()),
        "ok_max": float(ok.max()),
        "certified": int(cert.sum()),
        "points": ok.size,
        "not_significant": int((grab("failure_hi") > sw.failure_level).sum()),
        "decided": {d: sum(r["decision"] == d for r in rows) for d in ("below", "above", "undecided")},
        "draws": int(sum(r["count"] for r in rows)),
        "seeds": grid.per_point,
        "looks": sw.stop_looks,
        "level": sw.failure_level,
        "confidence": sw.confidence,
        "paper": at_paper[0] if at_paper else None,  # the cell at the paper's gains
    }
    cfg, grid, results = studies["montecarlo"]
    good = Status.is_ok(results["status"])
    fig = sweep_figures.sample_histograms(results, title(f"{grid.n_samples} random plants at the paper's gains"))
    save_figure(fig, figdir / f"{example}_histograms.png", dpi=DPI)
    ub = results["ultimate_bound"][good]
    facts["montecarlo"] = {
        "samples": grid.n_samples,
        "failed": int((~good).sum()),
        "ub_median": float(np.median(ub)) if ub.size else None,
        "ub_p95": float(np.percentile(ub, 95)) if ub.size else None,
    }
    facts["certified"] = {}
    for mode, study in studies.get("certified", {}).items():
        if isinstance(study, dict):  # not simulated (auto_steps): the design and the reason
            facts["certified"][mode] = study
            continue
        cfg, grid, results, theory, design = study
        band = bands(grid.sample_points[:, 0], results["ultimate_bound"], results["status"])
        fig = theory_figures.mu_beside_measured(
            band,
            theory,
            f"{mode} deltas",
            design["gains"],
            title(f"Theorem 3.1's mu beside the measured bound on certified gains ({grid.per_point} plants per point)"),
        )
        save_figure(fig, figdir / f"{example}_certified_{mode}.png", dpi=DPI)
        write_text(
            tabdir / f"{example}_certified_{mode}.csv",
            csv_text(
                [r | {c: theory[c][p].item() for c in THEORY_COLUMNS} for p, r in enumerate(point_rows(grid, results))]
            ),
        )
        mu, top = np.asarray(theory["mu"], float), np.asarray(band["max"], float)
        facts["certified"][mode] = {
            **design,
            "t_end": cfg.sim.t_end,
            "dt": sorted(set(map(float, results["dt"].ravel()))),
            "factors": band["x"],
            "certified": np.asarray(theory["certified"]),
            "mu": mu,
            "measured_max": top,
            "failures": band["failures"],
            "unresolved": band["unresolved"],
            "orders_vacuous": np.log10(mu / top),
        }
    return facts


def front_section(out: Path, figdir: Path) -> dict:
    """two_link's trade-off front (held-out RMS error against worst peak torque, random search
    beside it) from the stored ``tune.front`` run (:data:`FRONT_COMMAND`); ``{"command": ...}``
    alone when that run is not there."""
    path = out / FRONT_RUN / "front.json"
    if not path.exists():
        return {"command": FRONT_COMMAND, "path": None}
    front = json.loads(path.read_text())
    save_figure(
        trade_off_front(front, "two_link: held-out RMS error against worst peak torque"),
        figdir / "two_link_front.png",
        dpi=DPI,
    )
    return {"command": FRONT_COMMAND, "path": str(FRONT_RUN / "front.json"), **front}


# The report's computing parts (the five cases, each example's sweeps and certified designs) are
# independent, so they run side by side in threads: XLA compiles one program on fewer than all
# the cores, and from an empty cache the parts are mostly compiling (docs/performance.md, "The
# report's parts at once"). Figures are drawn in the main thread (matplotlib's pyplot is not
# thread-safe), each part's as soon as it is in. None: every part at once.
PARTS_AT_ONCE: int | None = None


class _InTurn:
    """Parts one after another in this thread, each when its result is asked for: the report's
    order, as without threads."""

    def submit(self, work, *args, **kw) -> types.SimpleNamespace:
        return types.SimpleNamespace(result=functools.partial(work, *args, **kw))

    def shutdown(self, cancel_futures: bool = False) -> None:
        pass


def _timed(work, *args, x64: bool | None = None):
    """(``work(*args)``, its wall and compile seconds in this thread). ``x64``: the caller's
    ``jax_enable_x64``, for a part in another thread (JAX's option contexts are thread-local:
    a thread does not inherit the caller's ``jax.enable_x64``)."""
    into: dict = {}
    with measured(into, "wall_s", "compile_s"), contextlib.nullcontext() if x64 is None else jax.enable_x64(x64):
        out = work(*args)
    return out, into


def build_report(
    out: Path,
    sizes: Sizes = Sizes(),
    cases: tuple[str, ...] = CASES,
    examples: tuple[str, ...] = EXAMPLES,
    overrides: tuple[str, ...] = (),
    *,
    robots: tuple[str, ...] = ROBOTS,
    parts_at_once: int | None = PARTS_AT_ONCE,
) -> dict:
    """Write the report under ``out``; ``overrides`` go to every composed config (tests: a short
    t_end). ``robots``: the shipped robots' experiments that get a section. ``parts_at_once``: how many computing parts run side by side (threads; None: all,
    :data:`PARTS_AT_ONCE`; 1: one after another); the numbers do not depend on it."""
    start = time.perf_counter()
    store = out / "runs" / "store"
    figdir, tabdir = out / "figures", out / "tables"
    tallies: list[dict] = []  # each study's chunks computed and reused, its own (parts run at once)

    def tally() -> dict:
        tallies.append({"computed": 0, "reused": 0})
        return tallies[-1]

    # part -> (function, arguments): queued in this order, the cases and then the heaviest
    # example (the last: two_link) first, its certified designs first
    work: dict[str, tuple] = {"the five cases": (case_runs, cases, overrides)}
    for r in robots:
        work[f"{r}: studies"] = (robot_studies, r, sizes, overrides, store, tally())
    for ex in reversed(examples):
        if sizes.certified:
            work[f"{ex}: certified designs"] = (certified_studies, ex, sizes, overrides, store, tally())
        if sizes.margin_scales:
            work[f"{ex}: margins"] = (margin_studies, ex, sizes, overrides)
        work[f"{ex}: sweeps"] = (example_studies, ex, sizes, overrides, store, tally())
    timing: dict = {}
    at_once = len(work) if parts_at_once is None else max(1, min(parts_at_once, len(work)))
    pool = ThreadPoolExecutor(at_once, thread_name_prefix="report") if at_once > 1 else _InTurn()
    try:
        x64 = bool(jax.config.jax_enable_x64)  # type: ignore[attr-defined]  # a config option
        pending = {name: pool.submit(_timed, *w, x64=x64) for name, w in work.items()}
        runs, timing["the five cases"] = pending["the five cases"].result()
        cases_facts, timing["the five cases: figures, table"] = _timed(cases_report, runs, figdir, tabdir)
        facts = {"cases": cases_facts, "examples": {}}
        for ex in examples:
            studies, timing[f"{ex}: sweeps"] = pending[f"{ex}: sweeps"].result()
            if sizes.certified:
                studies["certified"], timing[f"{ex}: certified designs"] = pending[f"{ex}: certified designs"].result()
            if sizes.margin_scales:
                studies["margins"], timing[f"{ex}: margins"] = pending[f"{ex}: margins"].result()
            facts["examples"][ex], timing[f"{ex}: theory columns, figures, tables"] = _timed(
                example_report, ex, studies, figdir, tabdir
            )
        facts["robots"] = {}
        for r in robots:
            studies, timing[f"{r}: studies"] = pending[f"{r}: studies"].result()
            facts["robots"][r], timing[f"{r}: figures, table"] = _timed(robot_report, r, studies, figdir, tabdir, DPI)
        facts["robots_left_out"] = {r: why for r, why in LEFT_OUT.items() if r not in robots}
    finally:  # after an error or an interrupt, parts not started never start (running ones finish)
        pool.shutdown(cancel_futures=True)
    facts["front"] = front_section(out, figdir)
    facts["seconds"] = time.perf_counter() - start
    facts["parts"] = [{"part": name, **t} for name, t in timing.items()]
    facts["parts_at_once"] = at_once
    facts["chunks"] = {k: sum(t[k] for t in tallies) for k in ("computed", "reused")}
    facts["sizes"] = dataclasses.asdict(sizes)
    facts["overrides"] = list(overrides)
    write_json(out / "report.json", facts)
    write_text(out / "README.md", readme(facts))
    return facts
