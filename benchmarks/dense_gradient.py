"""Fig. 3 groups' training with ``networks.Dense``'s weight gradient against autodiff's.

    python benchmarks/dense_gradient.py                  # six tuned groups (~6 min)
    python benchmarks/dense_gradient.py --group mr,prl,1,64,64,10 --rounds 20
    python benchmarks/dense_gradient.py --sweep          # mr's 64-unit PRL groups through the CLI (~6 min)

``prl_jax.networks.Dense`` computes a layer's weight gradient over a row-major copy of
x^T, which XLA:CPU runs in YNNPACK; autodiff's ``x^T g`` (``flax.linen.Dense``, the same
parameters) runs in XLA's own dot emitter (``weight_gradient_layout.py`` times the
products alone). Per group, in one process pinned to one core (a sweep's device), this
compiles a block of training (``Trainer.blocks``: acting, buffer, sampling, updates, one
evaluation) each way from the same state, then calls the two in turn, ``--rounds``
times: the machine's drift, up to 1.3x within an hour here, falls on both alike. Prints
the fastest and the median call of each way and their ratios.

``--sweep``: the same two ways on a sweep, as users run it (both host devices, the two
groups side by side): mr's PRL groups at (2, 64, 64) and (1, 64, 64), tuned, 5 seeds x
100 episodes, 2 temperatures, each way with a program cache of its own (the two ways'
programs share prl_jax's code fingerprint), cold once each and then warm twice each in
turn; prints each sweep's groups' run times.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: tuned Fig. 3 groups: the three one-layer PRL ones, a two-layer PRL, a one-layer RL and
#: a 128-wide PRL (the longest groups of the sweep)
GROUPS = ["fo,prl,1,64,64,10", "mr,prl,1,64,64,10", "spring,prl,1,64,64,10", "spring,prl,2,64,64,10",
          "mr,rl,1,64,64,5", "mr,prl,2,128,128,10"]
WAYS = ("autodiff", "dense")


SWEEP = ["--plant", "mr", "--actor", "prl", "--setting", "2,64,64", "--setting", "1,64,64", "--temperature", "0.01,0.001",
         "--seeds", "5", "--episodes", "100", "--options", "tuned", "--no-reference", "--no-figures", "--quiet"]


@contextlib.contextmanager
def using(way: str):
    """Programs traced inside train with the weight gradient ``way``: for autodiff's,
    ``networks.Dense`` is ``flax.linen.Dense`` (MLP reads the name when traced)."""
    import flax.linen as nn

    from prl_jax import networks
    ours = networks.Dense
    networks.Dense = nn.Dense if way == "autodiff" else ours
    try:
        yield
    finally:
        networks.Dense = ours


def sweeps() -> None:
    """Each way's sweep cold, then both warm in turn, twice; each group's run time."""
    with tempfile.TemporaryDirectory() as d:
        for i, way in enumerate(("autodiff", "dense", "dense", "autodiff", "autodiff", "dense")):
            out = f"{d}/out_{i}"
            env = {**os.environ, "PRL_JAX_CACHE": f"{d}/cache_{way}"}
            code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import dense_gradient\n"
                    f"from prl_jax.sweep.cli import main\n"
                    f"with dense_gradient.using({way!r}):\n    rc = main({SWEEP + ['--out', out]!r})\nsys.exit(rc)")
            done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
            if done.returncode:
                sys.exit(f"dense_gradient: the {way} sweep failed:\n{done.stderr[-2000:]}")
            groups = sorted((json.loads(f.read_text()) for f in Path(out, "groups").glob("*.json")), key=lambda g: g["label"])
            print(f"  {'cold' if i < 2 else 'warm'} {way:<8} " + ", ".join(
                f"{g['label'].split(' T=')[0]}: compile {g['compile_s']:.1f} s, run {g['run_s']:.2f} s" for g in groups),
                  flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    from group_profile import best_median, cpu_name, group_arguments, group_label, in_turn, one_core, parse_groups, way_blocks
    group_arguments(p, "six tuned Fig. 3 groups", rounds=10)
    p.add_argument("--sweep", action="store_true", help="time the two ways on a sweep of mr's 64-unit PRL groups")
    args = p.parse_args()
    if args.sweep:
        print(f"machine: {cpu_name()}, both host devices; python -m prl_jax.sweep {' '.join(SWEEP)}", flush=True)
        return sweeps()
    groups = parse_groups(args.group or GROUPS, "dense_gradient")
    one_core()
    import jax
    print(f"machine: {cpu_name()}, one core, jax {jax.__version__}; tuned option set, blocks of {args.episodes} "
          f"episodes, the two ways called in turn {args.rounds} times; ms per step", flush=True)
    print(f"  {'group':<28} {'autodiff best':>13} {'dense best':>10} {'ratio':>6}   {'autodiff median':>15} "
          f"{'dense median':>12} {'ratio':>6}", flush=True)
    for g in groups:
        progs, starts, steps = way_blocks(*g, args.episodes, WAYS, using)
        state = progs["autodiff"](starts["autodiff"])[0]  # the same filled buffer and networks for both
        times = in_turn({w: (lambda w=w: progs[w](state)) for w in WAYS}, args.rounds, steps)
        best, med = best_median(times)
        label = group_label(g)
        print(f"  {label:<28} {best['autodiff']:13.3f} {best['dense']:10.3f} {best['dense'] / best['autodiff']:5.3f}x"
              f"   {med['autodiff']:15.3f} {med['dense']:12.3f} {med['dense'] / med['autodiff']:5.3f}x", flush=True)


if __name__ == "__main__":
    main()
