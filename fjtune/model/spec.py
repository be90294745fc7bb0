"""A robot spec (YAML) -> :class:`Robot`: every key checked, every expression parsed safely.

``load_robot("two_link")`` reads the shipped ``conf/robot/two_link.yaml``; a value with a ``/``
or ending in ``.yaml``/``.yml`` is a path to a user's file. Specs are cached per resolved path
and modification time, so every caller of one file gets one Robot (one Plant: one compiled
program per shape) until the file changes. The format is documented in docs/robots.md.

Bad input is one :class:`FjtuneError` naming ``robot[NAME].<key path>`` (the unknown key, the
wrong length, the refused expression, a non-positive-definite inertia at the nominal
parameters, a stiffness or motor inertia <= 0).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import keyword
import math
import re
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import NoReturn

import jax
import jax.numpy as jnp
import numpy as np

from .. import fusion
from ..errors import FjtuneError
from ..io import shipped
from ..runtime import Keyed, float64_scope
from .expr import Expr, affine_in, parse
from .plant import Friction, Plant
from .robots import Robot

TOP_KEYS = (
    "name",
    "source",
    "n",
    "parameters",
    "joints",
    "links",
    "delayed",
    "disturbance",
    "friction",
    "square_wave_freq",
    "workspace",
    "h_bounds",
    "controller_model",
)
PARAM_KEYS = ("nominal", "amp", "freq", "phase")
JOINT_KEYS = ("stiffness", "motor_inertia", "damping")
FRICTION_SIDES = ("link", "motor")  # on q1' (eq. 1) and on the motor's q2' (eq. 2)
FRICTION_KEYS = ("coulomb", "viscous", "width")  # Fc tanh(v / width) + Fv v
B_NAMES = ("B11", "B12", "B21", "B22", "B23", "B24")  # the A6 bound functions, in HBounds' order
_NAME = re.compile(r"[a-z0-9_]+")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_STATE = re.compile(r"(q|qd|th|thd|x)[0-9]+")  # reserved at every n: state names, the A6 ranges
RESERVED = frozenset({"sw", "pi", "t"})


def conf_dir() -> Path:
    """The directory of fjtune's shipped configs (``conf/``): the one place that says where
    (a checkout's conf/, or the copy inside an installed wheel: :func:`fjtune.io.shipped`)."""
    return shipped("conf")


def robot_dir() -> Path:
    return conf_dir() / "robot"


def shipped_robots() -> tuple[str, ...]:
    """The names of the robots shipped in ``conf/robot/``."""
    return tuple(sorted(p.stem for p in robot_dir().glob("*.yaml")))


def is_path(name_or_path: str) -> bool:
    """Whether ``plant.robot`` names a file rather than a shipped robot."""
    s = str(name_or_path)
    return "/" in s or s.endswith((".yaml", ".yml"))


def _allowed_robots() -> str:
    return f"one of {', '.join(shipped_robots())}, or a path to a robot spec (.yaml; see docs/robots.md)"


def resolve(name_or_path, key: str = "plant.robot") -> Path:
    """The spec file of a shipped robot's name or of a path (FjtuneError under ``key`` if none)."""
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path):
        raise FjtuneError(key, name_or_path, _allowed_robots())
    if isinstance(name_or_path, Path) or is_path(name_or_path):
        path = Path(name_or_path).expanduser()
        if not path.is_file():
            raise FjtuneError(key, str(name_or_path), f"no such file; {_allowed_robots()}")
        return path.resolve()
    path = robot_dir() / f"{name_or_path}.yaml"
    if not _NAME.fullmatch(str(name_or_path)) or not path.is_file():
        raise FjtuneError(key, name_or_path, f"unknown robot; {_allowed_robots()}")
    return path


_cache: dict[tuple[str, int], Robot] = {}
_lock = threading.Lock()


def load_robot(name_or_path, key: str = "plant.robot") -> Robot:
    """The Robot of a shipped name (``conf/robot/NAME.yaml``) or of a spec file's path; a Robot
    is returned as it is. Cached per (resolved path, mtime)."""
    if isinstance(name_or_path, Robot):
        return name_or_path
    path = resolve(name_or_path, key)
    stamp = (str(path), path.stat().st_mtime_ns)
    with _lock:
        if stamp in _cache:
            return _cache[stamp]
        label = path.stem if _NAME.fullmatch(path.stem) else "spec"
        data = read_yaml(path, f"robot[{label}]")
        robot = robot_from_spec(data, label=label, path=str(path))
        if not is_path(str(name_or_path)) and robot.name != name_or_path:
            raise FjtuneError(f"robot[{robot.name}].name", robot.name, f"must be {name_or_path!r}, the file's name")
        _cache[stamp] = robot
        return robot


