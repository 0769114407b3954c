"""What the per-run choice between the updated and the frozen learner costs a training block.

    python benchmarks/learn_cond.py                       # in one process: stops=True vs False, ~3 min
    python benchmarks/learn_cond.py --against ../old      # and whole runs, this checkout vs another, ~6 min

Each step of training runs the learning rule's update under a ``lax.cond``: no update
until the buffer holds a batch, and none once a run's convergence rule (``Config.patience``)
stopped it. Under the vmap over runs a condition that differs per run turns the cond into
a select between both branches' results, over the learner's whole state (parameters,
targets, optimiser moments), every step. Since 2026-12-24 the cond waits only for the
warm-up, which every run shares, and the stopped runs' choice is a select after it, left
out where no run has a convergence rule (``Trainer.blocks(..., stops=False)``, which
``execution.run`` passes where every patience is 0).

1. In one process pinned to one core (as a sweep runs a group): a block of the tuned group
   with ``stops=True`` and with ``stops=False`` from the same filled buffer, called in turn;
   the two blocks' outputs must be equal, bit for bit (no run stops at patience 0).
2. With ``--against DIR`` (a checkout of another revision, e.g. ``git worktree add ../old
   a553a6b``): ``execution.run`` of each group in fresh processes pinned to one core with one
   host device, this checkout and DIR in turn, ``--repeats`` times (as many seeds as the
   group has runs, no persistent cache); its ``run_s`` (compile apart) and whether the two
   revisions' final costs are equal.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from group_profile import cpu_name, group_arguments, group_label, one_core, parse_groups, two_ways_in_turn, way_blocks

GROUPS = ["fo,prl,1,64,64,10", "mr,rl,1,64,64,5", "spring,prl,2,64,64,10", "mr,prl,2,128,128,10"]
WAYS = ("stops", "no_stops")

RUN = """
import json, sys
from prl_jax.config import Config
from prl_jax.execution import run
plant, actor, a_l, a_hid, batch, seeds, episodes = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:8])
config = Config(plant=plant, actor=actor, a_l=a_l, a_hid=a_hid, batch_size=batch, episodes=episodes,
                eval_every=episodes).with_options("tuned")
r = run(config, seeds=seeds)
print(json.dumps({"run_s": r.run_s, "compile_s": r.compile_s, "final_cost": r.final_cost.tolist()}))
"""


def in_process(groups, episodes: int, rounds: int) -> None:
    for g in groups:
        progs, starts, steps = way_blocks(*g, episodes, WAYS, lambda way: contextlib.nullcontext(),
                                          lambda way: {"stops": way == "stops"})
        same, best, med = two_ways_in_turn(progs, starts, WAYS, rounds, steps)
        label = group_label(g)
        print(f"  {label:<28} stops=True {best['stops']:.3f} / {med['stops']:.3f}   stops=False "
              f"{best['no_stops']:.3f} / {med['no_stops']:.3f} ms per step (best / median): "
              f"{best['no_stops'] / best['stops']:.3f}x / {med['no_stops'] / med['stops']:.3f}x; "
              f"outputs equal: {same}", flush=True)


def whole_runs(groups, against: Path, episodes: int, repeats: int) -> None:
    here = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PRL_JAX_HOST_DEVICES": "1", "PRL_JAX_CACHE": "off"}
    for g in groups:
        plant, actor, a_l, a_hid, batch, runs = g
        # as many seeds as the group has runs (a Fig. 3 PRL group's 10 are 5 seeds x 2 temperatures)
        args = [plant, actor, str(a_l), str(a_hid), str(batch), str(runs), str(episodes)]
        got = {"this": [], "against": []}
        for rep in range(repeats):
            for side in (("this", "against") if rep % 2 == 0 else ("against", "this")):
                root = here if side == "this" else against
                cmd = ["taskset", "-c", "0", sys.executable, "-c", RUN, *args]
                out = subprocess.run(cmd, env={**env, "PYTHONPATH": str(root)}, cwd=root, capture_output=True,
                                     text=True, check=True)
                got[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
        run_s = {s: [r["run_s"] for r in v] for s, v in got.items()}
        same = got["this"][0]["final_cost"] == got["against"][0]["final_cost"]
        label = f"{plant} {actor.upper()} ({a_l}, {a_hid}, {batch}) x{runs} runs, {episodes} episodes"
        print(f"  {label:<44} run_s this {min(run_s['this']):.2f} / {statistics.median(run_s['this']):.2f}, "
              f"against {min(run_s['against']):.2f} / {statistics.median(run_s['against']):.2f} s (best / median): "
              f"{min(run_s['this']) / min(run_s['against']):.3f}x / "
              f"{statistics.median(run_s['this']) / statistics.median(run_s['against']):.3f}x; "
              f"final costs equal: {same}", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group_arguments(p, "fo PRL and mr RL (1, 64, 64), spring PRL (2, 64, 64), mr PRL (2, 128, 128)", rounds=10)
    p.add_argument("--against", type=Path, help="a checkout of another revision: whole runs, in turn")
    p.add_argument("--run-episodes", type=int, default=40, help="episodes of each whole run (default 40)")
    p.add_argument("--repeats", type=int, default=3, help="processes of each revision per group (default 3)")
    args = p.parse_args()
    groups = parse_groups(args.group or GROUPS, "learn_cond")
    if args.against is not None and not (args.against / "prl_jax").is_dir():
        p.error(f"--against {args.against}: not a checkout of prl_jax (no prl_jax/ in it)")
    where = one_core()
    import jax
    print(f"machine: {cpu_name()}, {where}, jax {jax.__version__}; tuned option set (patience 0)", flush=True)
    print(f"a block of {args.episodes} episodes from a filled buffer, the ways in turn {args.rounds} times:",
          flush=True)
    in_process(groups, args.episodes, args.rounds)
    if args.against is not None:
        print(f"whole runs (execution.run), fresh processes on core 0 with one host device, this checkout and "
              f"{args.against} in turn, {args.repeats} each:", flush=True)
        whole_runs(groups, args.against.resolve(), args.run_episodes, args.repeats)


if __name__ == "__main__":
    main()
