"""Threefry on the CPU without its rolled loop: the same random bits, faster programs.

Every ``jax.random`` draw is JAX's threefry2x32 hash. On the CPU, JAX lowers it as a
five-iteration while loop (its other platforms get the rounds unrolled). A training step
draws several times per environment step (exploration noise, the Gumbel sample, the
replay batch, the start perturbation), and on the CPU each loop runs as its own sequence of
small kernels and carry copies: a one-layer mr PRL group's block ran 1124 kernels a step,
565 of them copies; unrolled, 499 and 88. The unrolled lowering does the same uint32
arithmetic, so every draw, and so every result, is bit-identical; at XLA's default flags
it compiled the trainer's programs 25-33 % faster alone on one core (2026-12-19), a gain
within the noise in a sweep of two groups side by side (2026-12-23; benchmarks/README.md).

A process-level setting chosen at run time, like the compilation cache: ``execution.run``,
the sweep and the refiner call ``use_unrolled_threefry()`` before they lower anything.
``PRL_JAX_THREEFRY=rolled`` keeps JAX's lowering. It relies on JAX internals (the hash's
primitive and its lowering function); on a JAX without them it changes nothing.
"""

from __future__ import annotations

import functools
import os

_state = {"done": False, "unrolled": False}


def _internals():
    """(primitive, lowering function taking ``use_rolled_loops``, mlir), or None."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as tf
        prim, lowering = tf.threefry2x32_p, tf._threefry2x32_lowering
    except (ImportError, AttributeError):
        return None
    import inspect
    if "use_rolled_loops" not in inspect.signature(lowering).parameters:
        return None
    return prim, lowering, mlir


def _unrolled(lowering, key1, key2, x1, x2):
    """The unrolled hash behind an optimisation barrier on the key: XLA's constant folding
    would otherwise evaluate every draw from a constant key (``PRNGKey(0)`` inside a jitted
    function) at compile time, slowly (a TD3 update's initialisation took minutes), which
    JAX's loop is spared."""
    from jax import lax
    key1, key2 = lax.optimization_barrier((key1, key2))
    return lowering(key1, key2, x1, x2, use_rolled_loops=False)


def use_unrolled_threefry() -> bool:
    """Lower threefry2x32 on the CPU with its rounds unrolled, unless
    ``PRL_JAX_THREEFRY=rolled``; once per process. Returns whether the unrolled lowering
    is in use. Programs lowered before the call keep the loop (their results are the same)."""
    if _state["done"]:
        return _state["unrolled"]
    choice = os.environ.get("PRL_JAX_THREEFRY", "unrolled").strip().lower()
    if choice not in ("unrolled", "rolled"):
        raise ValueError(f"PRL_JAX_THREEFRY={choice!r}: choose 'unrolled' (the default) or 'rolled' (JAX's "
                         "CPU lowering, a loop)")
    found = _internals() if choice == "unrolled" else None
    if found is not None:
        prim, lowering, mlir = found
        rule = mlir.lower_fun(functools.partial(_unrolled, lowering), multiple_results=True)
        mlir.register_lowering(prim, rule, platform="cpu", inline=False)
    _state.update(done=True, unrolled=found is not None)
    return _state["unrolled"]


def lowering() -> str:
    """The lowering this process uses for threefry on the CPU: ``'unrolled'`` or
    ``'rolled'`` (JAX's); part of the key of ``prl_jax.program_cache``."""
    return "unrolled" if _state["unrolled"] else "rolled"
