"""Groups side by side in one process (the sweep's device slots) or one process per core.

    python benchmarks/process_layout.py                # spring's three tuned PRL groups, 60 episodes, 2 repeats
    python benchmarks/process_layout.py --episodes 100 --repeats 3

The sweep trains its groups in one process, one host device per core, one group per
device at a time. XLA:CPU gives that process one intra-op thread pool for all its
devices, so a group whose kernels split over the pool's threads (the 128-wide matmuls
do) can take time from the group beside it. The other layout is one sweep process per
core, each pinned to its core with one device, sharing ``--out`` through the group
claims. Both layouts put each group on one device, so their records must be identical;
this script checks that and prints each group's run time and the wall time, the layouts
interleaved, fresh processes, one program cache per layout (the first repeat compiles).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTINGS = ("2,64,64", "2,128,128", "1,64,64")  # spring PRL x10 (T = 0.01, 0.001), as Fig. 3 runs them


def sweep_args(out: Path, episodes: int) -> list[str]:
    return [sys.executable, "-m", "prl_jax.sweep", "--plant", "spring", "--actor", "prl",
            *[a for s in SETTINGS for a in ("--setting", s)], "--temperature", "0.01,0.001", "--seeds", "5",
            "--episodes", str(episodes), "--options", "tuned", "--no-reference", "--no-figures", "--quiet",
            "--out", str(out)]


def run_layout(layout: str, out: Path, cache: Path, episodes: int) -> float:
    """Wall seconds of the sweep in ``layout`` ("one process" or "a process per core")."""
    env = {**os.environ, "PRL_JAX_CACHE": str(cache)}
    t0 = time.perf_counter()
    if layout == "one process":
        subprocess.run(sweep_args(out, episodes), env=env, check=True)
    else:
        procs = []
        for core in sorted(os.sched_getaffinity(0)):
            procs.append(subprocess.Popen(sweep_args(out, episodes), env={**env, "PRL_JAX_HOST_DEVICES": "1"},
                                          preexec_fn=lambda c=core: os.sched_setaffinity(0, {c})))
            time.sleep(2.0)  # the first claims --out before the second plans (in the wall time)
        if any(p.wait() for p in procs):
            sys.exit(f"process_layout: a sweep process failed in {out}")
    return time.perf_counter() - t0


TIMINGS = ("run_s", "compile_s", "programs_from")  # what may differ between layouts


def records(out: Path) -> dict:
    """label -> (run seconds, the runs' records without their timings) of every group in
    ``out``; all of ``SETTINGS`` must be there."""
    rows = {}
    for f in sorted((out / "groups").glob("*.json")):
        g = json.loads(f.read_text())
        rows[g["label"].split(" T=")[0]] = (g["run_s"], [{k: v for k, v in r.items() if k not in TIMINGS}
                                                         for r in g["runs"]])
    if len(rows) != len(SETTINGS):
        sys.exit(f"process_layout: {out} holds {len(rows)} group records, not {len(SETTINGS)}")
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    if not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2:
        sys.exit("process_layout: needs Linux and at least 2 cores")
    layouts = ("one process", "a process per core")
    times = {lay: {} for lay in layouts}
    learned = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for lay in layouts:
                out = Path(tmp) / f"{lay.replace(' ', '_')}_{rep}"
                wall = run_layout(lay, out, Path(tmp) / f"cache_{lay.replace(' ', '_')}", args.episodes)
                rows = records(out)
                for label, (run_s, numbers) in rows.items():
                    times[lay].setdefault(label, []).append(run_s)
                    learned.setdefault(label, numbers)
                    if numbers != learned[label]:
                        sys.exit(f"process_layout: {label} learned other numbers in {lay} (repeat {rep})")
                times[lay].setdefault("wall", []).append(wall)
                print(f"repeat {rep}, {lay}: wall {wall:.1f} s; " + ", ".join(
                    f"{label} {run_s:.2f} s" for label, (run_s, _) in rows.items()), flush=True)
    print("every group's records identical across layouts and repeats: True")
    for lay in layouts:
        print(f"{lay:>20}: " + ", ".join(f"{k} {min(v):.2f}-{max(v):.2f} s" for k, v in times[lay].items()))


if __name__ == "__main__":
    main()
