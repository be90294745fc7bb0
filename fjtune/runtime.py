"""How this process runs JAX: its CPU device count, float64, whole loops, the persistent
compilation cache.

Nothing here happens on ``import fjtune``: the command line, the benchmarks and the tests call
:func:`configure` first, so that every figure is computed the same way. A library user who
never calls it gets JAX's own defaults (one CPU device, float32 unless asked, no cache);
``fjtune.load`` and ``fjtune.simulate`` still compute in float64 (:func:`float64_scope`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import re
from collections.abc import Callable
from pathlib import Path

from .errors import FjtuneError
from .io import INSTALLED, PACKAGE


def user_cache_dir() -> Path:
    """The user's cache folder for fjtune's compiled programs (XDG_CACHE_HOME, else ~/.cache)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fjtune" / "jax"


# A checkout keeps its compiled programs in its own .cache/jax; an installed fjtune in the
# user's cache folder (never inside site-packages, which may be read-only and is shared).
CACHE_DIR = user_cache_dir() if INSTALLED else PACKAGE.parent / ".cache" / "jax"
CACHE_MAX_BYTES = 2 << 30
_COUNT_FLAG = re.compile(r"--xla_force_host_platform_device_count=(\S*)")
# XLA:CPU runs a while loop as one compiled function, not as a sequence of separately dispatched
# kernels, when it moves fewer bytes per iteration than this backend option says (default 1024).
# The engine's step is ~85-170 kernels whose dispatch, not their arithmetic, is most of a
# small batch's time; 1e9 bytes takes in every loop the engine and the searches run.
WHOLE_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
WHOLE_LOOP_BYTES = 10**9


def cpu_devices(devices: int | None = None) -> int:
    """The CPU device count :func:`configure` asks for.

    XLA:CPU runs one device's program on about one core for arrays this small; one host device
    per core lets every batch be split over the cores (fjtune.sim.shard), with the same numbers.
    ``devices`` if given; else a device count already in XLA_FLAGS, else FJTUNE_CPU_DEVICES
    (1: off), else the cores this process may use.
    """
    if devices is not None:
        if not (isinstance(devices, int) and not isinstance(devices, bool) and devices >= 1):
            raise FjtuneError("devices", devices, "must be an integer >= 1 (or None: one per core)")
        return devices
    flagged = _COUNT_FLAG.search(os.environ.get("XLA_FLAGS", ""))
    if flagged:
        key, n = "XLA_FLAGS", flagged.group(1)
    else:
        key, n = "FJTUNE_CPU_DEVICES", os.environ.get("FJTUNE_CPU_DEVICES", "").strip()
        n = n or str(len(os.sched_getaffinity(0)))
    if not (n.isdigit() and int(n) >= 1):
        raise FjtuneError(key, n, "the CPU device count must be an integer >= 1")
    return int(n)


def _backends_started() -> bool:
    # JAX has no public predicate for this; the device count is fixed once backends exist.
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def wants_whole_loops(on: bool | None = None) -> bool:
    """Whether :func:`configure` asks XLA:CPU to run loops whole: ``on`` if given, else
    FJTUNE_WHOLE_LOOPS (0: off, 1: on; default on)."""
    if on is not None:
        if not isinstance(on, bool):
            raise FjtuneError("whole_loops", on, "must be True, False or None (FJTUNE_WHOLE_LOOPS)")
        return on
    v = os.environ.get("FJTUNE_WHOLE_LOOPS", "1").strip()
    if v not in ("0", "1"):
        raise FjtuneError("FJTUNE_WHOLE_LOOPS", v, "must be 0 (loops as separate kernels) or 1 (whole loops)")
    return v == "1"


_WHOLE_LOOP_FLAG = f"--xla_backend_extra_options={WHOLE_LOOP_OPTION}={WHOLE_LOOP_BYTES}"


def _ask_for_whole_loops(on: bool) -> None:
    # A backend option (a map in XLA's DebugOptions) cannot be given per program: jax.jit's
    # compiler_options take only scalar fields. So it goes into XLA_FLAGS, which XLA reads when
    # JAX starts its backends and JAX hashes into every compilation-cache key. Other backend
    # options already there are the user's: left as they are. Off takes out only our own flag
    # (a child process inherits its parent's XLA_FLAGS).
    flags = os.environ.get("XLA_FLAGS", "").split()
    if on and not any(f.startswith("--xla_backend_extra_options") for f in flags):
        flags.append(_WHOLE_LOOP_FLAG)
    elif not on:
        flags = [f for f in flags if f != _WHOLE_LOOP_FLAG]
    if flags or "XLA_FLAGS" in os.environ:
        os.environ["XLA_FLAGS"] = " ".join(flags)


