"""What ``prl_jax.hjb``'s functions cost the first time a fresh process calls them:
seconds and XLA compiles per call (and the compiles of a second, same-shaped call), for
fo's grid DP value, as a notebook's first cells would call them. With ``--against``, the
same in another checkout, and whether the two computed the same numbers (fo's, and mr's
residual grid: a 2-D plant).

    python benchmarks/hjb_first_call.py                  # this checkout, a fresh process
    python benchmarks/hjb_first_call.py --against DIR    # and another checkout's, in turn

Each call is timed to its result (``block_until_ready``). JAX's persistent cache is off,
so every compile is paid.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

PROBE = r'''
import sys, time
import jax, jax.numpy as jnp, numpy as np
events = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, d, **k: events.append(d) if e.endswith("backend_compile_duration") else None)
from prl_jax import hjb, systems
from prl_jax.plots.hjb import interfaces_1d
system, params = systems.make("fo")
kept = {}

def call(label, f):
    n, t = len(events), time.perf_counter()
    out = jax.block_until_ready(f())
    first, seconds, n = len(events) - n, time.perf_counter() - t, len(events)
    jax.block_until_ready(f())
    print(f"  {label:40s} {seconds:6.2f} s  {first:3d} compiles ({sum(events[n - first:n]):.2f} s in XLA), "
          f"again {len(events) - n}")
    kept[label] = out
    return out

V = call("value_from_dp (201 points, 21 controls)",
         lambda: hjb.value_from_dp(system, params, [-0.5], [3.0], n_grid=(201,), n_controls=21))
V = kept["value_from_dp (201 points, 21 controls)"]
kept.pop("value_from_dp (201 points, 21 controls)")
call("V(x0, 0)", lambda: V(params.x0, 0.0))
call("on_grid (41 x 21)", lambda: hjb.on_grid(V, system, params, [0.0], [2.5], n_points=41, n_t=21).residual)
call("residual at 8 points", lambda: hjb.residual(V, system, params, np.linspace(0.1, 2.0, 8)[:, None], np.zeros(8)))
on = call("interface_points of 7 segments",
          lambda: hjb.interface_points(system, params, np.full((7, 1), 0.5), np.full((7, 1), 1.5)))
call("interfaces_1d on [0, 2.5]", lambda: np.asarray(interfaces_1d(system, params, 0.0, 2.5)))
call("interface_jump at 7 points", lambda: hjb.interface_jump(V, system, params, on, np.linspace(0, 0.6, 7),
                                                               eps=0.05).jump)
traj = systems.rollout(system, params, jnp.zeros((system.n_steps, 1)))
call("along_trajectory (u = 0)", lambda: hjb.along_trajectory(V, system, params, traj.states)[0])
xs = np.linspace(-0.7, 3.3, 37, dtype=np.float32)
kept["V at 37 points, one call each"] = np.array([V(np.array([x]), float(t)) for x, t in zip(xs, np.linspace(0, 1, 37))])
mr, mr_params = systems.make("mr")
Vmr = lambda x, t: jnp.sum(x * x) * (1.0 - t)  # a smooth stand-in: the grid of points is what differs
kept["mr on_grid (41 x 41 x 5), residual"] = hjb.on_grid(Vmr, mr, mr_params, [-1.0, -1.0], [1.0, 1.0],
                                                        n_points=41, n_t=5).residual
kept["mr interface_jump, direction (1, 2)"] = hjb.interface_jump(Vmr, mr, mr_params, np.zeros((3, 2)), 0.1,
                                                               direction=[1.0, 2.0]).jump
np.savez(sys.argv[1], **{k: np.asarray(v) for k, v in kept.items()})
'''


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", default=None, metavar="DIR", help="another checkout, run after this one")
    args = p.parse_args()
    trees = {"this checkout": Path(__file__).resolve().parents[1]}
    if args.against:
        trees[f"against {args.against}"] = Path(args.against).resolve()
    env = {**os.environ, "PRL_JAX_CACHE": "off"}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, tree) in enumerate(trees.items()):
            print(f"## {name}", flush=True)
            done = subprocess.run([sys.executable, "-c", PROBE, str(Path(tmp) / f"{i}.npz")], cwd=tree,
                                  env={**env, "PYTHONPATH": str(tree)}, capture_output=True, text=True)
            if done.returncode:
                raise SystemExit(done.stderr[-2000:])
            print(done.stdout, end="", flush=True)
        if args.against:
            print("## the numbers, this checkout against the other")
            a, b = np.load(Path(tmp) / "0.npz"), np.load(Path(tmp) / "1.npz")
            for k in a.files:
                same = np.array_equal(a[k], b[k], equal_nan=True)
                differ = int(np.sum(a[k] != b[k]))
                print(f"  {k:40s} {'identical' if same else f'{differ} of {a[k].size} differ'}"
                      + ("" if same else f", by at most {float(np.nanmax(np.abs(a[k] - b[k]))):.3g}"))


if __name__ == "__main__":
    main()
