"""prl_jax beside a peer: rejax's TD3, SAC and PPO on a prl_jax plant, at equal env steps.

    pip install rejax        # optional; the adapter needs the gymnax extra (0.0.9 or >= 1.0)
    python benchmarks/rejax_peer.py                   # fo, 5 seeds, the tuned set's env steps
    python benchmarks/rejax_peer.py --plant mr --json peer.json

Each rejax algorithm trains on ``prl_jax.gymnax_env.GymnaxPlant`` (the five-value step
rejax 0.1.3 reads) for as many environment steps as one prl_jax run of the ``tuned`` set
takes on the plant, all seeds vmapped in one jitted program, gamma = 1 (the problem is a
finite-horizon cost), rejax's defaults otherwise. Gap = (C - C*)/C* of the deterministic
final policy (rejax's last evaluation; fo and mr start from one x0, so every evaluation
episode is the same), C* from ``prl_jax.optimal``. Compile and run time apart.
"""

from __future__ import annotations

import argparse
import json
import time

from prl_jax.devices import use_host_devices

use_host_devices()
import jax  # noqa: E402
import numpy as np  # noqa: E402

from prl_jax import optimal, systems  # noqa: E402
from prl_jax.config import Config  # noqa: E402
from prl_jax.execution import run  # noqa: E402
from prl_jax.train import env_steps  # noqa: E402


def rejax_row(name: str, env, steps: int, seeds: int, c_star: float) -> dict:
    import rejax
    cls = {"td3": rejax.TD3, "sac": rejax.SAC, "ppo": rejax.PPO}[name]
    algo = cls.create(env=env, env_params=env.default_params, total_timesteps=steps,
                      eval_freq=steps, gamma=1.0)
    train = jax.jit(jax.vmap(cls.train, in_axes=(None, 0)))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    t0 = time.perf_counter()
    compiled = train.lower(algo, keys).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, (lengths, returns) = jax.block_until_ready(compiled(algo, keys))
    run_s = time.perf_counter() - t0
    cost = -np.asarray(returns)[:, -1].mean(axis=-1)  # last evaluation, per seed
    gap = (cost - c_star) / c_star
    return {"who": f"rejax {name.upper()}", "env_steps": steps, "seeds": seeds, "gap_median": float(np.median(gap)),
            "gap_worst": float(np.max(gap)), "compile_s": compile_s, "run_s": run_s}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="fo")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--algos", default="td3,sac,ppo")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args()
    from prl_jax.gymnax_env import GymnaxPlant
    system, params = systems.make(args.plant)
    c_star = float(optimal.solve(system, params).cost)
    config = Config(plant=args.plant, actor="prl").with_options("tuned")
    steps = env_steps(config)
    rows = []
    for actor in ("rl", "prl"):
        c = config.replace(actor=actor)
        result = run(c, seeds=args.seeds)
        gap = (result.final_cost - c_star) / c_star
        rows.append({"who": f"prl_jax {actor.upper()} tuned", "env_steps": steps, "seeds": args.seeds,
                     "gap_median": float(np.median(gap)), "gap_worst": float(np.max(gap)),
                     "compile_s": result.compile_s, "run_s": result.run_s})
    env = GymnaxPlant(system, params, step_api=5)
    print(f"{args.plant}: C* = {c_star:.4f}; {steps:,} env steps per seed, {args.seeds} seeds; "
          f"jax {jax.__version__}, {len(jax.devices())} {jax.default_backend()} device(s)")
    print("| who | gap median | gap worst | compile | run |")
    print("|---|---|---|---|---|")
    show = lambda r: print(f"| {r['who']} | {100 * r['gap_median']:.1f} % | {100 * r['gap_worst']:.1f} % | "
                           f"{r['compile_s']:.1f} s | {r['run_s']:.1f} s |", flush=True)
    for r in rows:
        show(r)
    for name in args.algos.split(","):  # each row as it is measured: a rejax run takes minutes
        rows.append(rejax_row(name, env, steps, args.seeds, c_star))
        show(rows[-1])
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"plant": args.plant, "c_star": c_star, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
