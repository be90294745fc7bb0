"""Theorem 3.1's verdict on one configured closed loop (the library half of ``python -m fjtune check``).

:func:`certificate` computes every level of the chain (:mod:`.bounds`, :mod:`.chain`) at the
gains and constants the mode asks for (``check.mode``; the searches of :mod:`.search`) and
returns the record ``check.json`` holds; :func:`certificate_table` is that record as text.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, gains_of, robot_of
from ..sim.params import GAIN_NAMES
from .bounds import INITIAL_NAMES, NOT_EVALUABLE, PLANT_NAMES, REFERENCE_NAMES, bound_methods, bounds_from_config
from .chain import CONDITION_NAMES, CONSTANT_NAMES, DELTA_NAMES, ChainLevels, evaluate, precondition_names
from .search import min_gains_joint, search_constants, sequential_gains

CHECK_MODES = ("check", "min_gains_sequential", "min_gains_joint")
FIXES_OFF_IN_VERBATIM = ("F1", "F2", "F8", "F11")
NECESSARY_NAMES = (
    "k2 > (lambda_M k1 + lambda_K/k1 + lambda_Mdot/2)/(1-epsK)",
    "k01 > (1+epsK) k2/lambda_m",
    "k4 > 2 k3",
    "k02 > 4 b24 lambda_Jinv k2 k3",
)


# ---- the record -----------------------------------------------------------------------------------


def constants_of(cfg: Config) -> jnp.ndarray:
    """The 22 free constants of ``check.constants``, in the order of CONSTANT_NAMES."""
    return jnp.asarray([float(getattr(cfg.check.constants, n)) for n in CONSTANT_NAMES])


def _num(x):
    """A JSON number, or None for NaN/inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def record(cfg: Config, bounds, k, c, out: ChainLevels, extra: dict) -> dict:
    """check.json's content from the chain's levels at gains k and constants c."""
    cm = cfg.check
    f = lambda a: [_num(v) for v in np.asarray(a)]
    named = lambda names, a: dict(zip(names, f(a)))
    cond = [
        dict(name=n, required=_num(r), actual=_num(a), ratio=_num(q), Q=_num(qq))
        for n, r, a, q, qq in zip(
            CONDITION_NAMES, np.asarray(out.required), np.asarray(k), np.asarray(out.ratios), np.asarray(out.Q)
        )
    ]
    pre = [
        dict(name=n, required=1.0, actual=_num(a), holds=bool(a > 1))
        for n, a in zip(precondition_names(cm.delta_mode), np.asarray(out.preconditions))
    ]
    P = bounds.plant
    pre += [
        dict(name="epsK < 1 (A3)", required=1.0, actual=_num(P["epsK"]), holds=bool(P["epsK"] < 1)),
        dict(name="epsJ < 1 (A4)", required=1.0, actual=_num(P["epsJ"]), holds=bool(P["epsJ"] < 1)),
    ]
    nec_names = list(NECESSARY_NAMES)
    if cm.verbatim:
        nec_names[0] = "k2 > (lambda_M k1 + lambda_K/k1)/(1-epsK)"
    if cm.delta_mode == "tight":
        nec_names[3] = "k02 > 4 b24 lambda_Jinv"
    nec = [
        dict(name=n, required=_num(r), actual=_num(a), holds=bool(a > r))
        for n, r, a in zip(nec_names, np.asarray(out.necessary_required), np.asarray(out.necessary_actual))
    ]
    certified = bool(out.certified)
    failing = [d["name"] for d in cond if not (d["ratio"] or 0) > 1] + [d["name"] for d in pre if not d["holds"]]
    lo, hi = f(out.k02_interval)
    return dict(
        experiment=cfg.name,
        robot=cfg.plant.robot,
        mode=cm.mode,
        delta_mode=cm.delta_mode,
        verbatim=cm.verbatim,
        fixes_not_applied=list(FIXES_OFF_IN_VERBATIM) if cm.verbatim else [],
        certified=certified,
        min_ratio=_num(out.min_ratio),
        failing=failing,
        gains=named(GAIN_NAMES, k),
        constants=named(CONSTANT_NAMES, c),
        tau_bar=f(bounds.tau_bar),
        bounds=bounds.named(),
        initial={n: _num(bounds.initial[n]) for n in INITIAL_NAMES},
        v_max=_num(out.v_max),
        region=dict(
            radii=named(("xb1", "xb2", "e2", "xb3", "xb4", "e4"), np.insert(np.asarray(out.radii), 2, out.radii[1])),
            ranges=named(("x1max", "x2max", "x3max", "x4max"), out.ranges),
            **named(("M1", "M2", "M3"), out.M),
            b=named(("b11", "b12", "b21", "b22", "b23", "b24"), out.b),
            **named(("eps4", "eps5", "eps6"), out.eps),
            eps_d=_num(out.eps_d),
        ),
        weights=named(tuple(f"alpha{i}" for i in range(1, 7)), out.weights),
        deltas=named(DELTA_NAMES, out.deltas),
        O=named(tuple(f"O{i}" for i in range(1, 7)), out.O),
        conditions=cond,
        k02_interval=None
        if cm.verbatim
        else dict(lower=lo, upper=hi, feasible=lo is not None, feasibility_ratio=_num(out.k02_feasibility)),
        preconditions=pre,
        necessary=nec,
        necessary_failing=[d["name"] for d in nec if not d["holds"]],
        lambda_q=_num(out.lambda_q),
        eps0=_num(out.eps0),
        eps_d=_num(out.eps_d),
        mu=_num(out.mu) if certified else None,
        ball_check=None if cm.verbatim else dict(ratio=_num(out.ball_ratio), ok=bool(out.ball_check_ok)),
        q1_error_bound=_num(out.q1_error_bound) if certified else None,
        **extra,
    )


