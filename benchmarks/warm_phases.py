"""Where a warm sweep's time outside its run goes, phase by phase, in fresh processes:
imports, planning, the trainer, loading the run's programs, the run and writing. Each
process runs the sweep as ``python -m prl_jax.sweep`` would (the collector tuned, the
same ``main``), with timers around ``cli.plan``, ``execution._programs`` and
``cli.execute``; the first process fills a temporary program cache.

    python benchmarks/warm_phases.py                  # fo RL, 5 seeds x 200 episodes, 3 processes
    python benchmarks/warm_phases.py --repeat 5 --actor prl
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from warm_start import sweep_arguments, sweep_flags  # benchmarks/ is the script's own directory

DRIVER = r'''
import json, os, sys, time
T = {"start": time.perf_counter()}
from prl_jax import gc_tuning
gc_tuning.tune()
from prl_jax.sweep import cli
import prl_jax.execution as ex
T["imports"] = time.perf_counter()
plan, programs, execute = cli.plan, ex._programs, cli.execute

def timed(name, f):
    def wrapped(*a, **k):
        if name == "programs":
            T["planning and the trainer"] = time.perf_counter()
        out = f(*a, **k)
        T[name] = time.perf_counter()
        return out
    return wrapped

cli.plan, ex._programs, cli.execute = timed("plan", plan), timed("programs", programs), timed("execute", execute)
cli.main(sys.argv[2:])
T["report"] = time.perf_counter()
(group,) = [json.load(open(os.path.join(sys.argv[1], "groups", f))) for f in os.listdir(os.path.join(sys.argv[1], "groups"))]
steps = list(T.items())
out = {name: t - steps[i - 1][1] for i, (name, t) in enumerate(steps) if i}
out["run_s"] = group["run_s"]
print(json.dumps(out))
sys.stdout.flush()
os._exit(0)
'''


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sweep_arguments(p)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PRL_JAX_CACHE": os.path.join(tmp, "cache")}
        sweep = sweep_flags(args)
        rows = []
        for i in range(args.repeat + 1):  # the first fills the cache
            out = os.path.join(tmp, f"out{i}")
            done = subprocess.run([sys.executable, "-c", DRIVER, out, *sweep, "--out", out], env=env,
                                  capture_output=True, text=True)
            if done.returncode:
                raise SystemExit(done.stderr[-2000:])
            if i:
                rows.append(json.loads(done.stdout.splitlines()[-1]))
    print(f"{args.plant} {args.actor.upper()}, {args.seeds} seeds x {args.episodes} episodes, warm program cache, "
          f"{args.repeat} fresh processes (seconds)")
    names = {"imports": "imports (the CLI, jax, flax, optax)", "plan": "planning",
             "planning and the trainer": "the trainer and the run's set-up", "programs": "loading the three programs",
             "execute": "the run and writing its records", "run_s": "  of which the run (run_s)",
             "report": "the summary"}
    for key, label in names.items():
        print(f"  {label:36s}" + "".join(f" {r[key]:7.3f}" for r in rows))
    print(f"  {'outside the run, from the imports on':36s}"
          + "".join(f" {sum(v for k, v in r.items() if k != 'run_s') - r['run_s']:7.3f}" for r in rows))


if __name__ == "__main__":
    main()
