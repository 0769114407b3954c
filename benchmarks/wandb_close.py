"""How often an offline W&B run file is incomplete right after the tracker closes: the
tracker's own ``close()`` (which waits for W&B's service) against ``run.finish()`` alone,
each writing the tracker test's scalars and reading them back at once. Load the machine
(e.g. three busy loops on two cores) to see the race.

    python benchmarks/wandb_close.py --tries 50            # close(), as the sweep uses it
    python benchmarks/wandb_close.py --tries 50 --finish-only
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from prl_jax import trackers


def one(logdir: Path, finish_only: bool) -> int:
    wb = trackers.make("wandb", logdir)
    g = np.array([[1.5, 2.5, 3.5], [4.0, 5.0, 6.0]])
    wb(10, {"episodes": 20, "C": g, "critic_loss": g / 10}, run="fo PRL T=0.01")
    wb(5, {"episodes": 20, "C": np.array([7.0, 8.0])}, run="mr RL")
    wb(20, {"episodes": 20, "C": g - 1, "critic_loss": g / 20}, run="fo PRL T=0.01")
    if finish_only:
        wb.run.finish()
    else:
        wb.close()
    return len(trackers.read_wandb(logdir))  # 14 series when the file is complete


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tries", type=int, default=50)
    parser.add_argument("--finish-only", action="store_true", help="run.finish() without the tracker's wait")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        t, counts = time.perf_counter(), [one(Path(d) / str(i), args.finish_only) for i in range(args.tries)]
    print(f"{'run.finish() alone' if args.finish_only else 'close()'}: {sum(c < 14 for c in counts)} of "
          f"{args.tries} files incomplete right after it (series read back: {sorted(set(counts))}); "
          f"{(time.perf_counter() - t) / args.tries:.2f} s a try")
