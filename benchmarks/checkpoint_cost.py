"""What checkpoints inside a run cost: the same run in 10 chunks without and with a
checkpoint after every chunk (the sweep's default), best of ``--repeat`` each, in one process.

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
from prl_jax.devices import use_host_devices
from prl_jax.train import Config, launch, run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plant", default="fo")
    p.add_argument("--actor", default="rl")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--buffer-size", type=int, default=None)
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    n_devices = use_host_devices()
    extra = {} if args.buffer_size is None else {"buffer_size": args.buffer_size}
    config = Config(plant=args.plant, actor=args.actor, episodes=args.episodes, **extra)
    n_chunks = 10
    run(config, seeds=args.seeds, chunks=n_chunks)  # compile once; both variants share the programs
    times = {"none": [], "every chunk": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.npz"
        for _ in range(args.repeat):
            for name in times:
                t0 = time.perf_counter()
                result = run(config, seeds=args.seeds, chunks=n_chunks,
                             checkpoint=path if name != "none" else None)
                times[name].append((time.perf_counter() - t0, result.run_s))
        # one checkpoint written by hand, for its size and its write time
        job = launch(config, seeds=args.seeds, chunks=n_chunks)
        job.result()
        t0 = time.perf_counter()
        checkpoints.save(path, key="-", chunks_done=n_chunks, state=job.state, hp=job.hp, parts=job.parts)
        save_s = time.perf_counter() - t0
        size = path.stat().st_size
    none, ck = (min(t[1] for t in times[k]) for k in times)
    print(f"{args.plant} {args.actor.upper()}, {args.seeds} seeds x {args.episodes} episodes in {n_chunks} chunks, "
          f"{n_devices} host device(s); run time best of {args.repeat}")
    print(f"  no checkpoints:         {none:.2f} s")
    print(f"  checkpoint every chunk: {ck:.2f} s  ({ck / none:.3f}x, {1000 * (ck - none) / (n_chunks - 1):.0f} ms "
          f"per checkpoint; {n_chunks - 1} written)")
    print(f"  one checkpoint: {size / 1e6:.1f} MB, written in {1000 * save_s:.0f} ms "
          f"(fetch + npz + fsync); all times: {np.round([t[1] for k in times for t in times[k]], 2).tolist()}")


if __name__ == "__main__":
    main()