def read_yaml(path: Path, key: str):
    """A YAML file's data (safe loading: no Python objects), duplicate keys refused."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def mapping(loader, node, deep=False):
        seen = set()
        for k, _ in node.value:
            name = loader.construct_object(k, deep=deep)
            if name in seen:
                raise FjtuneError(f"{key}.{name}", "twice", f"a key may appear once (line {k.start_mark.line + 1})")
            seen.add(name)
        return dict(loader.construct_pairs(node, deep=deep))

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    try:
        return yaml.load(path.read_text(), Loader=Loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise FjtuneError(key, str(path), f"is not valid YAML{where}: {getattr(e, 'problem', None) or e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FjtuneError(key, str(path), f"cannot be read: {e}") from None


class ShippedRobots(Mapping):
    """The shipped robots by name, each loaded on first use (``ROBOTS``)."""

    def __getitem__(self, name: str) -> Robot:
        if name not in shipped_robots():
            raise KeyError(name)
        return load_robot(name)

    def __iter__(self) -> Iterator[str]:
        return iter(shipped_robots())

    def __len__(self) -> int:
        return len(shipped_robots())


# ---- the spec ------------------------------------------------------------------------------


class _Spec:
    """One spec being read: its error keys and its names."""

    def __init__(self, data, label: str):
        self.label = label
        if not isinstance(data, dict):
            raise FjtuneError(f"robot[{label}]", type(data).__name__, "must be a mapping of keys (see docs/robots.md)")
        name = data.get("name")
        if isinstance(name, str) and _NAME.fullmatch(name):
            self.label = name
        self.data = data

    def key(self, path: str) -> str:
        return f"robot[{self.label}].{path}" if path else f"robot[{self.label}]"

    def fail(self, path: str, value, allowed: str) -> NoReturn:
        raise FjtuneError(self.key(path), value, allowed)

    def keys(self, path: str, d, allowed, required=()):
        """``d`` as a dict with only ``allowed`` keys and every ``required`` one."""
        if not isinstance(d, dict):
            self.fail(path, d, f"must be a mapping with keys {', '.join(allowed)}")
        for k in d:
            if k not in allowed:
                self.fail(f"{path}.{k}" if path else str(k), d[k], f"unknown key; allowed: {', '.join(allowed)}")
        for k in required:
            if k not in d:
                self.fail(f"{path}.{k}" if path else k, None, "missing (required)")
        return d

    def number(self, path: str, v, *, positive=False, nonnegative=False) -> float:
        """A finite number (a YAML number, or a constant expression such as ``pi/2``)."""
        e = parse(v, self.key(path), ())
        if e.value is None:
            self.fail(path, v, "must be a number")
        x = float(e.value)
        if positive and not x > 0:
            self.fail(path, v, "must be > 0")
        if nonnegative and not x >= 0:
            self.fail(path, v, "must be >= 0")
        return x

    def list_of(self, path: str, v, length: int, what: str) -> list:
        if not isinstance(v, list) or len(v) != length:
            got = f"a list of {len(v)}" if isinstance(v, list) else type(v).__name__
            self.fail(path, v if not isinstance(v, list) else got, f"must be a list of {length} {what}")
        return v

    def exprs(self, path: str, v, length: int, names, where: str, signs=frozenset()) -> list[Expr]:
        v = self.list_of(path, v, length, "expressions")
        return [parse(x, self.key(f"{path}[{i}]"), names, signs=signs, where=where) for i, x in enumerate(v)]


def _identifier(spec: _Spec, path: str, name) -> str:
    if not (isinstance(name, str) and _IDENT.fullmatch(name)) or keyword.iskeyword(name):
        spec.fail(path, name, "must be a name of letters, digits and _ (not starting with a digit)")
    from .expr import FUNCTIONS

    if _STATE.fullmatch(name) or name in RESERVED or name in FUNCTIONS:
        spec.fail(path, name, "is reserved (q1.., qd1.., th1.., thd1.., x1.., sw, pi, t and the functions' names)")
    return name


def robot_from_spec(data, label: str = "spec", path: str = "") -> Robot:
    """The Robot a spec's data (the YAML's mapping) defines, validated."""
    with float64_scope("float64"):
        return _robot(_Spec(data, label), path)


def _robot(spec: _Spec, path: str) -> Robot:
    d = spec.keys("", spec.data, TOP_KEYS, required=("name", "source", "n", "parameters", "joints", "links"))
    name = d["name"]
    if not (isinstance(name, str) and _NAME.fullmatch(name)):
        spec.fail("name", name, "must be lower-case letters, digits and _")
    if not (isinstance(d["source"], str) and d["source"].strip()):
        spec.fail("source", d["source"], "must say where the numbers come from (a citation)")
    n = d["n"]
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 32:
        spec.fail("n", n, "must be the number of joints, an integer in 1..32")

    # parameters: ordered, theta's order
    params = d["parameters"]
    if not isinstance(params, dict) or not params:
        spec.fail(
            "parameters", params, "must be a mapping of parameter names to numbers or {nominal, amp, freq, phase}"
        )
    pnames, nominal, amp, freq, phase = [], [], [], [], []
    for pname, v in params.items():
        where = f"parameters.{pname}"
        pnames.append(_identifier(spec, where, pname))
        if isinstance(v, dict):
            spec.keys(where, v, PARAM_KEYS, required=("nominal",))
            nominal.append(spec.number(f"{where}.nominal", v["nominal"]))
            amp.append(spec.number(f"{where}.amp", v.get("amp", 0.0)))
            freq.append(spec.number(f"{where}.freq", v.get("freq", 0.0)))
            phase.append(spec.number(f"{where}.phase", v.get("phase", 0.0)))
        else:
            nominal.append(spec.number(where, v))
            amp.append(0.0)
            freq.append(0.0)
            phase.append(0.0)
    P = frozenset(pnames)
    index = {p: j for j, p in enumerate(pnames)}

    # disturbance coefficients: ordered, dist_coef's order
    dist = d.get("disturbance")
    coef_names, coefs = [], []
    if dist is not None:
        spec.keys("disturbance", dist, ("coefficients", "d1", "d2"))
        cs = dist.get("coefficients") or {}
        if not isinstance(cs, dict):
            spec.fail("disturbance.coefficients", cs, "must be a mapping of coefficient names to numbers")
        for cname, v in cs.items():
            where = f"disturbance.coefficients.{cname}"
            if _identifier(spec, where, cname) in P:
                spec.fail(where, cname, "is a parameter's name already")
            coef_names.append(cname)
            coefs.append(spec.number(where, v))
    C = {c: k for k, c in enumerate(coef_names)}

    qs = [f"q{i + 1}" for i in range(n)]
    qds = [f"qd{i + 1}" for i in range(n)]
    ths = [f"th{i + 1}" for i in range(n)]
    thds = [f"thd{i + 1}" for i in range(n)]

    # joints
    joints = spec.keys("joints", d["joints"], JOINT_KEYS, required=JOINT_KEYS)
    jw = "joints may use the parameters"
    K, J, B = (spec.exprs(f"joints.{k}", joints[k], n, P, jw) for k in JOINT_KEYS)

    # links
    links = d["links"]
    spec.keys("links", links, ("inertia", "gravity", "chain"))
    lw = "links may use q1.. and the parameters"
    chain = "chain" in links
    if chain:
        if "inertia" in links or "gravity" in links:
            spec.fail("links", sorted(links), "give either {inertia, gravity} or {chain}, not both")
    else:
        if "inertia" not in links or "gravity" not in links:
            spec.fail("links", sorted(links), "give both inertia and gravity (or a chain)")
        rows = spec.list_of("links.inertia", links["inertia"], n, "rows")
        M = [spec.exprs(f"links.inertia[{i}]", r, n, P | set(qs), lw) for i, r in enumerate(rows)]
        G = spec.exprs("links.gravity", links["gravity"], n, P | set(qs), lw)

    # delayed terms
    delayed = d.get("delayed") or {}
    spec.keys("delayed", delayed, ("h1", "h2"))
    h1 = (
        spec.exprs("delayed.h1", delayed["h1"], n, set(qs + qds), "h1 may use q1.., qd1.. at t - tau1")
        if "h1" in delayed
        else None
    )
    h2 = (
        spec.exprs(
            "delayed.h2",
            delayed["h2"],
            n,
            set(qs + qds + ths + thds),
            "h2 may use q1.., qd1.., th1.., thd1.. at t - tau2",
        )
        if "h2" in delayed
        else None
    )

    # disturbances, affine in the switching inputs
    dw = "d1, d2 may use qd1.., thd1.., sign(qd1).., sign(thd1).., sw and the coefficients (no parameters)"
    dnames, signs = set(qds + thds + ["sw"]) | set(C), frozenset(qds + thds)
    switches = [f"sign({v})" for v in qds + thds] + ["sw"]
    ds: list[list[Expr] | None] = []
    for k in ("d1", "d2"):
        if dist is None or k not in dist:
            ds.append(None)
            continue
        es = spec.exprs(f"disturbance.{k}", dist[k], n, dnames, dw, signs=signs)
        for i, e in enumerate(es):
            if set(switches) & e.names and not affine_in(e, switches):
                spec.fail(
                    f"disturbance.{k}[{i}]",
                    e.text,
                    "must be affine in sign(qd..), sign(thd..) and sw (the switch placement needs it)",
                )
        ds.append(es)

    friction = _friction_exprs(spec, d.get("friction"), n, P)

    sw_freq = spec.number("square_wave_freq", d.get("square_wave_freq", 2.0), positive=True)

    workspace = d.get("workspace")
    if workspace is None:
        workspace = [[-math.pi, math.pi]] * n
    ws = []
    for i, r in enumerate(spec.list_of("workspace", workspace, n, "[lo, hi] joint ranges")):
        r = spec.list_of(f"workspace[{i}]", r, 2, "numbers [lo, hi]")
        lo, hi = (spec.number(f"workspace[{i}][{j}]", x) for j, x in enumerate(r))
        if not lo < hi:
            spec.fail(f"workspace[{i}]", r, "must be [lo, hi] with lo < hi")
        ws.append((lo, hi))

    hb = d.get("h_bounds")
    h_bounds = None
    if hb is not None:
        spec.keys("h_bounds", hb, B_NAMES, required=B_NAMES)
        xs = ("x1", "x2", "x3", "x4")
        h_bounds = tuple(
            _range_fn(
                parse(hb[b], spec.key(f"h_bounds.{b}"), xs, where="the A6 bounds may use the state ranges x1 x2 x3 x4")
            )
            for b in B_NAMES
        )

    overrides = {}
    cm = d.get("controller_model")
    if cm is not None:
        spec.keys("controller_model", cm, ("parameters",))
        ps = cm.get("parameters") or {}
        if not isinstance(ps, dict):
            spec.fail("controller_model.parameters", ps, "must be a mapping of parameter names to numbers")
        for pname, v in ps.items():
            if pname not in index:
                spec.fail(f"controller_model.parameters.{pname}", v, f"unknown parameter; one of {' '.join(pnames)}")
            overrides[pname] = spec.number(f"controller_model.parameters.{pname}", v)

    def plant(fixed):
        """The Plant with the parameters in ``fixed`` held at those values (the controller's model)."""
        bind = _binder(index, fixed)
        inertia, gravity, bias, inverse = (
            _chain_fns(_chain(spec, links["chain"], n, P, index, fixed))
            if chain
            else (_matrix_fn(M, qs, bind), _vector_fn(G, qs, bind), None, None)
        )
        pl = Plant(
            n=n,
            param_names=tuple(pnames),
            inertia=inertia,
            gravity=gravity,
            stiffness=_joint_fn(K, bind),
            actuator_inertia=_joint_fn(J, bind),
            damping=_joint_fn(B, bind),
            h1=_delayed_fn(h1, (qs, qds)),
            h2=_delayed_fn(h2, (qs, qds, ths, thds)),
            d1=_dist_fn(ds[0], qds, thds, C),
            d2=_dist_fn(ds[1], qds, thds, C),
            square_wave_freq=sw_freq,
            friction=_friction_fn(friction, bind),
            bias=bias,
            inverse_dynamics=inverse,
        )
        return _keyed(pl, f"{_data_hash(spec.data)}:{sorted(fixed.items())!r}")

    def numeric(fixed, pl):
        """The functions the checks evaluate, in numpy (a chain's in one compiled JAX program)."""
        bind = _binder(index, fixed, numpy=True)
        if chain:
            links_fn = jax.jit(lambda q, th: (pl.inertia(q, th), pl.gravity(q, th)))
            inertia, gravity = (lambda q, th: links_fn(q, th)[0]), (lambda q, th: links_fn(q, th)[1])
        else:
            inertia, gravity = _matrix_fn(M, qs, bind, NUMPY), _vector_fn(G, qs, bind, NUMPY)
        return {
            "inertia": inertia,
            "gravity": gravity,
            "stiffness": _joint_fn(K, bind, NUMPY),
            "actuator_inertia": _joint_fn(J, bind, NUMPY),
            "damping": _joint_fn(B, bind, NUMPY),
            "friction": _friction_fn(friction, bind, NUMPY),
        }

    pl = plant({})
    theta0 = tuple(nominal)
    link_key = "links.chain" if chain else "links.inertia"
    fns = numeric({}, pl)
    _check_nominal(spec, fns, np.asarray(theta0), ws, link_key, "")
    _check_friction(spec, fns["friction"], np.asarray(theta0))
    _refuse_sticking_signs(spec, ds, qds, thds, dict(zip(coef_names, coefs)), fns, theta0, ws)
    ctrl, ctrl_theta0 = None, None
    if overrides:
        ctrl = plant(overrides)
        ctrl_theta0 = tuple(overrides.get(p, x) for p, x in zip(pnames, nominal))
        _check_nominal(spec, numeric(overrides, ctrl), np.asarray(theta0), ws, link_key, "the controller's model: ")
    return Robot(
        name=name,
        plant=pl,
        theta0=theta0,
        pert_amp=tuple(amp),
        pert_freq=tuple(freq),
        pert_phase=tuple(phase),
        dist_coef=tuple(coefs),
        source=d["source"].strip(),
        h_bounds=h_bounds,
        workspace=tuple(ws),
        controller_plant=ctrl,
        controller_theta0=ctrl_theta0,
        path=path,
    )


# ---- the plant's functions from expressions --------------------------------------------------


def _binder(index: Mapping[str, int], fixed: Mapping[str, float], numpy: bool = False) -> Callable:
    """``bind(theta, names) -> {name: theta[j]}`` for the parameters among ``names``. A parameter
    in ``fixed`` is that number instead, times a 1 XLA cannot fold (a folded constant lets XLA
    rewrite x / K as x * (1/K): a model equal to the plant's would not give its numbers to the bit)."""

    def value(p, theta, j):
        if p not in fixed:
            return theta[j]
        return fixed[p] if numpy else fixed[p] * fusion.runtime_one(theta[j])

    def bind(theta, names):
        return {p: value(p, theta, j) for p, j in index.items() if p in names}

    return bind


def _used(exprs) -> frozenset[str]:
    return frozenset().union(*(e.names for e in exprs))


class _Backend:
    """The array module the plant's functions are built with: jnp (the engine's, with
    :mod:`.trig`'s sin and cos) or numpy (the checks at load, which then compile nothing)."""

    def __init__(self, xp, numpy: bool):
        self.xp, self.numpy = xp, numpy

    def ev(self, e: Expr, env):
        return e.np_fn(env) if self.numpy else e(env)

    def batch(self, *arrays):
        """(the broadcast trailing batch shape, the dtype) of vector arguments (n, *batch)."""
        return np.broadcast_shapes(*(np.shape(a)[1:] for a in arrays)), self.xp.result_type(*arrays)

    def stack(self, values, shape, dtype):
        """Entries broadcast to one batch shape (a constant entry too), stacked on a leading axis."""
        xp = self.xp
        full = [
            xp.broadcast_to(xp.asarray(v, dtype), shape)
            if isinstance(v, (int, float))
            else v
            if np.shape(v) == shape
            else xp.broadcast_to(v, shape)
            for v in values
        ]
        return xp.stack(full)


JAX, NUMPY = _Backend(jnp, False), _Backend(np, True)


def _state_env(names_used, groups):
    """{q1: q[0], ...} for the names used, from (names, array) pairs."""
    return {nm: arr[i] for names, arr in groups for i, nm in enumerate(names) if nm in names_used}


def _data_hash(data) -> str:
    """The hash of a spec's data (YAML's plain values), the same in every process."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=repr).encode()).hexdigest()


def _keyed(obj, key: str):
    """The plant (or a part of it, as its friction) with each function named by ``key`` and
    its role: the engine's trace cache knows a spec's functions across processes by their
    spec, not by their identity."""
    parts: dict = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if callable(v):
            parts[f.name] = Keyed(v, f"{key}:{f.name}")
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            parts[f.name] = _keyed(v, f"{key}:{f.name}")
    return dataclasses.replace(obj, **parts)


def _matrix_fn(M, qs, bind, be=JAX):
    used = _used(e for row in M for e in row)

    def inertia(q, theta):
        env = {**bind(theta, used), **_state_env(used, [(qs, q)])}
        shape, dtype = be.batch(q, theta)
        return be.xp.stack([be.stack([be.ev(e, env) for e in row], shape, dtype) for row in M])

    return inertia


def _vector_fn(G, qs, bind, be=JAX):
    used = _used(G)

    def gravity(q, theta):
        env = {**bind(theta, used), **_state_env(used, [(qs, q)])}
        shape, dtype = be.batch(q, theta)
        return be.stack([be.ev(e, env) for e in G], shape, dtype)

    return gravity


def _joint_fn(exprs, bind, be=JAX):
    used = _used(exprs)

    def diagonal(theta):
        env = bind(theta, used)
        shape, dtype = be.batch(theta)
        return be.stack([be.ev(e, env) for e in exprs], shape, dtype)

    return diagonal


def _delayed_fn(exprs, names):
    if exprs is None:
        return lambda q1, *rest: jnp.zeros_like(q1)
    used = _used(exprs)

    def h(*states):
        env = _state_env(used, list(zip(names, states)))
        shape, dtype = JAX.batch(*states)
        return JAX.stack([e(env) for e in exprs], shape, dtype)

    return h


def _dist_fn(exprs, qds, thds, coef_index):
    if exprs is None:
        return lambda q1d, *rest: jnp.zeros_like(q1d)
    used = _used(exprs)
    signs = ([f"sign({v})" for v in qds], [f"sign({v})" for v in thds])

    def dist(q1d, q2d, s1, s2, sw, c):
        env = _state_env(used, [(qds, q1d), (thds, q2d), (signs[0], s1), (signs[1], s2)])
        env.update({k: c[j] for k, j in coef_index.items() if k in used})
        if "sw" in used:
            env["sw"] = sw
        shape = np.broadcast_shapes(*(np.shape(a)[1:] for a in (q1d, q2d, s1, s2, c)), np.shape(sw))
        return JAX.stack([e(env) for e in exprs], shape, jnp.result_type(q1d, q2d))

    return dist


def _friction_exprs(spec: _Spec, fr, n: int, P) -> dict[str, list[list[Expr]]]:
    """``friction``: per side, the expressions [coulomb, viscous, width] (n each; viscous and
    coulomb default to 0, a width is required with a Coulomb term)."""
    if fr is None:
        return {}
    spec.keys("friction", fr, FRICTION_SIDES)
    if not fr:
        spec.fail("friction", fr, "give link and/or motor: {coulomb, viscous, width}")
    where = "friction may use the parameters"
    out = {}
    for side in FRICTION_SIDES:
        if side not in fr:
            continue
        f = spec.keys(f"friction.{side}", fr[side], FRICTION_KEYS)
        if "coulomb" in f and "width" not in f:
            spec.fail(
                f"friction.{side}.width",
                None,
                "missing: the velocity scale (rad/s) of the smooth Coulomb term coulomb * tanh(v / width)",
            )
        defaults = {"coulomb": [0.0] * n, "viscous": [0.0] * n, "width": [1.0] * n}
        out[side] = [spec.exprs(f"friction.{side}.{k}", f.get(k, defaults[k]), n, P, where) for k in FRICTION_KEYS]
    return out


def _friction_fn(friction, bind, be=JAX) -> Friction | None:
    """The plant's :class:`Friction` of :func:`_friction_exprs`' expressions (None if none)."""
    if not friction:
        return None

    def side(exprs):
        if exprs is None:
            return None
        fns = [_joint_fn(e, bind, be) for e in exprs]
        return lambda theta: be.xp.stack([f(theta) for f in fns])

    return Friction(link=side(friction.get("link")), motor=side(friction.get("motor")))


def _check_friction(spec: _Spec, friction: Friction | None, theta0) -> None:
    """Coulomb and viscous coefficients >= 0 and widths > 0 (finite) at the nominal parameters."""
    if friction is None:
        return
    for side in FRICTION_SIDES:
        fn = getattr(friction, side)
        if fn is None:
            continue
        with np.errstate(all="ignore"):
            v = np.asarray(fn(np.asarray(theta0, float)), float)
        for r, (k, need) in enumerate(zip(FRICTION_KEYS, (">= 0", ">= 0", "> 0"))):
            ok = np.isfinite(v[r]) & ((v[r] > 0) if k == "width" else (v[r] >= 0))
            if not ok.all():
                i = int(np.flatnonzero(~ok)[0])
                spec.fail(
                    f"friction.{side}.{k}[{i}]", float(v[r][i]), f"must be finite and {need} at the nominal parameters"
                )


def _refuse_sticking_signs(spec: _Spec, ds, qds, thds, coefs, fns, theta0, ws) -> None:
    """Refuse a sign(qd_j) or sign(thd_j) term of d1, d2 that opposes joint j's motion at rest.

    Such a surface attracts (the joint sticks): the switch placement handles only surfaces
    crossed transversally, and a fixed step chatters across this one. At rest (velocities and
    sw 0) the jump of q_j'' that sign(qd_j) makes is (M^-1 c)_j, c the column of its
    coefficients in d1 (checked over the workspace sample at the nominal parameters); that of
    thd_j'' is d2[j]'s coefficient over J_j > 0."""
    names = [f"sign({v})" for v in qds + thds]

    def value(e: Expr, on: str | None) -> float:
        env = {**dict.fromkeys(qds + thds + ["sw"], 0.0), **coefs, **dict.fromkeys(names, 0.0)}
        if on is not None:
            env[on] = 1.0
        return float(np.asarray(e.np_fn({k: v for k, v in env.items() if k in e.names}), float))

    def coefficients(es, sign: str):
        return np.array([value(e, sign) - value(e, None) if sign in e.names else 0.0 for e in es])

    advice = (
        "opposes the motion (friction: the joint sticks, which the switch placement cannot follow); "
        "give it as friction.{} (smooth, docs/robots.md)"
    )
    d1, d2 = ds
    if d1 is not None and any(nm in e.names for e in d1 for nm in names):
        qs = workspace_sample(ws)
        Minv = np.linalg.inv(np.moveaxis(np.asarray(fns["inertia"](qs.T, np.asarray(theta0, float)), float), -1, 0))
        for j, v in enumerate(qds):
            c = coefficients(d1, f"sign({v})")
            if np.any(c) and np.min(Minv[:, j, :] @ c) < 0:
                spec.fail(f"disturbance.d1[{j}]", d1[j].text, f"sign({v}) " + advice.format("link"))
    if d2 is not None:
        for j, v in enumerate(thds):
            if coefficients(d2, f"sign({v})")[j] < 0:
                spec.fail(f"disturbance.d2[{j}]", d2[j].text, f"sign({v}) " + advice.format("motor"))


def _range_fn(e: Expr):
    """An A6 bound function B(x1, x2, x3, x4) of one expression."""

    def bound(x1, x2, x3, x4):
        env = {k: v for k, v in zip(("x1", "x2", "x3", "x4"), (x1, x2, x3, x4)) if k in e.names}
        out = e(env)
        shape = np.broadcast_shapes(*(jnp.shape(x) for x in (x1, x2, x3, x4)))
        return jnp.broadcast_to(jnp.asarray(out, jnp.result_type(x1, float)), shape)

    return bound


# ---- the chain (links.chain) --------------------------------------------------------------


def _chain(spec: _Spec, c, n: int, P, index, fixed):
    """``links.chain`` as :class:`fjtune.model.chain.Chain`: every number a float or a function of
    theta."""
    from .chain import Chain, ChainJoint

    spec.keys("links.chain", c, ("gravity", "joints"), required=("joints",))
    bind = _binder(index, fixed)
    where = "a chain's numbers may use the parameters"

    def num(path, v):
        e = parse(v, spec.key(path), P, where=where)
        if e.value is not None:
            return float(e.value)
        return _theta_fn(e, bind, e.names)

    def nums(path, v, length):
        return tuple(num(f"{path}[{i}]", x) for i, x in enumerate(spec.list_of(path, v, length, "numbers")))

    gravity = nums("links.chain.gravity", c.get("gravity", [0.0, 0.0, -9.81]), 3)
    js = spec.list_of("links.chain.joints", c["joints"], n, "joints (base to tip, one per joint)")
    joints = []
    for i, j in enumerate(js):
        path = f"links.chain.joints[{i}]"
        spec.keys(path, j, ("origin", "dh", "axis", "link"), required=("link",))
        link = spec.keys(f"{path}.link", j["link"], ("mass", "com", "inertia"), required=("mass",))
        kw = {"mass": num(f"{path}.link.mass", link["mass"])}
        if "com" in link:
            kw["com"] = nums(f"{path}.link.com", link["com"], 3)
        if "inertia" in link:
            kw["inertia"] = nums(f"{path}.link.inertia", link["inertia"], 6)
        if "dh" in j:
            if "origin" in j or "axis" in j:
                spec.fail(path, sorted(j), "dh replaces origin and axis (a DH joint turns about its z axis)")
            dh = spec.keys(f"{path}.dh", j["dh"], ("a", "alpha", "d", "offset"))
            kw["dh"] = tuple(num(f"{path}.dh.{k}", dh.get(k, 0.0)) for k in ("a", "alpha", "d", "offset"))
        else:
            if "origin" in j:
                o = spec.keys(f"{path}.origin", j["origin"], ("xyz", "rpy"))
                kw["xyz"] = nums(f"{path}.origin.xyz", o.get("xyz", [0.0, 0.0, 0.0]), 3)
                kw["rpy"] = nums(f"{path}.origin.rpy", o.get("rpy", [0.0, 0.0, 0.0]), 3)
            if "axis" in j:
                kw["axis"] = nums(f"{path}.axis", j["axis"], 3)
        try:
            joints.append(ChainJoint(**kw))
        except ValueError as e:
            spec.fail(path, j, str(e))
    return Chain(joints=tuple(joints), gravity=gravity)


def _theta_fn(e: Expr, bind, used):
    return lambda theta: e(bind(theta, used))


def _chain_fns(chain):
    """M, G, C q' + G and the inverse dynamics of a chain, by Newton-Euler."""
    from .chain import chain_newton_euler

    return chain_newton_euler(chain)


# ---- checks at the nominal parameters -------------------------------------------------------


def workspace_sample(ws, points: int = 7, random: int = 512) -> np.ndarray:
    """Configurations (N, n) over the workspace: a product grid of ``points`` per joint (ends
    included) for n <= 3, else ``random`` uniform draws (a fixed seed) and the box's centre."""
    lo, hi = np.array(ws).T
    n = len(ws)
    if n <= 3:
        return np.array(list(itertools.product(*(np.linspace(a, b, points) for a, b in ws))))
    rng = np.random.default_rng(0)
    return np.vstack([0.5 * (lo + hi), lo + (hi - lo) * rng.random((random, n))])


def _check_nominal(spec: _Spec, fns, theta0, ws, key: str, what: str) -> None:
    """K > 0, J > 0, B >= 0 and M symmetric positive definite at the nominal parameters, over a
    sample of the workspace; G finite there. ``fns``: the plant's functions by name."""
    with np.errstate(all="ignore"):  # a NaN or an overflow is reported as such
        _check_values(spec, fns, theta0, ws, key, what)


def _check_values(spec: _Spec, fns, theta0, ws, key: str, what: str) -> None:
    th = np.asarray(theta0, float)
    for jkey, fn, ok, need in (
        ("joints.stiffness", fns["stiffness"], lambda v: v > 0, "> 0"),
        ("joints.motor_inertia", fns["actuator_inertia"], lambda v: v > 0, "> 0"),
        ("joints.damping", fns["damping"], lambda v: v >= 0, ">= 0"),
    ):
        v = np.asarray(fn(th), float)
        bad = np.flatnonzero(~(np.isfinite(v) & ok(v)))
        if bad.size:
            i = int(bad[0])
            spec.fail(f"{jkey}[{i}]", float(v[i]), f"{what}must be finite and {need} at the nominal parameters")
    qs = workspace_sample(ws)
    M = np.moveaxis(np.asarray(fns["inertia"](qs.T, th), float), -1, 0)  # (N, n, n)
    G = np.asarray(fns["gravity"](qs.T, th), float)
    if not np.all(np.isfinite(M)):
        k = int(np.flatnonzero(~np.isfinite(M).all(axis=(1, 2)))[0])
        spec.fail(key, f"not finite at q = {qs[k].round(4).tolist()}", f"{what}M(q) must be finite over the workspace")
    asym = np.abs(M - np.swapaxes(M, 1, 2)).max(axis=(1, 2))
    if np.any(asym > 1e-12 * np.maximum(1.0, np.abs(M).max(axis=(1, 2)))):
        k = int(np.argmax(asym))
        spec.fail(key, f"M - M^T = {asym[k]:.3g} at q = {qs[k].round(4).tolist()}", f"{what}M(q) must be symmetric")
    eig = np.linalg.eigvalsh(M).min(axis=1)
    if not np.all(eig > 0):
        k = int(np.argmin(eig))
        spec.fail(
            key,
            f"lambda_min = {eig[k]:.3g} at q = {qs[k].round(4).tolist()}",
            f"{what}M(q) must be positive definite at the nominal parameters over the workspace",
        )
    if not np.all(np.isfinite(G)):
        k = int(np.flatnonzero(~np.isfinite(G).all(axis=0))[0])
        spec.fail(
            key.replace("inertia", "gravity"),
            f"not finite at q = {qs[k].round(4).tolist()}",
            f"{what}G(q) must be finite",
        )
