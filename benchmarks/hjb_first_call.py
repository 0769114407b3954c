"""What ``prl_jax.hjb``'s functions cost the first time a fresh process calls them:
seconds and XLA compiles per call, for fo's grid DP value (a notebook's first cell).

    python benchmarks/hjb_first_call.py                  # this checkout, a fresh process
    python benchmarks/hjb_first_call.py --against DIR    # and another checkout's, in turn

Each call is timed to its result (``block_until_ready``); a second call of the same
function on the same shapes compiles nothing either way. JAX's persistent cache is off,
so every compile is paid.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

PROBE = r'''
import time
import jax, jax.numpy as jnp, numpy as np
events = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, d, **k: events.append(d) if e.endswith("backend_compile_duration") else None)
from prl_jax import hjb, systems
from prl_jax.plots.hjb import interfaces_1d
system, params = systems.make("fo")

def call(label, f):
    n, t = len(events), time.perf_counter()
    out = f()
    jax.block_until_ready(out)
    print(f"  {label:44s} {time.perf_counter() - t:6.2f} s  {len(events) - n:3d} compiles "
          f"({sum(events[n:]):.2f} s in XLA)")
    return out

V = call("value_from_dp (201 points, 21 controls)",
         lambda: hjb.value_from_dp(system, params, [-0.5], [3.0], n_grid=(201,), n_controls=21))
call("V(x0, 0)", lambda: V(params.x0, 0.0))
call("on_grid (41 x 21)", lambda: hjb.on_grid(V, system, params, [0.0], [2.5], n_points=41, n_t=21).residual)
call("residual at 8 points", lambda: hjb.residual(V, system, params, np.linspace(0.1, 2.0, 8)[:, None], np.zeros(8)))
call("interface_points of 7 segments",
     lambda: hjb.interface_points(system, params, np.full((7, 1), 0.5), np.full((7, 1), 1.5)))
call("interfaces_1d on [0, 2.5]", lambda: np.asarray(interfaces_1d(system, params, 0.0, 2.5)))
call("interface_jump at 7 points", lambda: hjb.interface_jump(V, system, params, np.ones((7, 1)), np.linspace(0, 0.6, 7),
                                                               eps=0.05).jump)
traj = systems.rollout(system, params, jnp.zeros((system.n_steps, 1)))
call("along_trajectory (u = 0)", lambda: hjb.along_trajectory(V, system, params, traj.states)[0])
'''


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", default=None, metavar="DIR", help="another checkout, run after this one")
    args = p.parse_args()
    trees = {"this checkout": Path(__file__).resolve().parents[1]}
    if args.against:
        trees[f"against {args.against}"] = Path(args.against).resolve()
    env = {**os.environ, "PRL_JAX_CACHE": "off"}
    for name, tree in trees.items():
        print(f"## {name}", flush=True)
        done = subprocess.run([sys.executable, "-c", PROBE], cwd=tree, env={**env, "PYTHONPATH": str(tree)},
                              capture_output=True, text=True)
        if done.returncode:
            raise SystemExit(done.stderr[-2000:])
        print(done.stdout, end="", flush=True)


if __name__ == "__main__":
    main()
