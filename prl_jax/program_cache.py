"""Programs kept on disk under prl_jax's own key, so a later process skips tracing.

JAX's persistent compilation cache (``prl_jax.compilation_cache``) skips XLA's compile,
but its key is the lowered program: a hit still traces and lowers the trainer, which for
a small run costs more than the compile it saves (``fo`` RL, 5 seeds: about 2.5 s of a
warm sweep's 6.7 s outside its run, on this project's 2-core CPU). This cache keys a
run's programs by what they are built from instead -- prl_jax's own source, the versions
of jax, jaxlib, flax, optax, chex, numpy and Python, XLA's flags, JAX's settings, the
config class and its static fields, the plant's fingerprint, the source of any
user actor, rule or metric the config names, the shapes of the inputs and the device
layout -- and stores each program as JAX exports it (``jax.export``: StableHLO over the
flattened arguments, plus the argument and result trees). Every process, the first
included, compiles the exported module (``lower_exported``), so a program loaded from
disk is the program the first process ran, and XLA's compile of it is answered by JAX's
persistent cache. (Serialised executables, the other way to skip tracing, were tried:
with jax 0.10.2 on XLA:CPU an executable that JAX had itself loaded from its cache
serialises without some of its kernels and fails when run, "Function ... not found".)

Lowering a loaded program skips jax.export's set-up of LAPACK, which imports scipy, when
the program calls no LAPACK kernel (``_lapack_left_alone``).

A run with an input that is not in the key (an actor, critic or rule passed as an
object, a config class of a user's, several processes) is traced as before. Files live
in ``cache_dir()/programs`` (``PRL_JAX_CACHE=off`` turns this cache off with the rest);
each is written atomically, and one that cannot be read is traced again and replaced.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import pickle
import sys
import threading
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

import jax

from .attributes import is_own_module
from .compilation_cache import cache_dir, compile_side_by_side
from .results import atomic_write

__all__ = ["run_key", "load", "store", "user_code", "export", "lower_exported", "out_shapes", "compile_cached",
           "Exported", "Program", "environment", "settings"]

#: the layout of a stored file: part of every key
FORMAT = 1
_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "ml_dtypes")
# JAX settings that change no traced program: where caches and logs go, how errors are
# shown, the default device (the run's device layout is in the key)
_UNRELATED = ("cache", "log", "traceback", "dump", "pprint", "explain", "default_device", "timeout")


@cache
def environment() -> str:
    """A digest of everything outside the run that shapes its compiled programs: prl_jax's
    sources, Python's and the packages' versions."""
    h = hashlib.sha256(f"format {FORMAT}\0{sys.version}\0".encode())
    root = Path(__file__).parent
    for file in sorted(root.rglob("*.py")):
        h.update(str(file.relative_to(root)).encode() + b"\0" + file.read_bytes() + b"\0")
    for name in _PACKAGES:
        try:
            version = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            version = "absent"
        h.update(f"{name}={version}\0".encode())
    return h.hexdigest()


def settings() -> str:
    """XLA's flags, JAX's settings and threefry's CPU lowering (``prl_jax.threefry``),
    read at each call (a process may change them)."""
    from .threefry import lowering
    values = {k: repr(v) for k, v in jax.config.values.items() if not any(p in k for p in _UNRELATED)}
    return repr((os.environ.get("XLA_FLAGS", ""), sorted(values.items()), lowering()))


def user_code(config) -> dict[str, str]:
    """Name -> source digest of each user actor, rule or metric ``config`` names (by
    ``module:attribute`` or registered from a user module), and of its class if that is a
    user's Config subclass: what a sweep's group ids and
    this cache's keys include, so that an edited module is never answered by stale work.
    Plants are left out: their fingerprint (``systems.fingerprint``) covers what they
    compute."""
    from . import evaluation, registry
    from .attributes import source_digest
    named = {("actor", config.actor), ("rule", config.rule)} | {("metric", m) for m in evaluation.names(config)}
    out = {}
    for kind, name in sorted(named):
        source = name if ":" in name else registry.user_module(kind, name)
        if source is not None:
            out[name] = source_digest(source)
    cls = type(config)
    if not is_own_module(cls.__module__):  # a Config subclass's methods are code too
        out[config_class_key(cls)] = source_digest(cls.__module__)
    return out


def config_class_key(cls: type) -> str:
    """The name under which ``user_code`` gives a user Config subclass's source digest."""
    return f"config_class {cls.__module__}:{cls.__qualname__}"


