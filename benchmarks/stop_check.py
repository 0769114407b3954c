"""What the convergence rule's chance to stop costs: a population run (the recommended
set, an evaluation every episode) without the rule, one chunk; with a rule that never
fires, one chunk per episode (how such runs were dispatched before 2026-12-24); and with
the same rule in the default chunks (``execution.converging_chunks``). The rule never
fires, so all three train the same networks; only the host's round trips differ.

    python benchmarks/stop_check.py [--episodes 1000] [--repeat 2]

Prints the run time of each (median of ``--repeat``, interleaved) and its ratio to the
run without the rule, per actor; compile time apart.
"""

from __future__ import annotations

import argparse
import platform
import statistics


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    from prl_jax.devices import use_host_devices
    n_devices = use_host_devices()
    import jax

    from prl_jax.config import Config
    from prl_jax.execution import converging_chunks, run
    print(f"{platform.processor() or platform.machine()}, {n_devices} host devices, jax {jax.__version__}; "
          f"fo, 5 seeds as one population, {args.episodes} episodes, tuned + population_every=50 + eval_every=1")
    for actor in ("rl", "prl"):
        base = Config(plant="fo", actor=actor, episodes=args.episodes).with_options(
            "tuned", population_every=50, eval_every=1)
        never = base.replace(patience=1e9)  # a rule that never fires: every chunk is a chance to stop
        cases = {"no rule, 1 chunk": (base, None), f"rule, {args.episodes} chunks (one per episode)": (never, args.episodes),
                 f"rule, {converging_chunks(args.episodes, 1)} chunks (default)": (never, None)}
        times = {name: [] for name in cases}
        compile_s = {}
        for _ in range(args.repeat):
            for name, (config, chunks) in cases.items():
                r = run(config, seeds=5, chunks=chunks)
                assert r.episodes_run == args.episodes
                times[name].append(r.run_s)
                compile_s.setdefault(name, r.compile_s)
        ref = statistics.median(times["no rule, 1 chunk"])
        for name, ts in times.items():
            t = statistics.median(ts)
            print(f"{actor.upper():3s} {name:38s} run {t:6.2f} s ({t / ref:.3f}x)  compile {compile_s[name]:.1f} s")


if __name__ == "__main__":
    main()
