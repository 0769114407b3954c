"""What a sweep spends outside its run, in a fresh process: cold (empty cache), warm with
JAX's persistent cache alone (prl_jax's program files removed, its small caches kept: the
programs are traced and lowered, XLA's compile is skipped) and warm with prl_jax's program
cache (``prl_jax.program_cache``: loaded without tracing). The warm variants are
interleaved ``--repeat`` times; each line gives the wall time of the whole process, the
group's compile_s and run_s, and the rest (wall - run_s: start-up, imports, planning,
loading or compiling, writing). The floor is what a process that only imports the sweep's
CLI, or only starts JAX's CPU backend, takes.

    python benchmarks/warm_start.py                     # fo RL, 5 seeds x 200 episodes
    python benchmarks/warm_start.py --actor prl --repeat 5
    python benchmarks/warm_start.py --figure benchmarks/warm_start.png   # and the bars, against the floors
    python benchmarks/warm_start.py --against /tmp/old   # and another checkout's rows, interleaved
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


def timed(cmd: list[str], env: dict, cwd: str) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=cwd)
    if done.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def sweep_arguments(p: argparse.ArgumentParser) -> None:
    """The measured sweep's options (also ``warm_phases.py``'s)."""
    p.add_argument("--plant", default="fo")
    p.add_argument("--actor", default="rl")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--repeat", type=int, default=3)


def sweep_flags(args) -> list[str]:
    """The sweep's command-line flags for those options: one group, no reference, no
    figures, quiet."""
    return ["--plant", args.plant, "--actor", args.actor, "--seeds", str(args.seeds), "--episodes",
            str(args.episodes), "--no-reference", "--no-figures", "--quiet"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sweep_arguments(p)
    p.add_argument("--figure", default=None, help="write a bar chart of the rest against the floors here")
    p.add_argument("--target", type=float, default=1.5, help="the target for the rest, in seconds (issue 19)")
    p.add_argument("--against", default=None, metavar="DIR",
                   help="another checkout of prl_jax: the same rows from there, interleaved with this one's")
    args = p.parse_args()
    here = str(Path(__file__).resolve().parents[1])
    trees = {"this checkout": here} | ({f"against {args.against}": str(Path(args.against).resolve())}
                                       if args.against else {})
    with tempfile.TemporaryDirectory() as tmp:
        # each checkout a cache of its own; ``python -m`` takes prl_jax from the working directory
        envs = {name: {**os.environ, "PRL_JAX_CACHE": str(Path(tmp) / f"cache{i}")} for i, name in enumerate(trees)}
        sweep = [sys.executable, "-m", "prl_jax.sweep", *sweep_flags(args)]

        def one(tree: str, label: str) -> dict:
            out, env = Path(tmp) / "out", envs[tree]
            shutil.rmtree(out, ignore_errors=True)
            if label == "warm, JAX's cache alone":
                shutil.rmtree(Path(env["PRL_JAX_CACHE"]) / "programs", ignore_errors=True)
            wall = timed([*sweep, "--out", str(out)], env, trees[tree])
            (group,) = [json.loads(f.read_text()) for f in (out / "groups").glob("*.json")]
            return {"wall": wall, "compile": group["compile_s"], "run": group["run_s"],
                    "rest": wall - group["run_s"]}

        rows = {tree: {"cold": [one(tree, "cold")]} for tree in trees}
        for _ in range(args.repeat):
            for tree in trees:
                for label in ("warm, JAX's cache alone", "warm, program cache"):
                    rows[tree].setdefault(label, []).append(one(tree, label))
        floors = {tree: {
            "python -c 'import jax; jax.devices()'": [timed([sys.executable, "-c", "import jax; jax.devices()"],
                                                            envs[tree], trees[tree]) for _ in range(args.repeat)],
            "python -c 'import prl_jax.sweep.cli'": [timed([sys.executable, "-c", "import prl_jax.sweep.cli"],
                                                           envs[tree], trees[tree]) for _ in range(args.repeat)],
        } for tree in trees}
    print(f"{args.plant} {args.actor.upper()}, {args.seeds} seeds x {args.episodes} episodes, a fresh process "
          f"each time; warm rows: median of {args.repeat} interleaved")
    for tree in trees:
        if len(trees) > 1:
            print(f"## {tree}")
        print(f"  {'':26s} {'wall':>7s} {'compile_s':>9s} {'run_s':>7s} {'rest':>7s}")
        for label, rs in rows[tree].items():
            med = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
            print(f"  {label:26s} {med['wall']:6.2f}s {med['compile']:8.2f}s {med['run']:6.2f}s {med['rest']:6.2f}s")
        for label, ts in floors[tree].items():
            print(f"  floor: {label}: {np.median(ts):.2f} s")
    rows, floor = rows["this checkout"], floors["this checkout"]
    if args.figure:  # this checkout's rows
        plot(rows, {k: float(np.median(v)) for k, v in floor.items()}, args)


def plot(rows: dict, floor: dict, args) -> None:
    """The rest of each row as a bar (compile_s and the others stacked), with the floors
    and the target as lines: what a warm start could reach at best on this machine."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = list(rows)
    med = [{k: float(np.median([r[k] for r in rows[lab]])) for k in rows[lab][0]} for lab in labels]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    y = np.arange(len(labels))
    ax.barh(y, [m["compile"] for m in med], color="tab:orange", label="compile_s (trace, lower, compile or load)")
    ax.barh(y, [m["rest"] - m["compile"] for m in med], left=[m["compile"] for m in med], color="tab:gray",
            label="the rest: start-up, imports, planning, writing")
    for (label, t), style in zip(floor.items(), (":", "--")):
        ax.axvline(t, color="k", ls=style, label=f"floor: {label.split(': ')[0]} {t:.2f} s")
    ax.axvline(args.target, color="tab:red", label=f"target {args.target:.1f} s")
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlabel("seconds of a fresh process outside the run (wall - run_s)")
    ax.set_title(f"{args.plant} {args.actor.upper()}, {args.seeds} seeds x {args.episodes} episodes: "
                 "what a sweep spends outside its run", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(args.figure, dpi=120)
    print(f"  figure: {args.figure}")


if __name__ == "__main__":
    main()
