"""Weight gradients of the thin layers, as autodiff emits them and transposed first.

A dense layer's weight gradient contracts the batch axis of its input and of its output
gradient, ``dW = x^T g`` (``einsum("rbk,rbn->rkn")`` over the vmapped runs r). XLA:CPU
hands a dot to YNNPACK only when neither operand is column-major and the output is not a
vector (``IsDotSupportedByYnn`` in XLA's ``backends/cpu/ynn_support.cc``), so these go to
XLA's own dot emitter (group_profile.py --kernels: 3-8 GFLOP/s on the one-layer PRL
groups). This times, per shape of the Fig. 3 networks, the gradient as emitted against
two layouts that make the dot canonical: ``x`` transposed into a copy first (``x^T``
copy), or ``g`` transposed and the small result transposed back (``g^T`` copy, the way
to avoid the n = 1 vector case); an optimisation barrier keeps XLA from folding the
transpose back into the dot. It also says which dot went to YNNPACK.

    python benchmarks/weight_gradient_layout.py          # ~1 min on 2 CPU cores
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from jax import lax

#: (batch, fan-in, fan-out) of the Fig. 3 networks' layers: observations of 2-4 states
#: and time, 64- and 128-wide hidden layers, the selector's 4 logits, one control
SHAPES = [(64, 3, 64), (64, 64, 64), (64, 64, 4), (64, 64, 1), (64, 5, 64),
          (128, 3, 128), (128, 128, 128), (128, 128, 4), (128, 128, 1)]


def as_emitted(x, g):
    return jnp.einsum("rbk,rbn->rkn", x, g)


def x_transposed(x, g):
    return lax.optimization_barrier(jnp.swapaxes(x, -1, -2)) @ g


def g_transposed(x, g):
    return jnp.swapaxes(lax.optimization_barrier(jnp.swapaxes(g, -1, -2)) @ x, -1, -2)


def timed(fn, x, g, n: int) -> tuple[float, bool]:
    """Microseconds per call of the compiled ``fn``, and whether its dot is YNNPACK's."""
    compiled = jax.jit(fn).lower(x, g).compile()
    compiled(x, g).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(n):
        out = compiled(x, g)
    out.block_until_ready()
    hlo = compiled.as_text()
    return (time.perf_counter() - t0) / n * 1e6, "ynn_fusion" in hlo and " dot(" not in hlo.split("ENTRY")[-1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=10, help="vmapped runs (a group's seeds x settings)")
    p.add_argument("--calls", type=int, default=3000)
    args = p.parse_args()
    print(f"weight gradient dW = x^T g, {args.runs} runs, microseconds per call (median of 3 timings); "
          f"[ynn]: the dot ran in YNNPACK")
    print(f"  {'batch, in, out':16s} {'as emitted':>16s} {'x^T copy':>16s} {'g^T copy':>16s}")
    for b, k, n in SHAPES:
        x = jax.random.normal(jax.random.key(0), (args.runs, b, k))
        g = jax.random.normal(jax.random.key(1), (args.runs, b, n))
        cells = []
        for fn in (as_emitted, x_transposed, g_transposed):
            times = [timed(fn, x, g, args.calls) for _ in range(3)]
            us = sorted(t for t, _ in times)[1]
            cells.append(f"{us:9.1f}{' [ynn]' if times[0][1] else '      '}")
        print(f"  {f'{b}, {k}, {n}':16s} " + " ".join(f"{c:>16s}" for c in cells))


if __name__ == "__main__":
    main()