def mode_point(cfg: Config, bounds, k, c) -> tuple[jnp.ndarray, jnp.ndarray, dict]:
    """The mode's gains and constants, and what the search did."""
    cm = cfg.check
    coarse = bounds.subsample_time(cm.search_time_grid)
    key = jax.random.PRNGKey(cfg.seed)
    opts: dict[str, Any] = dict(
        steps=cm.search_steps, starts=cm.search_starts, margin=cm.margin, delta_mode=cm.delta_mode, verbatim=cm.verbatim
    )
    info = dict(
        steps=cm.search_steps, starts=cm.search_starts, time_grid=cm.search_time_grid, seed=cfg.seed, margin=cm.margin
    )
    if cm.mode == "check":
        if cm.search:
            c, best = search_constants(coarse, k, c, key, **opts)
            info["best_min_ratio_on_search_grid"] = _num(best)
        return k, c, dict(search=info if cm.search else None, constants_source="search" if cm.search else "config")
    configured = evaluate(bounds, k, c, delta_mode=cm.delta_mode, verbatim=cm.verbatim)
    before = dict(
        gains=dict(zip(GAIN_NAMES, map(float, k))),
        certified=bool(configured.certified),
        min_ratio=_num(configured.min_ratio),
    )
    if cm.mode == "min_gains_joint" or cm.search:
        k_joint, c = min_gains_joint(coarse, k, c, key, **opts)
        k = k_joint
    if cm.mode == "min_gains_sequential":
        k = jax.jit(
            lambda c_: sequential_gains(bounds, c_, margin=cm.margin, delta_mode=cm.delta_mode, verbatim=cm.verbatim)
        )(c)
    source = "search" if (cm.mode == "min_gains_joint" or cm.search) else "config"
    return (
        k,
        c,
        dict(
            search=info if source == "search" else None,
            constants_source=source,
            configured=before,
            sum_log_gains=float(jnp.sum(jnp.log(k))),
        ),
    )


def certificate(cfg: Config) -> dict:
    """check.json's record: every level of the chain at the mode's gains and constants; on a
    robot whose spec gives no h_bounds, the gain-free bounds and why the chain stops there."""
    bounds = bounds_from_config(cfg)
    methods = bound_methods(robot_of(cfg), bounds, cfg.check.q_grid)
    if bounds.hb is None:
        return dict(
            experiment=cfg.name,
            robot=cfg.plant.robot,
            mode=cfg.check.mode,
            delta_mode=cfg.check.delta_mode,
            verbatim=cfg.check.verbatim,
            fixes_not_applied=list(FIXES_OFF_IN_VERBATIM) if cfg.check.verbatim else [],
            certified=None,
            theorem31=NOT_EVALUABLE,
            gains=dict(zip(GAIN_NAMES, map(_num, gains_of(cfg)))),
            tau_bar=[_num(v) for v in np.asarray(bounds.tau_bar)],
            bounds=bounds.named(),
            initial={n: _num(bounds.initial[n]) for n in INITIAL_NAMES},
            bound_methods=methods,
        )
    k, c, extra = mode_point(cfg, bounds, jnp.asarray(gains_of(cfg)), constants_of(cfg))
    out = evaluate(bounds, k, c, delta_mode=cfg.check.delta_mode, verbatim=cfg.check.verbatim)
    if cfg.controller.kind != "observer":
        extra["note"] = (
            f"controller.kind={cfg.controller.kind}: Theorem 3.1 is about the observer "
            "controller; checked for it with these gains"
        )
    return record(cfg, bounds, k, c, out, extra | {"bound_methods": methods})


