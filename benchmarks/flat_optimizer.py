"""Fig. 3 groups' training with Adam and the Polyak steps per parameter array (prl_jax's)
against the same steps over one flattened vector of all of a network's parameters.

    python benchmarks/flat_optimizer.py                  # three tuned groups (~3 min)
    python benchmarks/flat_optimizer.py --group mr,prl,1,64,64,10 --rounds 20

The one-layer PRL groups spend about a third of their kernel time in elementwise kernels
(group_profile.py --kernels), many of them Adam's and the targets' per-array updates of
the n_d + 1 small networks. ``optax.flatten`` runs Adam on one vector instead (a
concatenation of the gradients in, a split of the updates out); ``flat_both`` also
ravels the Polyak step. Per group, in one process pinned to one core (a sweep's device),
this compiles a block of training (``Trainer.blocks``) each way, fills each way's
buffer with one block, then calls the ways in turn ``--rounds`` times, and prints the
fastest and the median call of each, and their ratios to prl_jax's.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

GROUPS = ["mr,prl,1,64,64,10", "spring,prl,1,64,64,10", "mr,rl,1,64,64,5"]
WAYS = ("per_array", "flat_adam", "flat_both")


@contextlib.contextmanager
def using(way: str):
    """DDPG's rule built with Adam (and the Polyak step) ``way``."""
    import optax
    from jax.flatten_util import ravel_pytree

    from prl_jax.rules import ddpg, optim

    def flat_adam(hp, lr_name, n_updates):
        return optax.flatten(optim.adam(hp, lr_name, n_updates))

    def flat_polyak(target, online, tau):
        t, unravel = ravel_pytree(target)
        return unravel(optax.incremental_update(ravel_pytree(online)[0], t, tau))

    ours = ddpg.adam, ddpg.polyak
    ddpg.adam, ddpg.polyak = {"per_array": ours, "flat_adam": (flat_adam, optim.polyak),
                              "flat_both": (flat_adam, flat_polyak)}[way]
    try:
        yield
    finally:
        ddpg.adam, ddpg.polyak = ours


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    from group_profile import best_median, cpu_name, group_arguments, group_label, in_turn, one_core, parse_groups, way_blocks
    group_arguments(p, "three tuned Fig. 3 groups", rounds=10)
    args = p.parse_args()
    groups = parse_groups(args.group or GROUPS, "flat_optimizer")
    where = one_core()
    import jax
    print(f"machine: {cpu_name()}, {where}, jax {jax.__version__}; tuned option set, blocks of {args.episodes} "
          f"episodes, the ways called in turn {args.rounds} times; ms per step, best / median (ratio to per_array)",
          flush=True)
    for g in groups:
        progs, starts, steps = way_blocks(*g, args.episodes, WAYS, using)
        # a filled buffer each: the ways' optimiser states differ in layout
        states = {w: progs[w](starts[w])[0] for w in WAYS}
        times = in_turn({w: (lambda w=w: progs[w](states[w])) for w in WAYS}, args.rounds, steps)
        best, med = best_median(times)
        label = group_label(g)
        print(f"  {label:<28} " + "   ".join(
            f"{w} {best[w]:.3f} ({best[w] / best['per_array']:.3f}x) / {med[w]:.3f} ({med[w] / med['per_array']:.3f}x)"
            for w in WAYS), flush=True)


if __name__ == "__main__":
    main()
