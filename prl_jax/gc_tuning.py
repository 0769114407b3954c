"""Python's cyclic garbage collector, set for a process that imports JAX and traces or
loads its programs: the command lines (``python -m prl_jax.sweep``, ``python -m
prl_jax.optimal``) and the test session.

At Python's thresholds (700, 10, 10) the youngest generation is collected every 700 net
allocations and, every 100 such collections, every object the process holds is walked.
Importing JAX, flax and optax, and tracing a program, allocate hundreds of thousands of
objects that live as long as the process, so such a process walks all of them again and
again: at Python's thresholds, importing the sweep's command line makes two full
collections, and a worker of the fast lane 19 (5.5 s of collecting; 1.3 s tuned, with the
test modules' imports frozen: ``benchmarks/gc_cost.py``). Collecting the youngest
generation every ``YOUNG_THRESHOLD`` allocations instead, with the interpreter's ratios
between the older generations, frees the same garbage later: short-lived cycles still die
young, and full collections come about 14x less often. Set only where prl_jax owns the
process: importing prl_jax leaves a user's collector alone.
"""

from __future__ import annotations

import gc

__all__ = ["YOUNG_THRESHOLD", "tune"]

#: net allocations between collections of the youngest generation (Python's default: 700)
YOUNG_THRESHOLD = 10_000


def tune() -> None:
    """Collect the youngest generation every ``YOUNG_THRESHOLD`` net allocations, keeping
    the interpreter's thresholds of the older generations."""
    gc.set_threshold(YOUNG_THRESHOLD, *gc.get_threshold()[1:])
