"""XLA:CPU's fusion emitters (its default) against its older elemental emitters, and LLVM
-O3 (the default) against -O1: compile time and run time of the trainer's programs.

    python benchmarks/xla_emitters.py            # the four variants below, three workloads
    python benchmarks/xla_emitters.py --quick    # the SMALL test config only
    python benchmarks/xla_emitters.py --workloads headline,mr

The test session compiles with ``--xla_backend_optimization_level=1
--xla_cpu_use_fusion_emitters=false`` (tests/conftest.py) because it is compile-bound; this
script measures what that choice buys and costs, and whether it would suit users' runs,
which are run-bound. Each (variant, workload) runs in a fresh process with an empty
compilation cache and one host device (a sweep's group gets one): the first ``run`` gives
the compile time (tracing, lowering and XLA), a second identical ``run`` the run time.
Variants alternate within each repeat, so a machine whose speed moves by the hour moves
them alike.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {
    "-O3, fusion emitters (default)": "",
    "-O3, elemental emitters": "--xla_cpu_use_fusion_emitters=false",
    "-O1, fusion emitters": "--xla_backend_optimization_level=1",
    "-O1, elemental emitters (tests)": "--xla_backend_optimization_level=1 --xla_cpu_use_fusion_emitters=false",
}

SMALL = dict(plant="fo", episodes=20, eval_every=10, a_l=1, a_hid=16, c_l=1, c_hid=32, batch_size=16, buffer_size=2000)
# (name, Config fields, option set or None, seeds)
WORKLOADS = {
    "SMALL RL (tests)": (dict(SMALL, actor="rl"), None, 2),
    "SMALL PRL (tests)": (dict(SMALL, actor="prl"), None, 2),
    "fo RL headline, 5 x 200 episodes": (dict(plant="fo", actor="rl", episodes=200), None, 5),
    "mr PRL (2, 128, 128) tuned, 10 x 4 episodes": (dict(plant="mr", actor="prl", episodes=4, eval_every=2,
                                                         a_l=2, a_hid=128, batch_size=128), "tuned", 10),
}

CHILD = """
import json, sys
import numpy as np
from prl_jax.config import Config
from prl_jax.execution import run
fields, options, seeds = json.loads(sys.argv[1])
config = Config(**fields)
config = config.with_options(options) if options else config
first = run(config, seeds=seeds)
second = run(config, seeds=seeds)
print(json.dumps({"compile_s": first.compile_s, "run_s": second.run_s,
                  "final_cost_median": float(np.median(second.final_cost))}))
"""


def measure(flags: str, workload: tuple) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip(),
           "PRL_JAX_HOST_DEVICES": "1", "PRL_JAX_CACHE": tempfile.mkdtemp(prefix="prl_jax_emitters_")}
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(workload)], env=env, cwd=ROOT,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="the SMALL test configs only")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--workloads", help="comma-separated substrings: the workloads whose names contain one")
    p.add_argument("--json", help="write the measurements here")
    args = p.parse_args(argv)
    names = [n for n in WORKLOADS if (not args.quick or "SMALL" in n)
             and (not args.workloads or any(w in n for w in args.workloads.split(",")))]
    rows = {}
    for name in names:
        for r in range(args.repeats):
            for variant, flags in VARIANTS.items():
                m = measure(flags, WORKLOADS[name])
                rows.setdefault((name, variant), []).append(m)
                print(f"  {name} | {variant} | repeat {r}: compile {m['compile_s']:.2f} s, run {m['run_s']:.3f} s",
                      flush=True)
    print("| workload | variant | compile, best of repeats | run, best of repeats | compile / default | run / default "
          "| final cost, median |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        base = rows[(name, next(iter(VARIANTS)))]
        bc, br = min(m["compile_s"] for m in base), min(m["run_s"] for m in base)
        for variant in VARIANTS:
            ms = rows[(name, variant)]
            c, r = min(m["compile_s"] for m in ms), min(m["run_s"] for m in ms)
            print(f"| {name} | {variant} | {c:.2f} s | {r:.3f} s | {c / bc:.2f}x | {r / br:.2f}x | "
                  f"{ms[0]['final_cost_median']:.4f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({f"{n} | {v}": ms for (n, v), ms in rows.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