# ---- the table -----------------------------------------------------------------------------------


def _g(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def _line(title: str, d: dict) -> str:
    return f"{title:<10}" + "  ".join(f"{k}={_g(v)}" for k, v in d.items())


def certificate_table(rep: dict) -> str:
    """The record of :func:`certificate` as readable text."""
    fixes = (
        f"verbatim (not applied: {', '.join(rep['fixes_not_applied'])})" if rep["verbatim"] else "fixes F1-F12 applied"
    )
    L = [
        f"Theorem 3.1 check: {rep['experiment']} ({rep['robot']}), mode={rep['mode']}, "
        f"deltas={rep['delta_mode']}, {fixes}"
    ]
    if "note" in rep:
        L.append(f"note: {rep['note']}")
    b = rep["bounds"]
    L += [
        _line("plant", {k: b[k] for k in PLANT_NAMES}),
        _line("reference", {k: b[k] for k in REFERENCE_NAMES}),
        _line("initial", rep["initial"]),
    ]
    if rep["certified"] is None:
        return "\n".join([*L, _line("gains", rep["gains"]), "", f"Theorem 3.1: {rep['theorem31']}"])
    L += [
        _line("gains", rep["gains"]),
        _line("constants", rep["constants"]) + f"  ({rep['constants_source']})",
        _line("weights", rep["weights"]),
        _line("V", {"V_max": rep["v_max"], "tau1_bar": rep["tau_bar"][0], "tau2_bar": rep["tau_bar"][1]}),
    ]
    r = rep["region"]
    L += [
        _line("region", {**r["radii"], **r["ranges"]}),
        _line("", {k: r[k] for k in ("M1", "M2", "M3", "eps4", "eps5", "eps6", "eps_d")}),
        _line("A6", r["b"]),
        _line("deltas", rep["deltas"]),
        _line("O", rep["O"]),
        "",
    ]
    L.append(f"{'condition (45)':<22}{'required':>12}{'actual':>12}{'ratio':>10}{'Q entry':>12}")
    for d in rep["conditions"]:
        mark = "" if (d["ratio"] or 0) > 1 else "  FAILS"
        L.append(
            f"{d['name']:<22}{_g(d['required']):>12}{_g(d['actual']):>12}{_g(d['ratio']):>10}{_g(d['Q']):>12}{mark}"
        )
    iv = rep["k02_interval"]
    if iv is not None:
        L.append(f"k02 interval (F1): ({_g(iv['lower'])}, {_g(iv['upper'])})" + ("" if iv["feasible"] else "  EMPTY"))
    L.append("")
    L.append(
        "preconditions: "
        + ", ".join(f"{d['name']} ({_g(d['actual'])}) {'ok' if d['holds'] else 'FAILS'}" for d in rep["preconditions"])
    )
    L.append(f"{'necessary (F12)':<58}{'required':>12}{'actual':>12}")
    for d in rep["necessary"]:
        L.append(f"{d['name']:<58}{_g(d['required']):>12}{_g(d['actual']):>12}{'' if d['holds'] else '  FAILS'}")
    L.append("")
    if rep["certified"]:
        ball = rep["ball_check"]
        L.append(
            f"CERTIFIED (min ratio {_g(rep['min_ratio'])}): lambda_q={_g(rep['lambda_q'])} "
            f"eps0={_g(rep['eps0'])} eps_d={_g(rep['eps_d'])} mu={_g(rep['mu'])} "
            f"|q1-qr| <= {_g(rep['q1_error_bound'])}"
        )
        if ball is not None:
            L.append(
                f"ball post-check (F11): V_max / (sup V on mu-ball + sup V_P on R) = "
                f"{_g(ball['ratio'])} {'ok' if ball['ok'] else 'FAILS'}"
            )
    else:
        L.append(f"NOT certified: min ratio {_g(rep['min_ratio'])}; failing: {', '.join(rep['failing'])}")
    if rep.get("configured") is not None:
        cfg_ = rep["configured"]
        L.append(
            f"configured gains: certified={cfg_['certified']} min ratio {_g(cfg_['min_ratio'])}; "
            f"sum log gains found: {_g(rep['sum_log_gains'])}"
        )
    return "\n".join(L)
