"""HJB residuals of learned value functions V = -Q(x, t, mu(x, t)) from a sweep.

    python experiments/hjb_check.py experiments/fig3-paper --plant fo

It needs the sweep's trained parameters (``params/``), which a sweep writes but the
committed runs leave out: rerun the sweep (or resume it) first.

For the best seed of each algorithm on the plant: V(x0, 0) of the critic against the
cost C its own deterministic policy achieves (a critic that fits Q^mu gives V(x0, 0) ~ C)
and against C*; the policy's HJB residual and its one-step Bellman residual along its
own trajectory and along the optimal one, per region; and, for 1-D plants, a heat map of
the residual over (t, x) with the interface, the learned and the optimal trajectory.
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from prl_jax import hjb
from prl_jax.execution import evaluate
from prl_jax.plots.trajectories import best_runs
from prl_jax.records import load_policy


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir")
    p.add_argument("--plant", default="fo")
    args = p.parse_args()
    out = Path(args.sweep_dir)
    runs = [r for r in json.loads((out / "results.json").read_text())["runs"]
            if r["plant"] == args.plant and not r["diverged"]]
    ref_path = next((out / "reference").glob(f"{args.plant}_dt*.json"))
    reference = json.loads(ref_path.read_text())
    for algo, r in best_runs(runs).items():
        trainer, actor, critic = load_policy(out, r)
        system, params = trainer.system, trainer.params
        policy = lambda obs, a=actor: trainer.policy(a, obs)[0]
        V = hjb.value_from_critic(partial(trainer.q_value, critic), policy)
        ev = evaluate(trainer, actor)
        v0 = float(V(params.x0, jnp.zeros(())))
        print(f"\n{args.plant} {algo.upper()} {r['setting']} seed {r['seed']}: policy C = {ev['cost']:.4f}, "
              f"critic V(x0, 0) = {v0:.4f}, C* = {reference['cost']:.4f}")
        for label, states in (("own trajectory", ev["states"]), ("optimal trajectory", reference["states"])):
            for kind in ("hjb", "bellman"):
                res, modes = hjb.along_trajectory(V, system, params, np.asarray(states), kind=kind, policy=policy)
                stats = hjb.region_stats(res, modes, system)
                cells = "  ".join(f"{name}: n={s['count']} mean|R|={s['mean_abs']:.3g} max|R|={s['max_abs']:.3g}"
                                  for name, s in stats.items())
                print(f"  {kind:7s} residual of the policy along the {label}: {cells}")
        if system.n_x == 1:
            path = out / f"hjb_{args.plant}_{algo}.png"
            from prl_jax.plots.hjb import residual_map
            lo = float(min(np.min(ev["states"]), np.min(reference["states"]))) - 0.5
            hi = float(max(np.max(ev["states"]), np.max(reference["states"]))) + 0.5
            residual_map(V, system, params, path, x_range=(lo, hi), policy=policy,
                         trajectories={f"{algo.upper()} (learned)": ev["states"],
                                       "optimal": np.asarray(reference["states"])},
                         title=f"{args.plant} {algo.upper()}: V = -Q(x, t, mu), residual of mu")
            print(f"  heat map: {path}")


if __name__ == "__main__":
    main()
