"""The quick sweep's cost under each option set: `python -m prl_jax.sweep` on its default
plant (fo, RL and PRL, 5 seeds x 500 episodes), once with the paper's set and once with the
recommended one (`--options tuned --population-every 50 --eval-every 1`), each in a fresh
process with its own empty cache, interleaved ``--repeat`` times. Prints each group's
compile and run time (from its group record), the process's wall time, and the
recommended / paper ratios of the medians (issue 17: at most 1.5x, or the trade-off).

    python benchmarks/option_sets_time.py              # ~3 min on 2 CPU cores
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SETS = {
    "paper": [],
    "recommended": ["--options", "tuned", "--population-every", "50", "--eval-every", "1"],
}


def one(flags: list[str], tmp: Path) -> dict:
    """One fresh process of the quick sweep (no reference solve: the same for both sets)."""
    out, cache = tmp / "out", tmp / "cache"
    for p in (out, cache):
        shutil.rmtree(p, ignore_errors=True)
    env = {**os.environ, "PRL_JAX_CACHE": str(cache)}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "prl_jax.sweep", "--no-reference", "--no-figures", "--quiet",
                           "--out", str(out), *flags], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"sweep {flags} failed:\n{done.stderr[-2000:]}")
    groups = {}
    for f in (out / "groups").glob("*.json"):
        g = json.loads(f.read_text())
        actor = g["runs"][0]["actor"]
        groups[actor] = {"compile": g["compile_s"], "run": g["run_s"]}
    return {"wall": wall, "groups": groups}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    rows: dict[str, list[dict]] = {name: [] for name in SETS}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for name, flags in SETS.items():
                rows[name].append(one(flags, Path(tmp)))
    med = lambda name, get: float(np.median([get(r) for r in rows[name]]))
    print(f"python -m prl_jax.sweep (fo, RL and PRL, 5 seeds x 500 episodes), a fresh process with an empty "
          f"cache each time; medians of {args.repeat} interleaved")
    print(f"  {'set':12s} {'RL compile':>10s} {'RL run':>8s} {'PRL compile':>11s} {'PRL run':>8s} {'wall':>8s}")
    for name in SETS:
        g = lambda a, k: med(name, lambda r: r["groups"][a][k])
        print(f"  {name:12s} {g('rl', 'compile'):9.2f}s {g('rl', 'run'):7.2f}s {g('prl', 'compile'):10.2f}s "
              f"{g('prl', 'run'):7.2f}s {med(name, lambda r: r['wall']):7.2f}s")
    for what, get in (("RL run", lambda r: r["groups"]["rl"]["run"]), ("PRL run", lambda r: r["groups"]["prl"]["run"]),
                      ("wall", lambda r: r["wall"])):
        print(f"  recommended / paper, {what}: {med('recommended', get) / med('paper', get):.2f}x")


if __name__ == "__main__":
    main()
