"""Python's cyclic garbage collector, set for a process that imports JAX and traces or
loads its programs: the command lines (``python -m prl_jax.sweep``, ``python -m
prl_jax.optimal``) and the test session.

By default Python collects its youngest generation every 700 net allocations, and every
100 such collections it walks every object the process holds. Importing JAX, flax and
optax, and tracing a program, allocate hundreds of thousands of objects that live as long
as the process, so such a process walks all of them again and again: two full collections
while the sweep's command line imports (0.12-0.14 s), one more before its run, and 16-20
in each test worker of the fast lane (4-5 s of it). Collecting the youngest generation
every ``YOUNG`` allocations instead keeps Python's ratios between the generations and
collects the same garbage, later: short-lived cycles still die young, and a full
collection comes about 14x less often. Set only where prl_jax owns the process: importing
prl_jax leaves a user's collector alone.
"""

from __future__ import annotations

import gc

__all__ = ["YOUNG", "tune"]

#: net allocations between collections of the youngest generation (Python's default: 700)
YOUNG = 10_000


def tune() -> None:
    """Collect the youngest generation every ``YOUNG`` net allocations, keeping the
    interpreter's ratios between the older generations."""
    _, middle, old = gc.get_threshold()
    gc.set_threshold(YOUNG, middle, old)
