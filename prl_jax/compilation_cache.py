"""The process's compilation cache: prl_jax's cache directory and JAX's persistent cache.

A process-level setting, chosen at run time (importing prl_jax changes nothing): the
first run, sweep, refiner or ``optimal.solve`` turns JAX's persistent compilation cache on in ``cache_dir()/jax``
unless the user set a directory of their own or ``PRL_JAX_CACHE=off``. The plant checker
keeps its markers in the same directory (``systems.require_ok``).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import jax


def cache_dir() -> str | None:
    """prl_jax's cache directory (compiled programs, plants that passed their check, the
    built-in rules' code digests, the sweeps' reference optima; one file per entry,
    never pruned: delete the directory to start afresh):
    ``PRL_JAX_CACHE`` (a directory, or ``off``), default ``$XDG_CACHE_HOME/prl_jax``
    (``~/.cache/prl_jax``); None when off or not writable."""
    choice = os.environ.get("PRL_JAX_CACHE", "").strip()
    if choice.lower() == "off":
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = choice or os.path.join(base, "prl_jax")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


def use_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache (compiled programs on disk, reused by
    later processes) in ``cache_dir()/jax``, unless it is off or the user already set
    ``jax_compilation_cache_dir``. Returns the directory in use."""
    current = jax.config.jax_compilation_cache_dir
    root = cache_dir()
    if current or root is None:
        return current
    path = os.path.join(root, "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def compile_side_by_side(lowered, threads: int) -> tuple:
    """Compile programs lowered one after the other (tracing holds the GIL) side by side
    in ``threads`` threads (XLA compiles without it), so the wait is about the largest
    compile instead of their sum. ``lowered`` may be a generator that lowers each program
    when asked: each compile then starts as soon as its program is lowered, while the
    next one is traced."""
    with ThreadPoolExecutor(threads) as pool:
        futures = [pool.submit(low.compile) for low in lowered]
        return tuple(f.result() for f in futures)
