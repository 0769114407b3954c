"""How fast the training's arithmetic lets a run be on this machine: a floor under run time.

    python benchmarks/roofline.py                      # fig3 with both option sets, and fo RL
    python benchmarks/roofline.py --torch --json roofline.json   # + the PyTorch DDPG, same run

1. rates, every device busy at once (the sweep runs one group per device, ``run`` shards
   its runs over all): *peak*, a large float32 matmul per device, the most this machine
   does with this arithmetic; *shapes*, a scan of batched (runs, batch, width) @
   (runs, width, width) products with tanh, the matmuls an update is made of, for the
   runs per device and the widths of the sweeps;
2. work: the FLOPs of one update of every group (XLA cost analysis of the learning
   rule's update, unbatched), times its runs and its updates. Acting, evaluations and the
   replay buffer are left out, so the work is a lower bound;
3. floors: work / rate per group, and for a sweep the larger of (total work) / (all
   devices) and its longest group on one device: no schedule of the groups finishes
   sooner, with no compile time and no start-up. At *peak* that is a hard floor for this
   arithmetic here; at *shapes* it is what the matmuls of these shapes allow XLA;
4. start-up: a fresh process that imports prl_jax's trainer and starts JAX's devices.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from prl_jax.devices import use_host_devices  # noqa: E402

use_host_devices()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from prl_jax import buffer as replay  # noqa: E402
from prl_jax import presets  # noqa: E402
from prl_jax.sweep import runner  # noqa: E402
from prl_jax.train import env_steps, make_trainer  # noqa: E402

BATCH = 64
STEPS = 2000  # scan length of the ceiling's matmul chain


def all_devices_rate(fn, make_args, flop: float) -> float:
    """FLOP/s of all devices together, each running ``fn`` on its own arguments (its own
    program, all dispatched at once, timed until all are done; best of 3)."""
    progs, args = [], []
    for d in jax.devices():
        a = jax.device_put(make_args(), d)
        progs.append(jax.jit(fn).lower(*a).compile())
        args.append(a)
    jax.block_until_ready([p(*a) for p, a in zip(progs, args)])  # warm
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready([p(*a) for p, a in zip(progs, args)])
        best = min(best, time.perf_counter() - t0)
    return jax.device_count() * flop / best


def peak(n: int = 2048, reps: int = 10) -> float:
    """A large float32 matmul, ``reps`` times in one program per device."""
    def mm(a):
        return jax.lax.fori_loop(0, reps, lambda i, x: (x @ a) * (1.0 / n), a)
    return all_devices_rate(mm, lambda: (jnp.ones((n, n)),), 2 * n ** 3 * reps)


def shapes(runs_per_device: int, width: int, batch: int = BATCH) -> float:
    """A chain of batched matmuls of an update's shape, per device."""
    def chain(x, w):
        return jax.lax.scan(lambda h, _: (jnp.tanh(jnp.einsum("rbi,rij->rbj", h, w)), None), x, None,
                            length=STEPS)[0]
    make = lambda: (jnp.ones((runs_per_device, batch, width)), jnp.full((runs_per_device, width, width), 1 / width))
    return all_devices_rate(chain, make, 2 * runs_per_device * batch * width * width * STEPS)


def startup_s(repeat: int = 3) -> float:
    """Fastest of ``repeat`` fresh processes that import the trainer and start JAX."""
    code = ("from prl_jax.devices import use_host_devices; use_host_devices()\n"
            "import jax, prl_jax.execution\njax.devices()")
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


def update_flops(config) -> float:
    """FLOPs of one learning-rule update of ``config`` (XLA cost analysis)."""
    trainer = make_trainer(config)
    rule, hp = trainer.rule, config.hparams()
    state = rule.init(jax.random.PRNGKey(0), hp)
    record = rule.record(*(jnp.zeros(s) for s in ((trainer.system.obs_dim,), (trainer.system.n_u,), (),
                                                   (trainer.system.obs_dim,), ())))
    buf = replay.add(replay.init(config.buffer_size, record), 0,
                     jax.tree.map(lambda a: jnp.zeros((config.batch_size,) + a.shape, a.dtype), record))
    batch = rule.sample(buf, jax.random.PRNGKey(1), jnp.int32(config.batch_size))
    compiled = jax.jit(lambda s, b, k: rule.update(s, b, k, hp)).lower(state, batch, jax.random.PRNGKey(2)).compile()
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return float(ca["flops"])


