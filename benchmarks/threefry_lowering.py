"""Threefry's CPU lowering, JAX's loop against prl_jax's unrolled one (``prl_jax.threefry``):
compile time, a training block's time per step, the kernels XLA runs per step, and whether
the trained state is bit-identical.

    python benchmarks/threefry_lowering.py                    # four tuned Fig. 3 groups, 2 repeats
    python benchmarks/threefry_lowering.py --group mr,prl,1,64,64,10 --repeat 3
    python benchmarks/threefry_lowering.py --sweep          # whole Fig. 3 groups through the CLI, ~25 min

Each measurement is a fresh process (the lowering is chosen once per process), pinned to
one core with one host device as a sweep's group runs, at XLA's default flags unless
``XLA_FLAGS`` says otherwise; the two lowerings alternate. A row: the compile of the start
program and of one block of ``--episodes`` episodes (tracing, lowering and XLA), the
block's best time of three calls per environment step, and a digest of the state after
two blocks. With ``--kernels`` a profiler trace of one block counts the kernels (XLA's
thunks) run per step, by kind, in each group's first repeat (the profiler keeps about a
million events: with ``--episodes 1`` a Fig. 3 block stays below that).

``--sweep`` measures what a user of the sweep sees instead: ``python -m prl_jax.sweep``
with ``--sweep-args`` (by default the tuned Fig. 3 mr groups of the one-layer setting,
RL x5 and PRL x10, side by side on the two cores as the fig3 preset runs them), a fresh
process and no cache per row, the lowerings alternating; each group's compile and run time
from its records, and whether every final cost is the same across rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

GROUPS = ["mr,prl,1,64,64,10", "fo,prl,2,64,64,10", "mr,rl,1,64,64,5", "fo,rl,2,64,64,5"]
SWEEP = "--options tuned --plant mr --actor rl,prl --setting 1,64,64 --temperature 0.01,0.001 --seeds 5 --episodes 300"


def measure(group: str, episodes: int, kernels: bool) -> dict:
    """One group in this process, under the lowering PRL_JAX_THREEFRY names."""
    import hashlib
    import time

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    os.environ["PRL_JAX_HOST_DEVICES"] = "1"
    from prl_jax.devices import use_host_devices
    from prl_jax.threefry import lowering, use_unrolled_threefry
    use_host_devices()
    use_unrolled_threefry()
    import jax
    import numpy as np

    from prl_jax.config import Config
    from prl_jax.train import make_trainer

    plant, actor, a_l, hid, batch, runs = group.split(",")
    config = Config(plant=plant, actor=actor, a_l=int(a_l), a_hid=int(hid), batch_size=int(batch),
                    episodes=2 * episodes, eval_every=episodes).with_options("tuned")
    trainer, hp = make_trainer(config), config.hparams()
    keys = jax.random.split(jax.random.PRNGKey(0), int(runs))
    t0 = time.perf_counter()
    start = jax.jit(jax.vmap(trainer.start, (0, None))).lower(keys, hp).compile()
    t1 = time.perf_counter()
    state, _ = start(keys, hp)
    block = jax.jit(lambda s: jax.vmap(lambda s: trainer.blocks(s, hp, 0, 1, stops=False))(s)).lower(state).compile()
    t2 = time.perf_counter()
    state = jax.block_until_ready(block(state)[0])
    steps = episodes * trainer.system.n_steps
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        out = jax.block_until_ready(block(state)[0])
        best = min(best, time.perf_counter() - t)
    digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(out))).hexdigest()[:16]
    row = {"group": group, "lowering": lowering(), "compile_start_s": t1 - t0, "compile_block_s": t2 - t1,
           "block_ms_per_step": best / steps * 1e3, "digest": digest}
    if kernels:
        row["kernels_per_step"] = kernel_counts(block, state, steps)
    return row


def kernel_counts(block, state, steps: int) -> dict:
    """Kernels (XLA:CPU thunks) run per step in one block, by kind, from a profiler trace."""
    import collections

    from group_profile import PROFILER_CAP, kernel_events, trace_events
    events = trace_events(block, state)
    truncated = len(events) >= PROFILER_CAP  # a longer block's counts would be cut
    counts = collections.Counter()
    for name, _ in kernel_events(events):
        counts["while loop" if name.startswith("while") else name.split(".")[0]] += 1
    per_step = {k: v / steps for k, v in counts.most_common()}
    return {"truncated": truncated, "all": sum(per_step.values()), **dict(list(per_step.items())[:8])}


def sweep_rows(sweep_args: str, repeat: int) -> list[dict]:
    """The sweep CLI in a fresh process per row (no cache), the lowerings alternating: wall
    time, and per group its compile and run time and a digest of its runs' final costs."""
    import hashlib
    import shlex
    import tempfile
    import time

    rows = []
    print(f"python -m prl_jax.sweep {sweep_args}; a fresh process per row, PRL_JAX_CACHE=off", flush=True)
    print(f"{'threefry':9s} {'wall':>7s}  groups (actor: compile / run)", flush=True)
    for _ in range(repeat):
        for choice in ("rolled", "unrolled"):
            with tempfile.TemporaryDirectory() as d:
                out = Path(d) / "out"
                cmd = [sys.executable, "-m", "prl_jax.sweep", *shlex.split(sweep_args), "--no-figures",
                       "--no-reference", "--quiet", "--out", str(out)]
                env = {**os.environ, "PRL_JAX_THREEFRY": choice, "PRL_JAX_CACHE": "off"}
                t = time.perf_counter()
                done = subprocess.run(cmd, env=env, capture_output=True, text=True)
                wall = time.perf_counter() - t
                if done.returncode:
                    sys.exit(f"threefry_lowering: the sweep ({choice}) failed:\n{done.stderr[-2000:]}")
                runs = json.loads((out / "results.json").read_text())["runs"]
            groups: dict = {}
            for run in sorted(runs, key=lambda r: (r["group"], r["seed"], str(r["temperature"]))):
                g = groups.setdefault(run["group"], {"actor": run["actor"], "compile_s": run["compile_s"],
                                                     "run_s": run["run_s"], "costs": []})
                g["costs"].append(run["final_cost"])
            digest = hashlib.sha256(repr(sorted((k, v["costs"]) for k, v in groups.items())).encode()).hexdigest()
            row = {"lowering": choice, "wall_s": wall, "digest": digest[:16],
                   "groups": [{k: v for k, v in g.items() if k != "costs"} for g in groups.values()]}
            rows.append(row)
            print(f"{choice:9s} {wall:6.1f}s  " + ", ".join(
                f"{g['actor']}: {g['compile_s']:.1f} / {g['run_s']:.1f} s" for g in row["groups"]), flush=True)
    same = len({r["digest"] for r in rows}) == 1
    print(f"final costs {'bit-identical' if same else 'DIFFER'} across lowerings and processes")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--group", action="append", help="plant,actor,a_l,a_hid,batch,runs (repeatable)")
    p.add_argument("--episodes", type=int, default=4, help="episodes in the timed block (default 4)")
    p.add_argument("--repeat", type=int, default=2, help="processes per group and lowering (default 2)")
    p.add_argument("--kernels", action="store_true", help="also count the kernels run per step")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument("--sweep", action="store_true", help="time whole groups through the sweep CLI instead")
    p.add_argument("--sweep-args", default=SWEEP, help=f"the sweep's arguments with --sweep (default: {SWEEP})")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(measure(args.child, args.episodes, args.kernels)))
        return
    if args.sweep:
        rows = sweep_rows(args.sweep_args, args.repeat)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return
    rows = []
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; a fresh process per row, pinned to one core, "
          f"blocks of {args.episodes} episodes, tuned option set", flush=True)
    print(f"{'group':22s} {'threefry':9s} {'compile start':>13s} {'block':>7s} {'ms/step':>8s}  digest", flush=True)
    for group in args.group or GROUPS:
        for r in range(args.repeat):
            for choice in ("rolled", "unrolled"):
                cmd = [sys.executable, __file__, "--child", group, "--episodes", str(args.episodes)]
                cmd += ["--kernels"] if args.kernels and r == 0 else []
                done = subprocess.run(cmd, env={**os.environ, "PRL_JAX_THREEFRY": choice}, capture_output=True,
                                      text=True)
                if done.returncode:
                    sys.exit(f"threefry_lowering: {group} ({choice}) failed:\n{done.stderr[-2000:]}")
                row = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append(row)
                print(f"{group:22s} {row['lowering']:9s} {row['compile_start_s']:12.2f}s {row['compile_block_s']:6.2f}s "
                      f"{row['block_ms_per_step']:8.3f}  {row['digest']}", flush=True)
                if "kernels_per_step" in row:
                    k = dict(row["kernels_per_step"])
                    cut = " (TRUNCATED: the profiler's event cap; use fewer --episodes)" if k.pop("truncated") else ""
                    print(f"    kernels per step{cut}: " + ", ".join(f"{n} {v:.0f}" for n, v in k.items()), flush=True)
    for group in args.group or GROUPS:
        mine = [r for r in rows if r["group"] == group]
        same = len({r["digest"] for r in mine}) == 1
        print(f"{group}: trained state {'bit-identical' if same else 'DIFFERS'} across lowerings and processes")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