def configure(
    *,
    devices: int | None = None,
    x64: bool = True,
    cache_dir: str | Path | None = CACHE_DIR,
    whole_loops: bool | None = None,
) -> None:
    """The command line's JAX settings for this process; call it before the first computation.

    ``devices``: XLA CPU devices (:func:`cpu_devices`; None: one per core). They are fixed when
    JAX starts its backends: if that has happened with another count, FjtuneError (the same count
    is fine, so calling this twice is harmless). ``x64``: float64 by default (the observer gains
    are high: k02^2 = 6400 multiplies q2). ``cache_dir``: where compiled programs are kept
    (compiling one closed loop takes 10-60 s and every process would pay it again); the default,
    the repository's ``.cache/jax`` (an installed fjtune: ``~/.cache/fjtune/jax``, under
    XDG_CACHE_HOME if set), yields to JAX_COMPILATION_CACHE_DIR; None leaves the cache be.
    ``whole_loops`` (:func:`wants_whole_loops`; default on): XLA:CPU compiles each while loop, the
    engine's time loop among them, into one function instead of dispatching its ~85-170 kernels
    one by one every step: several times faster for small batches (docs/performance.md, "Whole
    loops"), the same numbers (bit for bit in tests/test_api.py; the shared-delay and
    per-member-delay programs, bit-identical as kernels, then differ by ~1e-16 relative:
    tests/test_engine.py). Like the
    device count it is fixed when JAX starts its backends (set through XLA_FLAGS, so child
    processes inherit it).
    """
    import jax

    n = cpu_devices(devices)
    whole = wants_whole_loops(whole_loops)
    if _backends_started():
        have = len(jax.devices("cpu"))
        if have != n:
            raise FjtuneError(
                "devices",
                n,
                f"JAX already runs with {have} CPU device(s): call fjtune.configure() before the first JAX computation",
            )
    else:
        if devices is not None or not _COUNT_FLAG.search(os.environ.get("XLA_FLAGS", "")):
            jax.config.update("jax_num_cpu_devices", n)
        _ask_for_whole_loops(whole)
    jax.config.update("jax_enable_x64", bool(x64))
    if cache_dir is None:
        return
    if not (cache_dir == CACHE_DIR and os.environ.get("JAX_COMPILATION_CACHE_DIR")):
        if jax.config.jax_compilation_cache_dir != str(cache_dir):  # type: ignore[attr-defined]  # a config option
            jax.config.update("jax_compilation_cache_dir", str(cache_dir))
    # Programs compiling in over 0.5 s are kept (ours, not the many tiny eager ops), whatever their size.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    # A size limit turns on JAX's LRU cache with a file lock around every read and write. Without
    # it entries are written in place, unlocked, and processes sharing the directory (a multirun's
    # jobs, sweep.distributed, the CLI beside a notebook) can read one half-written: a crash in
    # deserialisation, not an error. Our programs are 0.1-1 MB; 2 GiB keeps thousands.
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    _backfill_access_times(Path(jax.config.jax_compilation_cache_dir or cache_dir))  # type: ignore[attr-defined]  # a config option


def _backfill_access_times(path: Path) -> None:
    """The LRU cache reads every entry's ``KEY-atime`` file before each write and fails the write
    (a warning; the program is then never kept) if one is missing, as in a directory filled
    without the size limit (older fjtune, plain JAX): give those entries their file's mtime."""
    if not path.is_dir():
        return
    for entry in path.glob("*-cache"):
        atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
        if not atime.exists():
            try:
                atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
            except OSError:  # a read-only or vanished entry: JAX will say so if it matters
                pass


def float64_scope(dtype):
    """A context in which JAX makes float64 arrays, when ``dtype`` is float64 and x64 is off.

    ``jax.enable_x64`` is JAX's thread-local context manager for the ``jax_enable_x64`` option:
    inside it float64 arrays are made and kept (they stay float64 after it), and nothing global
    changes. With x64 already on (after :func:`configure`), or for float32, it does nothing.
    """
    import jax
    import numpy as np

    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:  # type: ignore[attr-defined]  # a config option
        return jax.enable_x64(True)
    return contextlib.nullcontext()