def sweep_floor(name: str, options: str, rates: dict) -> dict:
    """Work and floors of every group of a preset run with an option set; ``rates`` maps
    'peak' and (runs per device, width) to all-device FLOP/s."""
    specs = presets.expand({**presets.PRESETS[name], "options": options})
    n_dev = jax.device_count()
    rows, flops_cache = [], {}
    for g in runner.group_runs(specs):
        c = g.configs[0]
        if c.static_key() not in flops_cache:
            flops_cache[c.static_key()] = update_flops(c)
        f = flops_cache[c.static_key()]
        n_runs = len(g.configs) * len(g.seeds)
        updates = env_steps(c) // c.n_envs
        work = f * n_runs * updates
        if (n_runs, c.a_hid) not in rates:  # a group size or width the table did not measure
            rates[(n_runs, c.a_hid)] = shapes(n_runs, c.a_hid)
        rows.append({"group": g.label(), "runs": n_runs, "updates_per_run": updates, "mflop_per_update": f / 1e6,
                     "work_tflop": work / 1e12, "floor_peak_s": work / (rates["peak"] / n_dev),
                     "floor_shapes_s": work / (rates[(n_runs, c.a_hid)] / n_dev)})
    total = sum(r["work_tflop"] for r in rows) * 1e12
    out = {"groups": rows, "work_tflop": total / 1e12}
    for kind in ("peak", "shapes"):
        per_group = [r[f"floor_{kind}_s"] for r in rows]
        out[f"floor_{kind}_s"] = max(sum(per_group) / n_dev, max(per_group))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.add_argument("--torch", action="store_true", help="also time the PyTorch DDPG (torch must be installed)")
    args = p.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} JAX devices "
          f"({jax.devices()[0].platform}), jax {jax.__version__}", flush=True)
    out: dict = {"rates_gflops": {}}

    print("\n== rates, every device busy ==", flush=True)
    rates = {"peak": peak()}
    out["rates_gflops"]["peak (2048 x 2048 matmul)"] = rates["peak"] / 1e9
    print(f"peak: 2048 x 2048 float32 matmul on every device: {rates['peak'] / 1e9:6.1f} GFLOP/s", flush=True)
    for runs in (3, 5, 10):
        for width in (64, 128):
            rates[(runs, width)] = shapes(runs, width)
            out["rates_gflops"][f"{runs} runs/device, width {width}"] = rates[(runs, width)] / 1e9
            print(f"shapes: {runs:2d} runs per device x ({BATCH} x {width}) @ ({width} x {width}), chained: "
                  f"{rates[(runs, width)] / 1e9:6.1f} GFLOP/s", flush=True)
    out["startup_s"] = startup_s()
    print(f"start-up: a fresh process importing the trainer and starting JAX: {out['startup_s']:.2f} s", flush=True)

    print("\n== fo RL, 5 seeds x 200 episodes, (2, 64) networks, batch 64: the headline run ==", flush=True)
    from prl_jax.config import Config
    c = Config(plant="fo", actor="rl")
    f = update_flops(c)
    updates = env_steps(c)
    padded = -(-5 // jax.device_count()) * jax.device_count()  # run() pads the run axis to the devices
    work = f * padded * updates
    fo = {"mflop_per_update": f / 1e6, "runs_computed": padded, "updates_per_run": updates,
          "work_tflop": work / 1e12, "floor_peak_s": work / rates["peak"],
          "floor_shapes_s": work / rates[(padded // jax.device_count(), 64)]}
    out["fo_rl"] = fo
    print(f"{f / 1e6:.2f} MFLOP per update x {updates} updates x {padded} runs (5 seeds padded to the devices)"
          f" = {work / 1e12:.3f} TFLOP: run time >= {fo['floor_peak_s']:.2f} s at peak, "
          f">= {fo['floor_shapes_s']:.2f} s at the rate of its shapes", flush=True)
    fo["end_to_end_floor_s"] = out["startup_s"] + fo["floor_peak_s"]
    print(f"end to end (start-up + run at peak, no compile) >= {fo['end_to_end_floor_s']:.2f} s", flush=True)
    if args.torch:
        sys.path.insert(0, str(Path(__file__).parent))
        try:
            import torch_ddpg
        except ImportError:
            sys.exit("roofline: --torch needs torch (pip install torch); run without --torch")
        t = torch_ddpg.run(5, 200)
        fo["torch_s"], fo["torch_50x_budget_s"] = t["run_s"], t["run_s"] / 50
        fo["speedup_bound"] = t["run_s"] / fo["end_to_end_floor_s"]
        print(f"PyTorch {t['torch']} sequential DDPG, same run: {t['run_s']:.1f} s, so 50x is "
              f"{fo['torch_50x_budget_s']:.2f} s end to end; the floor allows at most "
              f"{fo['speedup_bound']:.1f}x", flush=True)

    for options in ("paper", "tuned"):
        print(f"\n== fig3 preset, --options {options}: one group per device ==", flush=True)
        r = sweep_floor("fig3", options, rates)
        out[f"fig3_{options}"] = r
        for g in r["groups"]:
            print(f"  {g['group']:<40} {g['runs']:3d} runs x {g['updates_per_run']:6d} updates x "
                  f"{g['mflop_per_update']:6.2f} MFLOP = {g['work_tflop']:6.2f} TFLOP   floor "
                  f"{g['floor_peak_s']:5.0f} s at peak, {g['floor_shapes_s']:5.0f} s at its shapes' rate")
        print(f"total {r['work_tflop']:.1f} TFLOP: training >= {r['floor_peak_s'] / 60:.1f} min at peak, "
              f">= {r['floor_shapes_s'] / 60:.1f} min at the shapes' rates, on {jax.device_count()} devices",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
