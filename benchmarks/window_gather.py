"""What reading every field at every step of an n-step window costs a training block.

    python benchmarks/window_gather.py          # four tuned groups, one core, ~4 min

``rules.nstep.sample`` builds a batch of n-step windows from the replay buffer: it
gathers every field (observation, action, reward, next observation, end) at every step
of every window, and keeps the first step's observation and action and the bootstrap
step's next observation. The alternative timed here reads each field only at the steps
the batch holds. Gathers copy numbers, so the batch is the same; the block's outputs are
compared bit for bit. (2026-12-24: within the calls' spread, 0.98-1.01x; not adopted.)

In one process pinned to one core (as a sweep runs a group): a block of the tuned group
with each way, from the same filled buffer, called in turn (``group_profile.in_turn``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from group_profile import cpu_name, group_arguments, group_label, one_core, parse_groups, two_ways_in_turn, way_blocks

GROUPS = ["fo,prl,1,64,64,10", "mr,rl,1,64,64,5", "spring,prl,1,64,64,10", "mr,prl,2,128,128,10"]
WAYS = ("every_step", "needed_steps")


def needed_steps(buffer, key, count, batch_size, n, stride):
    """``nstep.sample``'s batch, each field read only at the steps the batch holds."""
    import jax.numpy as jnp

    from prl_jax import buffer as replay
    from prl_jax.rules import nstep
    # buffer.sample_windows' slots: its windows of a buffer that holds each slot's index
    slots, written = replay.sample_windows(jnp.arange(replay.capacity(buffer)), key, count, batch_size, n, stride)
    live = nstep.window_mask(buffer.done[slots], written)
    at_last = jnp.take_along_axis(slots, (jnp.sum(live, axis=-1) - 1)[:, None], axis=1)[:, 0]
    return nstep.NStepBatch(obs=buffer.obs[slots[:, 0]], action=buffer.action[slots[:, 0]],
                            rewards=buffer.reward[slots], next_obs=buffer.next_obs[at_last], live=live,
                            done=buffer.done[at_last], steps_obs=buffer.obs[slots])


@contextlib.contextmanager
def sampling(way: str):
    """``nstep.sample`` as ``way`` reads the buffer, while the block is traced."""
    from prl_jax.rules import nstep
    real = nstep.sample
    if way == "needed_steps":
        nstep.sample = needed_steps
    try:
        yield
    finally:
        nstep.sample = real


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group_arguments(p, "fo PRL, mr RL, spring PRL (1, 64, 64), mr PRL (2, 128, 128)", rounds=8)
    args = p.parse_args()
    groups = parse_groups(args.group or GROUPS, "window_gather")
    where = one_core()
    import jax
    print(f"machine: {cpu_name()}, {where}, jax {jax.__version__}; tuned option set (n_step 10)", flush=True)
    print(f"a block of {args.episodes} episodes from a filled buffer, the ways in turn {args.rounds} times:",
          flush=True)
    for g in groups:
        progs, starts, steps = way_blocks(*g, args.episodes, WAYS, sampling)
        same, best, med = two_ways_in_turn(progs, starts, WAYS, args.rounds, steps)
        label = group_label(g)
        print(f"  {label:<28} every step {best['every_step']:.3f} / {med['every_step']:.3f}   needed steps "
              f"{best['needed_steps']:.3f} / {med['needed_steps']:.3f} ms per step (best / median): "
              f"{best['needed_steps'] / best['every_step']:.3f}x / {med['needed_steps'] / med['every_step']:.3f}x; "
              f"outputs equal: {same}", flush=True)


if __name__ == "__main__":
    main()
