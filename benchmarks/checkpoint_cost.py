"""What checkpoints inside a run cost: the same run in 10 chunks without checkpoints, with the
checkpointed program but no checkpoint due (the chunk does not donate its carry), and with
a checkpoint after every chunk (the sweep's default); the three interleaved ``--repeat``
times in one process, best and median of each.

    python benchmarks/checkpoint_cost.py                    # fo RL, 5 seeds x 200 episodes
    python benchmarks/checkpoint_cost.py --plant mr --actor prl --buffer-size 100000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from prl_jax import checkpoints
from prl_jax.config import Config
from prl_jax.devices import use_host_devices
from prl_jax.execution import launch, run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="fo")
    p.add_argument("--actor", default="rl")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--buffer-size", type=int, default=None)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    n_devices = use_host_devices()
    extra = {} if args.buffer_size is None else {"buffer_size": args.buffer_size}
    config = Config(plant=args.plant, actor=args.actor, episodes=args.episodes, **extra)
    n_chunks = 10
    every = {"none": None, "no donation": n_chunks + 1, "every chunk": 1}
    times = {name: [] for name in every}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.npz"
        variant = lambda name: run(config, seeds=args.seeds, chunks=n_chunks, checkpoint_every=every[name] or 1,
                                   checkpoint=None if every[name] is None else path)
        for name in every:  # compile each program once
            variant(name)
        for _ in range(args.repeat):
            for name in every:
                times[name].append(variant(name).run_s)
        # one checkpoint written by hand, for its size and its write time
        job = launch(config, seeds=args.seeds, chunks=n_chunks)
        job.result()
        t0 = time.perf_counter()
        checkpoints.save(path, key="-", chunks_done=n_chunks, state=job.state, hp=job.hp, parts=job.parts)
        save_s = time.perf_counter() - t0
        size = path.stat().st_size
    print(f"{args.plant} {args.actor.upper()}, {args.seeds} seeds x {args.episodes} episodes in {n_chunks} chunks, "
          f"{n_devices} host device(s); run time of {args.repeat} interleaved repeats")
    base = np.median(times["none"])
    for name, t in times.items():
        print(f"  {name:12s} best {min(t):6.2f} s, median {np.median(t):6.2f} s ({np.median(t) / base:.3f}x); "
              f"all {np.round(t, 2).tolist()}")
    print(f"  one checkpoint: {size / 1e6:.1f} MB, written in {1000 * save_s:.0f} ms (fetch + npz + fsync), "
          f"in a thread of its own while the next chunk runs")


if __name__ == "__main__":
    main()
