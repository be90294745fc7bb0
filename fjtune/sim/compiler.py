"""How the engine's programs are compiled: :data:`OPTIONS`, given by :func:`top_level` to the
jits that launch the engine's programs (per program, so nothing global changes for anyone
else's JAX code). The building blocks (:func:`fjtune.sim.forward.run`,
:func:`fjtune.sim.tangent.run`) stay plain jits: JAX takes compile options only from the
outermost jit and refuses them on a nested one, and a user may jit around them.

Why. XLA:CPU's MLIR fusion emitters (its default) regenerate a fused value for every index at
which a fusion reads it, and the sensitivities' tangent step, which slices and re-stacks the
joints of (m, n, B) tangents inside one loop fusion, ran several times slower under them
(measured: docs/performance.md, "The classic emitter"). The option is a CPU field of XLA's
debug options, which other backends do not read.

Compile effort follows the work. LLVM's optimisation level 1 instead of XLA's default compiles
the forward run in about two thirds of the time and runs it about a fifth slower, with the same
bits (measured: docs/performance.md, "Compile effort by the work"); a launch of less than
:data:`QUICK_WORK` member-steps, a few seconds of running, takes the quick program
(:class:`Program`), a longer one the full one. Programs without a time loop (the start's points
and Jacobians) always take the quick one. The sensitivities always take the full one: at level 1
their derivatives round differently (1e-16 relative), and a training batch must give the same
numbers whatever the size of its chunks.

Running each while loop whole, as one function rather than kernel by kernel, is a backend option
(a map field of the debug options, which compiler options cannot set): it is process-wide, in
:func:`fjtune.runtime.configure`.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import math
import os
import pickle
import sys
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path

import jax
from jax import export, monitoring

from .. import runtime

OPTIONS = {"xla_cpu_use_fusion_emitters": False}
QUICK_OPTIONS = {**OPTIONS, "xla_backend_optimization_level": 1}
QUICK_WORK = 2e7  # member-steps (members x time steps) below which a launch compiles quickly


def top_level(fn: Callable, *, options: dict | None = OPTIONS, what: str | None = None, **jit_kwargs) -> Callable:
    """``fn`` (jitted or not) as a top-level jit with ``options`` (default :data:`OPTIONS`;
    None: XLA's defaults); call it only outside other jits. With ``what``, a call that compiles
    for long says so (:class:`Announced`)."""
    jitted = jax.jit(fn, compiler_options=options, **jit_kwargs)
    return jitted if what is None else Announced(jitted, what)


# ---- saying so while a first run of a shape compiles (seconds, silent otherwise) --------------

NOTICE_AFTER_S = 1.0  # a call still compiling after this long is announced
_TRACED = "/jax/core/compile/jaxpr_trace_duration"  # JAX's monitoring events, per compiling thread
_COMPILED = "/jax/core/compile/backend_compile_duration"  # XLA's compile, or a persistent-cache read
_CACHE_HITS = "/jax/compilation_cache/cache_hits"
_seen: dict[int, Counter] = defaultdict(Counter)  # thread id -> events so far


def _on_duration(event: str, duration_secs: float, **_: str | int) -> None:
    if event in (_TRACED, _COMPILED):
        _seen[threading.get_ident()][event] += 1


def _on_event(event: str, **_: str | int) -> None:
    if event == _CACHE_HITS:
        _seen[threading.get_ident()][event] += 1


monitoring.register_event_duration_secs_listener(_on_duration)
monitoring.register_event_listener(_on_event)

# Notices of several threads (the report's parts) must not run into each other's line: the
# notice whose "..." ends stderr's current line, if any; a notice that starts or ends meanwhile
# ends that line first, and the interrupted one then says its time on a line of its own.
_line_lock = threading.Lock()
_line_owner: list[object] = []  # [the notice owning the open line] or []


def _end_open_line() -> None:
    if _line_owner:
        print(file=sys.stderr, flush=True)
        _line_owner.clear()


@contextlib.contextmanager
def compiling_notice(what: str, after: float | None = None):
    """Around a call that may compile: once it has run ``after`` seconds (default
    :data:`NOTICE_AFTER_S`) with a program traced and not yet compiled, print "compiling WHAT
    ..." on stderr, and at the end the seconds it took and whether the persistent cache held
    the program. Nothing is printed for a call that compiled nothing or compiled quickly."""
    after = NOTICE_AFTER_S if after is None else after
    me, done, lock, shown = threading.get_ident(), threading.Event(), threading.Lock(), []
    before, t0 = Counter(_seen[me]), time.perf_counter()

    def watch() -> None:
        while not done.wait(0.05):
            seen = _seen[me]
            if (
                time.perf_counter() - t0 >= after
                and seen[_TRACED] > before[_TRACED]
                and seen[_COMPILED] == before[_COMPILED]
            ):
                with lock, _line_lock:
                    if not done.is_set():
                        _end_open_line()
                        print(f"fjtune: compiling {what} ...", end="", file=sys.stderr, flush=True)
                        _line_owner.append(done)  # this notice's own token
                        shown.append(True)
                return

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        yield
    finally:
        with lock:
            done.set()
        if shown:
            how = (
                "loaded from the compilation cache"
                if _seen[me][_CACHE_HITS] > before[_CACHE_HITS]
                else "the first run of this shape; cached for next time"
            )
            took = f"{time.perf_counter() - t0:.1f} s ({how})"
            with _line_lock:
                if _line_owner and _line_owner[0] is done:  # its own line is still open
                    _line_owner.clear()
                    print(f" {took}", file=sys.stderr, flush=True)
                else:
                    _end_open_line()
                    print(f"fjtune: compiling {what}: {took}", file=sys.stderr, flush=True)


class Announced:
    """A top-level jit whose calls announce a long compile (:func:`compiling_notice`); every
    other attribute (``lower``, ...) is the jit's own."""

    def __init__(self, jitted: Callable, what: str):
        self._jitted, self._what = jitted, what

    def __getattr__(self, name):
        return getattr(self._jitted, name)

    def __call__(self, *args, **kwargs):
        with compiling_notice(self._what):
            return self._jitted(*args, **kwargs)


class Program:
    """One engine program compiled at two efforts, chosen per call by the launch's work
    (member-steps): ``quick`` below :data:`QUICK_WORK`, ``full`` from there. Both give the
    same bits (tests/test_engine.py); only compile time and speed differ.

    A call goes through the trace cache (:class:`TraceCache`) where its static parts have
    stable keys: the program traced once is kept beside the compilation cache and reloaded by
    later processes, which then skip tracing (seconds a program) as the compilation cache lets
    them skip compiling. ``full`` and ``quick`` are the plain jits (``lower``, counts)."""

    def __init__(self, name: str, fn: Callable, *, what: str | None = None, static_argnames=(), **jit_kwargs):
        self.name, self.fn, self.what = name, fn, what
        self.static_argnames = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
        kw: dict = dict(jit_kwargs, static_argnames=self.static_argnames)
        self.full = top_level(fn, what=what, **kw)
        self.quick = top_level(fn, options=QUICK_OPTIONS, what=what, **kw)
        self._signature = inspect.signature(fn)
        self._traced: dict = {}  # (treedef, statics) -> key, or None where a part has no stable key
        self._runners: dict = {}  # (key, quick) -> (jit of the loaded program, output treedef)

    def at(self, work: float) -> Callable:
        """The jit for a launch of ``work`` member-steps."""
        return self.quick if work < QUICK_WORK else self.full

    def __call__(self, *args, work: float = math.inf, **kwargs):
        quick = work < QUICK_WORK
        if not TRACES.enabled():
            return self.at(work)(*args, **kwargs)
        named = self._signature.bind(*args, **kwargs).arguments  # every argument by its name
        statics = {k: named.pop(k) for k in self.static_argnames if k in named}
        leaves, treedef = jax.tree.flatten(named)
        key = TRACES.key(self, treedef, statics, leaves)
        if key is None:
            return self.at(work)(*args, **kwargs)
        with compiling_notice(self.what) if self.what else contextlib.nullcontext():
            runner = TRACES.runner(self, key, treedef, statics, leaves, quick)
            if runner is None:  # export could not carry it
                return self.at(work)(*args, **kwargs)
            call, out_tree = runner
            return jax.tree.unflatten(out_tree, call(*leaves))

    def compiled(self) -> int:
        """Programs compiled (and still loaded) at both efforts, through the trace cache or not."""
        plain = self.full._cache_size() + self.quick._cache_size()  # type: ignore[attr-defined]  # jit's private API
        return plain + sum(r[0]._cache_size() for r in self._runners.values() if r is not None)


class TraceCache:
    """Traced programs kept on disk (``jax.export``'s serialised StableHLO) beside JAX's
    persistent compilation cache, keyed by fjtune's sources, JAX's version, the program's
    static parts and its inputs' shapes, types and placement. A program whose static parts
    have no stable key (:func:`fjtune.runtime.stable_key`: a function written in Python rather
    than read from a spec) is traced as before. Off with ``FJTUNE_TRACE_CACHE=0`` or without a
    compilation cache; the loaded program computes the same bits as the traced one
    (tests/test_traces.py)."""

    FOLDER = "fjtune-traces"

    def enabled(self) -> bool:
        return os.environ.get("FJTUNE_TRACE_CACHE", "1") != "0" and bool(jax.config.jax_compilation_cache_dir)  # type: ignore[attr-defined]  # a config option

    def folder(self) -> Path:
        return Path(jax.config.jax_compilation_cache_dir) / self.FOLDER  # type: ignore[attr-defined]  # a config option

    def key(self, program: Program, treedef, statics: dict, leaves) -> str | None:
        """The key of a call's program, or None where a static part has no stable key."""
        memo = (treedef, tuple(sorted(statics.items())))
        try:
            static = program._traced.get(memo)
        except TypeError:  # an unhashable static part
            return None
        if static is None and memo not in program._traced:
            try:
                static = "|".join(
                    (
                        program.name,
                        runtime.source_digest(),
                        jax.__version__,
                        jax.default_backend(),
                        str(jax.device_count()),
                        str(jax.config.jax_enable_x64),  # type: ignore[attr-defined]  # a config option
                        _treedef_key(treedef),
                        runtime.stable_key(statics),
                    )
                )
            except runtime.Uncacheable:
                static = None
            program._traced[memo] = static
        if static is None:
            return None
        shapes = "|".join(_leaf_key(x) for x in leaves)
        return hashlib.sha256(f"{static}#{shapes}".encode()).hexdigest()[:32]

    def runner(self, program: Program, key: str, treedef, statics: dict, leaves, quick: bool):
        """(the jit of the program stored under ``key``, its output treedef), loaded from the
        folder or traced and stored; None where export cannot carry the program."""
        if (key, quick) in program._runners:
            return program._runners[(key, quick)]
        exported, out_tree = self._load(program, key) or self._trace(program, key, treedef, statics, leaves)
        if exported is None:
            program._runners[(key, quick)] = None  # traced as before from now on, not exported again
            return None
        call = top_level(exported.call, options=QUICK_OPTIONS if quick else OPTIONS)
        program._runners[(key, quick)] = (call, out_tree)
        return call, out_tree

    def _path(self, program: Program, key: str) -> Path:
        return self.folder() / f"{program.name}-{key}.bin"

    def _load(self, program: Program, key: str):
        path = self._path(program, key)
        try:
            blob = path.read_bytes()
            out_tree, serialised = pickle.loads(blob)
            return export.deserialize(serialised), out_tree
        except FileNotFoundError:
            return None
        except Exception:  # a damaged or foreign file: trace again and replace it
            return None

    def _trace(self, program: Program, key: str, treedef, statics: dict, leaves):
        out_tree: list = []

        def flat(*xs):
            out, tree = jax.tree.flatten(program.fn(**jax.tree.unflatten(treedef, xs), **statics))
            out_tree.append(tree)
            return out

        try:
            exported = export.export(jax.jit(flat))(*leaves)
        except Exception:  # something export cannot carry (a host callback): the plain jit
            return None, None
        try:
            blob = pickle.dumps((out_tree[0], exported.serialize()))
            folder = self.folder()
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{key}.{os.getpid()}.{threading.get_ident()}.tmp"
            tmp.write_bytes(blob)
            os.replace(tmp, self._path(program, key))  # whole or not at all, whoever writes it
            self._prune(folder)
        except Exception:  # an unwritable cache folder: this process keeps the program
            pass
        return exported, out_tree[0]

    KEEP = 4000  # stored programs (about 0.2 MB each); the least recently written go first

    def _prune(self, folder: Path) -> None:
        files = list(folder.glob("*.bin"))
        if len(files) > self.KEEP:
            for path in sorted(files, key=lambda p: p.stat().st_mtime)[: len(files) - self.KEEP]:
                path.unlink(missing_ok=True)


def _treedef_key(treedef) -> str:
    """A stable key of a pytree's structure, its static (aux) data included."""
    data = treedef.node_data()
    if data is None:
        return "*"
    kind, aux = data
    children = ",".join(_treedef_key(c) for c in treedef.children())
    return f"{runtime.stable_key(kind)}[{runtime.stable_key(aux)}]({children})"


def _leaf_key(x) -> str:
    """A leaf's shape, dtype, weak type and placement (a Python number: its type)."""
    if isinstance(x, (bool, int, float, complex)):
        return type(x).__name__
    aval = jax.typeof(x)
    sharding = getattr(x, "sharding", None)
    where = "" if sharding is None or not getattr(x, "committed", True) else repr(sharding)
    return f"{aval.str_short(short_dtypes=True)}{'w' if aval.weak_type else ''}@{where}"


TRACES = TraceCache()


_PROGRAMS: dict[str, Program] = {}


def program(name: str, fn: Callable, *, what: str | None = None, **jit_kwargs) -> Program:
    """``fn`` as a :class:`Program` registered under ``name`` (:func:`compiled`); ``what``: as
    :func:`top_level`'s."""
    _PROGRAMS[name] = Program(name, fn, what=what, **jit_kwargs)
    return _PROGRAMS[name]


def compiled() -> dict[str, int]:
    """How many programs each engine program has compiled and keeps loaded in this process,
    by name: the public count tests and benchmarks use to see what a job compiled."""
    return {name: p.compiled() for name, p in _PROGRAMS.items()}
