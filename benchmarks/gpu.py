"""Training speed on whatever accelerator JAX sees (a GPU when one is there), in a few minutes.

    python benchmarks/gpu.py                  # the three cases below, best of 2 runs each
    python benchmarks/gpu.py --quick          # a tenth of the episodes (a check that it runs)
    python benchmarks/gpu.py --json gpu.json

Cases (compile time and run time apart; updates/s = gradient updates of all runs / run time):
  headline   fo RL, 5 seeds x 200 episodes, (2, 64) networks, batch 64 (the CPU headline)
  wide       mr PRL, 5 seeds x 2 temperatures x 200 episodes, (2, 128) networks, batch 128
             (Fig. 3's 128-wide setting: one grid x seeds program)
  seeds      fo RL, 100 seeds x 100 episodes in one program

On a CPU machine the same script runs on the host devices (one per core), so the team can
put a GPU's figures beside this machine's, measured by the same code.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

from prl_jax.devices import use_host_devices

use_host_devices()  # on a CPU: one host device per core; on a GPU: the GPU(s), unchanged
import jax  # noqa: E402

from prl_jax.config import (
    Config,  # noqa: E402
    stack_hparams,  # noqa: E402
)
from prl_jax.execution import run  # noqa: E402
from prl_jax.train import env_steps  # noqa: E402


def _updates_per_run(config: Config) -> int:
    """Gradient updates of one run, as ``make_trainer`` counts them."""
    n_envs, bs = config.n_envs, config.batch_size
    return max(env_steps(config) // n_envs - -(-bs // n_envs) + 1, 1)


def case(name: str, config: Config, seeds: int, grid=None, repeat: int = 2) -> dict:
    n_grid = 1 if grid is None else len(next(iter(grid.values())))
    first = run(config, seeds=seeds, grid=grid)
    best = min([first.run_s] + [run(config, seeds=seeds, grid=grid).run_s for _ in range(repeat - 1)])
    n_upd = n_grid * seeds * _updates_per_run(config)
    row = {"case": name, "plant": config.plant, "actor": config.actor, "runs": n_grid * seeds,
           "episodes": config.episodes, "width": config.a_hid, "batch": config.batch_size,
           "compile_s": first.compile_s, "run_s": best, "updates": n_upd, "updates_per_s": n_upd / best}
    print(f"{name:9s} {config.plant} {config.actor.upper():3s} {n_grid * seeds:3d} runs x {config.episodes} "
          f"episodes, width {config.a_hid}: compile {first.compile_s:6.1f} s, run {best:7.2f} s, "
          f"{n_upd / best:12,.0f} updates/s", flush=True)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a tenth of the episodes")
    p.add_argument("--only", default="headline,wide,seeds", help="comma-separated cases")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args()
    scale = 10 if args.quick else 1
    devices = jax.devices()
    print(f"jax {jax.__version__}, backend {jax.default_backend()}, {len(devices)} device(s): "
          f"{devices[0].device_kind}; host {platform.processor() or platform.machine()}")
    only = args.only.split(",")
    rows = []
    if "headline" in only:
        c = Config(plant="fo", actor="rl", episodes=200 // scale, a_l=2, a_hid=64, c_l=2, c_hid=64, batch_size=64)
        rows.append(case("headline", c, 5))
    if "wide" in only:
        c = Config(plant="mr", actor="prl", episodes=200 // scale, a_l=2, a_hid=128, c_l=2, c_hid=128,
                   batch_size=128)
        grid = stack_hparams([c.replace(temperature=t) for t in (0.01, 0.001)])
        rows.append(case("wide", c, 5, grid=grid))
    if "seeds" in only:
        c = Config(plant="fo", actor="rl", episodes=100 // scale, a_l=2, a_hid=64, c_l=2, c_hid=64, batch_size=64)
        rows.append(case("seeds", c, 100, repeat=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"jax": jax.__version__, "backend": jax.default_backend(), "devices": len(devices),
                       "device_kind": devices[0].device_kind, "rows": rows, "time": time.time()}, f, indent=1)


if __name__ == "__main__":
    main()
