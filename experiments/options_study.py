"""Which exposed options move the optimality gap? RL next to PRL, on fo and mr.

    python experiments/options_study.py                 # fo 500 / mr 300 episodes, 5 seeds
    python experiments/options_study.py --episodes-scale 0.2   # a fast look

For each plant and algorithm, the paper's defaults (Fig. 3 setting (2, 64, 64), T = 0.01,
sigma = 0.05, gamma = 1) and one-at-a-time changes of sigma, gamma, T (PRL), the x0
perturbation, time normalisation and the episode count. The traced options (sigma,
gamma, T) of one plant x algorithm are one compiled program. Prints, per option set,
the final deterministic cost C per seed, the median gap (C - C*)/C* against the discrete
optimum, and on fo how many seeds' final policies never cross x = 1 (the basin of the
local optimum C = 6.94) and how many end within 0.05 of 6.94. No option uses knowledge
of the optimal trajectory.
"""

from __future__ import annotations

import argparse
import json
import time

import prl_jax  # noqa: F401  -- one host device per core
import jax
import numpy as np

from prl_jax import optimal, systems
from prl_jax.train import Config, run, stack_hparams

EPISODES = {"fo": 500, "mr": 300}
TRACED = [("paper defaults", {}), ("sigma 0.15", {"sigma": 0.15}), ("sigma 0.3", {"sigma": 0.3}),
          ("gamma 0.99", {"gamma": 0.99}), ("T 0.1", {"temperature": 0.1}), ("T 1.0", {"temperature": 1.0})]
SHAPED = [("x0 noise 0.2", {"x0_noise": 0.2}), ("t / t_f", {"normalize_time": True}),
          ("2x episodes", {"episodes": 2})]
LOCAL_FO = 6.94


def never_crosses(result) -> np.ndarray:
    """Per run: does the final deterministic trajectory stay in the first region?"""
    evaluate = jax.jit(jax.vmap(result.trainer.evaluate))
    flat = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[result.final_cost.ndim:]), result.actor_params)
    modes = np.asarray(evaluate(flat).modes)
    return np.all(modes == 0, axis=-1).reshape(result.final_cost.shape)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes-scale", type=float, default=1.0)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--plants", default="fo,mr")
    p.add_argument("--json", help="write the rows to this file")
    args = p.parse_args()
    rows = []
    for plant in args.plants.split(","):
        c_star = optimal.solve(*systems.make(plant)).cost
        episodes = max(10, int(round(EPISODES[plant] * args.episodes_scale / 10)) * 10)
        print(f"\n{plant}: C* = {c_star:.4f}, {episodes} episodes, {args.seeds} seeds", flush=True)
        for algo in ("rl", "prl"):
            base = Config(plant=plant, algo=algo, episodes=episodes)
            traced = [(n, o) for n, o in TRACED if algo == "prl" or "temperature" not in o]
            t0 = time.perf_counter()
            res = run(base, seeds=args.seeds, grid=stack_hparams([base.replace(**o) for _, o in traced]))
            crossing = never_crosses(res)
            sets = [(n, res.final_cost[i], crossing[i]) for i, (n, _) in enumerate(traced)]
            for name, o in SHAPED:
                o = {k: (v * episodes if k == "episodes" else v) for k, v in o.items()}
                r = run(base.replace(**o), seeds=args.seeds)
                sets.append((name, r.final_cost, never_crosses(r)))
            for name, costs, stays in sets:
                gaps = (np.asarray(costs) - c_star) / c_star
                row = {"plant": plant, "algo": algo, "options": name, "costs": [float(c) for c in costs],
                       "median_gap": float(np.median(gaps)), "best_gap": float(np.min(gaps)),
                       "near_local_6.94": int(np.sum(np.abs(np.asarray(costs) - LOCAL_FO) < 0.05))
                       if plant == "fo" else None,
                       "never_cross": int(np.sum(stays)) if plant == "fo" else None}
                rows.append(row)
                print(f"  {algo.upper():3s} {name:15s} C = {np.round(np.sort(costs), 3)}  median gap "
                      f"{100 * row['median_gap']:6.1f} %  best {100 * row['best_gap']:5.1f} %"
                      + (f"  never cross x=1: {row['never_cross']}, near 6.94: {row['near_local_6.94']}"
                         if plant == "fo" else ""), flush=True)
            print(f"  ({algo.upper()} on {plant}: {time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
