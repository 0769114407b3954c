import gc
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

# A fixed choice, whatever the machine: two host devices (the count the tests'
# expectations of sharding assume). prl_jax's caches go to pytest's cache directory, kept
# for the next session (tests/session_cache.py; set in pytest_configure).
os.environ.setdefault("PRL_JAX_HOST_DEVICES", "2")

# LLVM at -O1 rather than XLA's default -O3, unless XLA_FLAGS names a level: the session's
# programs are compile-bound (a few seconds to compile, tenths to run), and -O1 compiles the
# trainer's programs about a quarter faster and runs them as fast (measured on the 2-core CI
# machine: the five slowest slow tests 187 -> 153 s). Rounding differs from -O3 as it does
# between instruction sets, which the tests already hold across. Likewise XLA:CPU's older
# elemental emitters instead of its fusion emitters, unless XLA_FLAGS names them: they
# compile the trainer's programs another third faster (one SMALL run, RL / PRL, lowering
# included: 7.0-8.1 -> 5.0-5.4 s and 10.2-10.9 -> 7.5-7.6 s; the full suite's summed
# compile time 1147 -> 775 s). CI's second lane runs the fast lane at -O3 with the fusion
# emitters, what users get.
# XLA aborts the process on a flag its version does not know (the emitters' flag is
# recent, and may go), so each is tried once in a child process before it is kept.
_FLAGS = {"xla_backend_optimization_level": "1", "xla_cpu_use_fusion_emitters": "false"}


def _xla_accepts(flags: str) -> bool:
    probe = "import jax; jax.devices('cpu')"
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True).returncode == 0


def _decide_flags(cache) -> None:
    """Keep the wanted flags this XLA accepts, in XLA_FLAGS; done once, by the process that
    starts the session (xdist's workers inherit the environment). The probe's answer is kept
    in pytest's cache under the installed jaxlib's version, so a rerun skips the child
    process (seconds: it imports JAX)."""
    from importlib.metadata import version

    wanted = [f"--{f}={v}" for f, v in _FLAGS.items() if f not in os.environ.get("XLA_FLAGS", "")]
    base = os.environ.get("XLA_FLAGS", "")
    asked = hashlib.sha256(" ".join([base, *wanted]).encode()).hexdigest()[:16]
    key = f"prl_jax/xla_flags/jaxlib-{version('jaxlib')}-{asked}"
    kept = cache.get(key, None) if cache is not None else None
    if kept is None:
        kept = wanted if wanted and _xla_accepts(" ".join([base, *wanted])) else [
            w for w in wanted if _xla_accepts(f"{base} {w}")]
        if cache is not None:
            cache.set(key, kept)
    os.environ["XLA_FLAGS"] = " ".join([base, *kept]).strip()
    os.environ["PRL_JAX_TEST_XLA_FLAGS"] = " ".join(kept)


# JAX's own lowering of threefry on the CPU (its loop) rather than prl_jax's unrolled one
# (prl_jax.threefry), unless PRL_JAX_THREEFRY names one: the same bits either way, but with
# the elemental emitters at -O1 the unrolled hash makes the tests' many small programs
# compile slower (the fast lane 210 against 150 s, benchmarks/threefry_lowering_2026-12-19.txt;
# 107-109 against 88-94 s on 2026-12-25, with the barrier on the key, benchmarks/README.md),
# while at XLA's defaults it compiles the trainer's programs a quarter faster. CI's second
# lane, at XLA's defaults, runs the unrolled lowering users get.
os.environ.setdefault("PRL_JAX_THREEFRY", "rolled")

sys.path.insert(0, str(Path(__file__).parent))
import session_cache  # noqa: E402

# Python's collector as the command lines set it (prl_jax.gc_tuning), before the test
# modules import JAX: at Python's thresholds a worker of the fast lane walked its whole heap
# 19 times, 5.5 s of collecting in all (benchmarks/gc_cost.py)
from prl_jax import gc_tuning  # noqa: E402

gc_tuning.tune()


def pytest_collection_finish(session):
    """What the test modules imported (JAX, flax, optax, prl_jax: about 200 000 objects
    that live as long as the process) is left out of later full collections. Frozen objects
    are never collected: one of them that became cyclic garbage later would stay, its
    finaliser unrun, until the worker ends (no test waits for such an object to be freed)."""
    gc.collect()
    gc.freeze()


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """Only the process that starts the session clears pytest's cache (``--cache-clear``):
    an xdist worker gets the same command line, and clearing at its start would delete what
    a worker that started first had already written to the session's cache directory."""
    if hasattr(config, "workerinput"):
        config.option.cacheclear = False


# after xdist's own configure, which registers its controller, and the cache provider's,
# which makes config.cache (and clears it for --cache-clear)
@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    # chosen once, by the process that starts the session (xdist's workers inherit it)
    session_cache.choose(config)
    if "PRL_JAX_TEST_XLA_FLAGS" not in os.environ:
        _decide_flags(getattr(config, "cache", None))
    # one host device per core, as execution.run and the CLI get them, in the processes
    # that run tests: xdist's controller only hands tests out, and starting JAX there
    # (import and backend, seconds) would delay its workers
    if not config.pluginmanager.has_plugin("dsession"):
        from prl_jax.devices import use_host_devices
        use_host_devices()
    # pytest 9.0 collects garbage 5 times when the session ends, to run stray finalisers
    # that raise (a worker holding JAX's caches took 0.6 s a pass at Python's thresholds);
    # one pass runs all but those of cycles that other finalisers leave. The count is
    # pytest's own stash key (a pytest without it keeps its own count)
    try:
        from _pytest.unraisableexception import gc_collect_iterations_key
        config.stash[gc_collect_iterations_key] = 1
    except ImportError:  # a pytest without it
        pass