def run_key(config, fingerprint: str, *parts) -> str | None:
    """The key of a run's programs: ``config`` (a prl_jax config class), its plant's
    ``fingerprint`` and ``parts`` (shapes, device layout, chunk length: whatever else the
    caller's programs depend on, as plain values with a stable ``repr``). None when this
    cache is off or cannot vouch for the run (a config class defined outside prl_jax, a
    cluster of processes)."""
    cls = type(config)
    if cache_dir() is None or jax.process_count() > 1 or not is_own_module(cls.__module__):
        return None
    try:
        user = sorted(user_code(config).items())
    except Exception:  # user code whose source cannot be read (defined in an exec'd namespace)
        return None
    described = repr((f"{cls.__module__}.{cls.__qualname__}", config.static_key(), fingerprint, user, parts,
                      settings()))
    return hashlib.sha256((environment() + "\0" + described).encode()).hexdigest()[:32]


def _path(key: str) -> Path | None:
    root = cache_dir()
    return None if root is None else Path(root) / "programs" / f"{key}.pkl"


class Exported(NamedTuple):
    """One program as ``jax.export`` traced it, over its flattened arguments."""

    exported: Any   # jax.export.Exported
    in_tree: Any    # the arguments' tree (a tuple of the positional arguments)
    out_tree: Any   # the result's tree


class Program(NamedTuple):
    """A compiled exported program, called with the original pytrees."""

    compiled: Any   # jax.stages.Compiled over flat arguments
    in_tree: Any
    out_tree: Any

    def __call__(self, *args):
        return jax.tree.unflatten(self.out_tree, self.compiled(*jax.tree.leaves(args)))


def _flat_shardings(args, shardings) -> list:
    """One sharding per leaf of ``args``, from one sharding per argument (or one for all)."""
    if not isinstance(shardings, (tuple, list)):
        shardings = (shardings,) * len(args)
    return [sh for arg, sh in zip(args, shardings) for _ in jax.tree.leaves(arg)]


def export(fn, args: tuple, in_shardings, out_sharding) -> Exported:
    """``fn(*args)`` traced once and exported (``args``: arrays or ShapeDtypeStructs;
    ``in_shardings``: one sharding per argument, or one for all; ``out_sharding``: every
    result's)."""
    leaves, in_tree = jax.tree.flatten(args)
    out_tree = []

    def flat(*xs):
        result, tree = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, xs)))
        out_tree.append(tree)
        return result

    shapes = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    exported = jax.export.export(jax.jit(flat, in_shardings=_flat_shardings(args, in_shardings),
                                         out_shardings=out_sharding))(*shapes)
    return Exported(exported, in_tree, out_tree[0])


def out_shapes(program: Exported):
    """The result of an exported program as a tree of ShapeDtypeStructs."""
    return jax.tree.unflatten(program.out_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype)
                                                 for a in program.exported.out_avals])


def lower_exported(program: Exported, in_shardings, out_sharding, donate: tuple[int, ...] = ()):
    """The exported module lowered for these shardings (``donate``: the positions of the
    arguments whose buffers the program may reuse): ``.compile()`` it and wrap the result
    in ``Program``. Lowering a loaded module traces nothing of the original function."""
    args = jax.tree.unflatten(program.in_tree, list(program.exported.in_avals))
    flat_sh = _flat_shardings(args, in_shardings)
    firsts = [0]
    for arg in args:
        firsts.append(firsts[-1] + len(jax.tree.leaves(arg)))
    donated = tuple(i for a in donate for i in range(firsts[a], firsts[a + 1]))
    shapes = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in program.exported.in_avals]
    fn = jax.jit(program.exported.call, in_shardings=flat_sh, out_shardings=out_sharding, donate_argnums=donated)
    with _lapack_left_alone(not _calls_lapack(program.exported.mlir_module_serialized)):
        return fn.lower(*shapes)


_lapack_skip = threading.local()
_lapack_lock = threading.Lock()


@cache
def _lapack_kernels() -> tuple[bytes, ...] | None:
    """The names of jaxlib's LAPACK kernels for the CPU (``lapack_sgetrf_ffi``, ...,
    ``tridiagonal_solve_perturbed_ffi``), None where this jaxlib does not list them."""
    try:
        from jaxlib.cpu import _lapack
        return tuple(name.encode() for name in _lapack.registrations())
    except Exception:
        return None


