"""XLA:CPU flags on one block of a one-layer PRL group: run time, and whether it learns the same.

    python benchmarks/xla_flags.py                            # mr PRL (1, 64, 64) x10, tuned, 3 repeats
    python benchmarks/xla_flags.py --group fo,prl,1,64,10 --repeats 2
    python benchmarks/xla_flags.py --only default --only "elemental emitters"

Each line is a fresh process pinned to one core with one host device (as a sweep runs a
group), ``XLA_FLAGS`` set to one candidate: it compiles a block of training
(``Trainer.blocks``: acting, buffer, sampling, updates, one evaluation) and times it,
best of 3 calls, and prints a digest of the learner after it (the same digest: the same
numbers, bit for bit). The candidates interleave, so the machine's drift spreads over
all of them.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

FLAGS = {
    "default": "",
    "copy insertion, region analysis": "--xla_cpu_copy_insertion_use_region_analysis=true",
    "XNNPACK graph fusion, greedy": "--xla_cpu_experimental_xnn_graph_fusion_mode=XNN_GRAPH_FUSION_MODE_GREEDY",
    "XNNPACK dot and eltwise fusions": "--xla_cpu_experimental_xnn_fusion_type=dot,eltwise",
    "YNNPACK + eltwise fusions": "--xla_cpu_experimental_ynn_fusion_type=+eltwise",
    "opt preset FAST_RUNTIME": "--xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_RUNTIME",
    "vector width 512": "--xla_cpu_prefer_vector_width=512",
    # XLA:CPU's multi-output fusion pass (off by default; a backend extra option, not a
    # flag of its own): one kernel for elementwise updates that share inputs, such as
    # Adam's moments and step of one array
    "multi-output fusion": "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion",
    "elemental emitters": "--xla_cpu_use_fusion_emitters=false",
    "multi-output fusion, elemental emitters":
        "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion --xla_cpu_use_fusion_emitters=false",
}

CHILD = r"""
import hashlib, os, sys, time
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
os.environ["PRL_JAX_HOST_DEVICES"] = "1"
from prl_jax.devices import use_host_devices; use_host_devices()
from prl_jax.threefry import use_unrolled_threefry; use_unrolled_threefry()
import jax, numpy as np
from prl_jax.config import Config
from prl_jax.train import make_trainer
plant, actor, a_l, hid, runs, eps = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:7])
config = Config(plant=plant, actor=actor, a_l=a_l, a_hid=hid, batch_size=hid, episodes=2 * eps,
                eval_every=eps).with_options("tuned")
trainer, hp = make_trainer(config), config.hparams()
state, _ = jax.jit(jax.vmap(trainer.start, (0, None)))(jax.random.split(jax.random.PRNGKey(0), runs), hp)
t0 = time.perf_counter()
block = jax.jit(lambda s: jax.vmap(lambda s: trainer.blocks(s, hp, 0, 1, stops=False))(s)).lower(state).compile()
compile_s = time.perf_counter() - t0
state = block(state)[0]
best = float("inf")
for _ in range(3):
    t0 = time.perf_counter(); out = jax.block_until_ready(block(state)); best = min(best, time.perf_counter() - t0)
digest = hashlib.sha1(b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(out[0].learner))).hexdigest()[:10]
print(f"{compile_s:.2f} {best * 1e3:.2f} {digest}")
"""


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--group", default="mr,prl,1,64,10", help="plant,actor,a_l,width,runs (batch = width)")
    p.add_argument("--episodes", type=int, default=2, help="episodes in the timed block")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", action="append", metavar="NAME", choices=list(FLAGS),
                   help="time only this candidate (repeatable; default all of them)")
    args = p.parse_args()
    flags = {name: FLAGS[name] for name in (args.only or FLAGS)}
    plant, actor, a_l, hid, runs = args.group.split(",")
    print(f"{plant} {actor.upper()} ({a_l}, {hid}, {hid}) x{runs}, tuned, a block of {args.episodes} episodes; "
          "fresh process per line, one core", flush=True)
    best, width = {}, max(map(len, flags))
    for rep in range(args.repeats):
        for name, extra in flags.items():
            env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {extra}".strip()}
            proc = subprocess.run([sys.executable, "-c", CHILD, plant, actor, a_l, hid, runs, str(args.episodes)],
                                  env=env, capture_output=True, text=True)
            if proc.returncode:
                lines = proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"]
                # an XLA CHECK failure's own line, not the last line of its stack trace
                last = next((ln for ln in lines if "Check failed" in ln), lines[-1])
                print(f"  {name:<{width}} failed: {last[:160]}", flush=True)
                continue
            compile_s, ms, digest = proc.stdout.split()[-3:]
            best.setdefault(name, []).append(float(ms))
            print(f"  repeat {rep}  {name:<{width}} compile {float(compile_s):5.1f} s  block {float(ms):7.1f} ms  "
                  f"learner {digest}", flush=True)
    base = min(best.get("default", [float("nan")]))
    print("best of the repeats, against the default:")
    for name, ms in best.items():
        print(f"  {name:<{width}} {min(ms):7.1f} ms  {min(ms) / base:5.3f}x")


if __name__ == "__main__":
    main()