def host_array(values):
    """``values`` (numpy, or a JAX array) as a JAX array copied from the host, with their dtype:
    ``jnp.asarray`` of a numpy array compiles a small copy program for each new shape, a cost
    paid again in every process, where ``jax.device_put`` of a numpy array compiles none."""
    import jax
    import numpy as np

    return jax.device_put(np.asarray(values))


_MAPS = Path("/proc/self/maps")
_MAP_LIMIT = Path("/proc/sys/vm/max_map_count")


def map_share() -> float:
    """This process's memory maps as a share of the kernel's limit (0 where there is no such
    limit to read: not Linux)."""
    try:
        with _MAPS.open() as f:
            return sum(1 for _ in f) / int(_MAP_LIMIT.read_text())
    except (OSError, ValueError):
        return 0.0


def release_programs_if_crowded(share: float = 1 / 3) -> bool:
    """Drop JAX's loaded programs (``jax.clear_caches()``) once this process holds more than
    ``share`` of Linux's memory-map limit; True if it did.

    XLA:CPU maps every kernel of every loaded program on its own (~150 kernels per closed loop),
    and JAX keeps every program it compiled loaded. A long job that compiles many (a tuning front,
    the report, a test suite) passes vm.max_map_count (65,530 by default) and the next compile
    fails inside LLVM ("Cannot allocate memory", then SIGSEGV). Called between runs by the
    engine; a later call reloads what it needs from the persistent cache or compiles it again.
    """
    if map_share() <= share:
        return False
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
    return True


# ---- stable keys of a program's static parts, the same in every process ----------------------
# The engine's programs are keyed by their static parts (the robot's functions, the settings)
# and the shapes of their inputs; a key that is the same in another process lets that process
# load a traced program instead of tracing it again (fjtune.sim.compiler's trace cache).


class Uncacheable(Exception):
    """A static part with no stable key (a function built in Python, not from a spec)."""


@dataclasses.dataclass(frozen=True)
class Keyed:
    """A function with a key that names what it computes in every process: a robot spec's
    functions carry the hash of the spec's data and their role. Calls go to ``fn``."""

    fn: Callable
    key: str

    def __call__(self, *args, **kwargs):
        return self.fn(*args, **kwargs)


def stable_key(obj) -> str:
    """A text that is equal for equal static parts in any process, or :class:`Uncacheable`.
    Numbers, strings, containers, numpy arrays and dtypes, :class:`Keyed` functions, and
    fjtune's own classes, enums and dataclasses made of those have one; other functions and
    objects have not (a user's controller class: its code is not in :func:`source_digest`)."""
    import enum

    import numpy as np

    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        return repr(obj)
    if isinstance(obj, float):
        return obj.hex()
    if isinstance(obj, Keyed):
        return f"Keyed({obj.key})"
    if isinstance(obj, type):
        if not _ours(obj) and obj.__module__ != "builtins":
            raise Uncacheable(f"{obj.__qualname__} is not fjtune's: its code is not in the key")
        return f"<{obj.__module__}.{obj.__qualname__}>"
    if isinstance(obj, enum.Enum) and _ours(type(obj)):
        return f"{type(obj).__qualname__}.{obj.name}"
    if isinstance(obj, np.dtype):
        return f"dtype({obj.str})"
    if isinstance(obj, np.ndarray):
        return f"ndarray({obj.dtype.str},{obj.shape},{hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()})"
    if isinstance(obj, np.generic):
        return f"{type(obj).__name__}({obj!r})"
    if isinstance(obj, (tuple, list)):
        return f"{type(obj).__name__}({','.join(stable_key(x) for x in obj)})"
    if isinstance(obj, dict):
        return f"dict({','.join(stable_key(k) + ':' + stable_key(v) for k, v in obj.items())})"
    if dataclasses.is_dataclass(obj) and _ours(type(obj)):  # a user's class: its code is not in the key
        fields = ",".join(f"{f.name}={stable_key(getattr(obj, f.name))}" for f in dataclasses.fields(obj))
        return f"{type(obj).__module__}.{type(obj).__qualname__}({fields})"
    raise Uncacheable(f"{type(obj).__qualname__} has no stable key")


def _ours(cls: type) -> bool:
    """A class of fjtune's own, whose code :func:`source_digest` covers."""
    return cls.__module__ == "fjtune" or cls.__module__.startswith("fjtune.")


@functools.cache
def source_digest() -> str:
    """The hash of fjtune's own Python sources: a traced program is only reused by the same code."""
    h = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()