def _calls_lapack(module: bytes) -> bool:
    """Whether a serialised module may call a LAPACK kernel: it names one (a custom call's
    target is a plain string in the bytecode), or this jaxlib does not say which they are."""
    kernels = _lapack_kernels()
    return kernels is None or any(name in module for name in kernels)


@contextmanager
def _lapack_left_alone(skip: bool):
    """Within this thread's lowering, skip jax.export's set-up of LAPACK when ``skip``.

    Lowering any exported program for the CPU first initialises jaxlib's LAPACK kernels
    (``jax._src.lax.linalg.initialize_lapack``, called by jax.export alone), and that
    imports ``scipy.linalg`` for their function pointers: 0.12-0.22 s on top of the CLI's
    imports on this project's 2-core CPU, and 0.26-0.36 s of a warm sweep's compile_s
    (benchmarks/README.md, 2026-12-25), for programs that call no LAPACK kernel.
    ``lower_exported`` skips it for a module that names none (``_calls_lapack``); a
    program that does, and any other thread's lowering, set it up as JAX does. Where a
    jax has no such function, nothing is skipped."""
    if not (skip and _lapack_hook()):
        yield
        return
    before = getattr(_lapack_skip, "on", False)
    _lapack_skip.on = True
    try:
        yield
    finally:
        _lapack_skip.on = before


@cache
def _lapack_hook() -> bool:
    """Put a thread's ``_lapack_left_alone`` in front of JAX's LAPACK set-up, once a
    process; False where this jax has none."""
    try:
        from jax._src.lax import linalg
    except ImportError:
        return False
    with _lapack_lock:
        original = getattr(linalg, "initialize_lapack", None)
        if original is None:
            return False
        if getattr(original, "_prl_jax_hook", False):
            return True

        def initialize_lapack(*args, **kwargs):
            if not getattr(_lapack_skip, "on", False):
                return original(*args, **kwargs)
        initialize_lapack._prl_jax_hook = True
        linalg.initialize_lapack = initialize_lapack
    return True


def compile_cached(key: str | None, layouts, trace, threads: int) -> tuple[tuple[Program, ...], str]:
    """A set of programs compiled, from disk when ``key`` has them (``"disk"``: nothing
    traced), else traced, exported, stored under ``key`` and compiled (``"compiled"``).
    Either way each is compiled from its exported module, as soon as it is ready, side by
    side in ``threads`` threads (``compile_side_by_side``).

    ``layouts[i]``: program i's (in_shardings, out_sharding, donate); ``trace(exported)``:
    yields program i's ``(fn, args)`` and may read the programs exported before it
    (``out_shapes(exported[0])``: the first one's result as the next one's input)."""
    lower = lambda i, program: lower_exported(program, *layouts[i])
    exported = load(key)
    if exported is not None:
        compiled = compile_side_by_side((lower(i, p) for i, p in enumerate(exported)), threads)
        source = "disk"
    else:
        exported = []

        def lowered():
            for i, (fn, args) in enumerate(trace(exported)):
                exported.append(export(fn, args, layouts[i][0], layouts[i][1]))
                yield lower(i, exported[-1])
        compiled = compile_side_by_side(lowered(), threads)
        store(key, exported)
        source = "compiled"
    return tuple(Program(c, p.in_tree, p.out_tree) for c, p in zip(compiled, exported)), source


def load(key: str | None) -> tuple[Exported, ...] | None:
    """The exported programs stored under ``key``, or None when there are none or the
    file cannot be read (they are then traced again and the file replaced)."""
    path = None if key is None else _path(key)
    if path is None or not path.is_file():
        return None
    try:
        stored = pickle.loads(path.read_bytes())
        return tuple(Exported(jax.export.deserialize(blob), in_tree, out_tree)
                     for blob, in_tree, out_tree in stored)
    except Exception:  # a torn or foreign file: trace instead
        return None


def store(key: str | None, programs) -> bool:
    """Keep the exported ``programs`` under ``key``; False when this cache is off or a
    program cannot be serialised (then every process traces it, as without this cache)."""
    path = None if key is None else _path(key)
    if path is None:
        return False
    try:
        blob = pickle.dumps([(bytes(p.exported.serialize()), p.in_tree, p.out_tree) for p in programs])
    except Exception:
        return False
    try:
        atomic_write(path, blob, durable=False)
    except OSError:  # a full disk: no half-written temporary file is left behind
        return False
    return True
