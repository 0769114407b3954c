"""Where a Fig. 3 group's time goes, on one core, against the rates of its own matmul shapes.

    python benchmarks/group_profile.py                 # four tuned Fig. 3 groups
    python benchmarks/group_profile.py --group mr,prl,2,128,128,10

A sweep runs one group per device, and on a CPU one device is one core, so the process
pins itself to one core before JAX starts (where the OS allows it). In the same run, per group:

1. rates of its shapes, (runs, batch, width) chained: the forward product the roofline's
   *shapes* rate is (``rbi,rij->rbj``), and the two of a layer's backward pass, the
   input gradient (``rbj,rij->rbi``) and the weight gradient (``rbi,rbj->rij``); a dense
   layer's forward and backward do equal FLOPs in each, so their harmonic mean is the
   rate of a layer trained at these shapes;
2. a block of training (``Trainer.blocks``: acting, buffer, sampling, updates, one
   evaluation), then the same number of updates alone (sampling from the block's buffer),
   then updates on one fixed batch, and one evaluation: what is left of the block after
   the updates is acting and the buffer's writes, and sampling is the difference between
   the two update scans; and, alone, the update's Adam steps and Polyak averages of the
   actor and the critic (a DDPG-family rule's state);
3. the update's FLOPs (XLA's cost analysis, as ``roofline.py``) over each time: the rate
   reached, and its share of the forward rate and of the layer rate;
4. with ``--kernels``: a profiler trace of one block, its kernels' (XLA:CPU thunks') time
   per step by kind (``ynn_fusion``: YNNPACK's matmuls; ``dot``: XLA's own; the rest
   elementwise fusions, copies and gathers), and the slowest dots with their shapes and the
   layer they belong to.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import NamedTuple

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# Fig. 3 groups of the tuned set: (plant, actor, a_l, a_hid, batch, runs); one-layer and
# 128-wide ones, RL and PRL
GROUPS = [("fo", "prl", 1, 64, 64, 10), ("mr", "rl", 1, 64, 64, 5), ("fo", "prl", 2, 64, 64, 10),
          ("mr", "prl", 2, 128, 128, 10)]
LINKS = 500  # length of the rate chains


def cpu_name() -> str:
    try:
        return next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def best_of(compiled, args, reps: int) -> float:
    import jax
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def rate_chains(runs: int, batch: int, width: int) -> dict:
    """The chains of the three products of a dense layer at these shapes: name ->
    (compiled, args, FLOPs)."""
    import jax
    import jax.numpy as jnp
    x, w = jnp.full((runs, batch, width), 0.01), jnp.full((runs, width, width), 1.0 / width)

    def chain(step):
        return lambda c, w: jax.lax.scan(lambda h, _: (jnp.tanh(step(h, w)), None), c, None, length=LINKS)[0]

    flop = 2 * runs * batch * width * width * LINKS
    return {name: (jax.jit(chain(step)).lower(carry, w).compile(), (carry, w), flop)
            for name, step, carry in (("forward", lambda h, w: jnp.einsum("rbi,rij->rbj", h, w), x),
                                      ("input gradient", lambda h, w: jnp.einsum("rbj,rij->rbi", h, w), x),
                                      ("weight gradient", lambda v, w: jnp.einsum("rbi,rbj->rij", x, x + v[:, :1]), w))}


def shape_rates(runs: int, batch: int, width: int, reps: int) -> dict:
    """GFLOP/s of the three products of a dense layer at these shapes, chained."""
    out = {name: flop / best_of(f, args, reps) / 1e9 for name, (f, args, flop) in rate_chains(runs, batch, width).items()}
    out["layer"] = 3 / sum(1 / out[k] for k in ("forward", "input gradient", "weight gradient"))
    return out


def trace_events(block, state) -> list[dict]:
    """The profiler's events of one call of ``block`` (it keeps about a million)."""
    import gzip
    import tempfile

    import jax
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d, create_perfetto_trace=True)
        jax.block_until_ready(block(state)[0])
        jax.profiler.stop_trace()
        (trace,) = Path(d).rglob("*.trace.json.gz")
        events = json.load(gzip.open(trace))
    return events["traceEvents"] if isinstance(events, dict) else events


#: the profiler keeps at most about a million events: a trace this long was cut
PROFILER_CAP = 990_000


def kernel_events(events):
    """``(name, microseconds)`` of each kernel (XLA:CPU thunk) run in a trace, leaving out
    the executor's and the profiler's own bookkeeping events."""
    for e in events:
        name = e.get("name", "")
        if e.get("ph") == "X" and not name.startswith(("end:", "ThunkExecutor", "Threadpool", "$", "Pjit", "Common")):
            yield name, e.get("dur", 0)


def kernel_times(block, state, steps: int) -> dict:
    """Microseconds per step of one block's kernels, by kind, from a profiler trace (keep
    the block short: the profiler's event cap), and the slowest dots."""
    import collections
    import re

    events = trace_events(block, state)
    by_kind, count, dots = collections.Counter(), collections.Counter(), collections.Counter()
    for name, dur in kernel_events(events):
        if name.startswith("while"):  # a loop's own event spans the kernels it ran
            continue
        kind = name.split(".")[0]
        by_kind[kind] += dur / steps
        count[kind] += 1 / steps
        if kind == "dot":
            dots[name] += dur / steps
    hlo = block.as_text()
    slow = []
    for name, us in dots.most_common(3):
        m = re.search(rf"%{re.escape(name)} = (\S+) dot\(.*?op_name=\"([^\"]*)\"", hlo)
        shape, where = (m.group(1), m.group(2).split("/")[-3:]) if m else ("?", ["?"])
        slow.append({"dot": name, "us_per_step": us, "shape": shape, "op": "/".join(where)})
    return {"truncated": len(events) >= PROFILER_CAP, "us_per_step": dict(by_kind.most_common()),
            "per_step": {k: count[k] for k in by_kind}, "slowest_dots": slow}


class Group(NamedTuple):
    """A tuned Fig. 3 group ready to time: its trainer, a compiled block of training and
    the runs' state after one block (a filled buffer, so that every step updates)."""
    config: object
    trainer: object
    hp: dict
    keys: object
    block: object
    state: object
    steps: int    # updates in a block (one per step once the buffer holds a batch)
    count: object  # records in the buffer after the block


def filled_group(plant: str, actor: str, a_l: int, a_hid: int, batch: int, runs: int, per_block: int) -> Group:
    import jax
    import jax.numpy as jnp

    from prl_jax.config import Config
    from prl_jax.train import make_trainer

    config = Config(plant=plant, actor=actor, a_l=a_l, a_hid=a_hid, batch_size=batch, episodes=2 * per_block,
                    eval_every=per_block).with_options("tuned")
    trainer, hp = make_trainer(config), config.hparams()
    keys = jax.random.split(jax.random.PRNGKey(0), runs)
    state, _ = jax.jit(jax.vmap(trainer.start, (0, None)))(keys, hp)
    steps = per_block * trainer.system.n_steps
    # as a sweep runs the tuned set, whose patience is 0 (Trainer.blocks)
    block = jax.jit(lambda s: jax.vmap(lambda s: trainer.blocks(s, hp, 0, 1, stops=False))(s)).lower(state).compile()
    return Group(config, trainer, hp, keys, block, block(state)[0], steps, jnp.int32(steps * config.n_envs))


def updates_program(group: Group, fixed: bool):
    """A block's number of updates alone, each on a batch sampled from the group's
    buffer, or (``fixed``) all on one batch sampled once: (compiled, args)."""
    import jax
    rule, hp, count = group.trainer.rule, group.hp, group.count

    def one(learner, buf, key):
        b0 = rule.sample(buf, key, count)

        def body(learner, k):
            k_sample, k_update = jax.random.split(k)
            batch = b0 if fixed else rule.sample(buf, k_sample, count)
            return rule.update(learner, batch, k_update, hp)[0], None
        return jax.lax.scan(body, learner, jax.random.split(key, group.steps))[0]
    args = (group.state.learner, group.state.buffer, group.keys)
    return jax.jit(jax.vmap(one)).lower(*args).compile(), args


def updates_s(group: Group, fixed: bool, reps: int) -> float:
    """Seconds of ``updates_program``, best of ``reps``."""
    return best_of(*updates_program(group, fixed), reps)


def profile(plant: str, actor: str, a_l: int, a_hid: int, batch: int, runs: int, per_block: int, reps: int,
            kernels: bool = False) -> dict:
    import jax
    import optax
    import roofline

    group = filled_group(plant, actor, a_l, a_hid, batch, runs, per_block)
    config, trainer, hp, _, block, state, steps, _ = group
    rule = trainer.rule
    t_block = best_of(block, (state,), reps)
    t_sampled, t_fixed = updates_s(group, False, reps), updates_s(group, True, reps)

    def optimisers(learner):
        """The Adam steps, their application and the Polyak averages of one update, on
        gradients shaped like the parameters: the update's elementwise work over every
        parameter."""
        from prl_jax.rules.optim import adam, polyak
        actor_tx, critic_tx = adam(hp, "actor_lr", steps), adam(hp, "critic_lr", steps)

        def body(s, _):
            ua, actor_opt = actor_tx.update(jax.tree.map(lambda a: 1e-3 * a, s.actor), s.actor_opt, s.actor)
            uc, critic_opt = critic_tx.update(jax.tree.map(lambda a: 1e-3 * a, s.critic), s.critic_opt, s.critic)
            a, c = optax.apply_updates(s.actor, ua), optax.apply_updates(s.critic, uc)
            return s._replace(actor=a, critic=c, actor_opt=actor_opt, critic_opt=critic_opt,
                              actor_target=polyak(s.actor_target, a, hp["tau"]),
                              critic_target=polyak(s.critic_target, c, hp["tau"])), None
        return jax.vmap(lambda s: jax.lax.scan(body, s, None, length=steps)[0])(learner)
    opt = jax.jit(optimisers).lower(state.learner).compile()
    t_opt = best_of(opt, (state.learner,), reps)
    ev = jax.jit(jax.vmap(lambda a: trainer.evaluate(a).cost)).lower(rule.actor_params(state.learner)).compile()
    t_eval = best_of(ev, (rule.actor_params(state.learner),), reps)
    rates = shape_rates(runs, batch, a_hid, reps)
    flop = roofline.update_flops(config) * runs * steps
    row = {"group": f"{plant} {actor.upper()} ({a_l}, {a_hid}, {batch}) x{runs}", "steps": steps,
           "mflop_per_update": flop / runs / steps / 1e6, "rates_gflops": rates,
           "block_ms_per_step": t_block / steps * 1e3, "updates_ms_per_step": t_sampled / steps * 1e3,
           "fixed_batch_ms_per_step": t_fixed / steps * 1e3, "evaluation_ms": t_eval * 1e3,
           "optimisers_share_of_fixed_batch": t_opt / t_fixed}
    for name, t in (("block", t_block), ("updates", t_sampled), ("fixed_batch", t_fixed)):
        row[f"{name}_gflops"] = flop / t / 1e9
        row[f"{name}_of_forward"] = flop / t / 1e9 / rates["forward"]
        row[f"{name}_of_layer"] = flop / t / 1e9 / rates["layer"]
    row["sampling_share"] = (t_sampled - t_fixed) / t_block
    row["acting_share"] = (t_block - t_sampled - t_eval) / t_block
    if kernels:
        row["kernels"] = kernel_times(block, state, steps)
    return row


def parse_groups(texts: list[str], prog: str) -> list[tuple]:
    """``--group`` values, plant,actor,a_l,a_hid,batch,runs, as profile()'s arguments."""
    try:
        return [(a, b, int(c), int(d), int(e), int(f)) for a, b, c, d, e, f in (g.split(",") for g in texts)]
    except ValueError:
        sys.exit(f"{prog}: --group is plant,actor,a_l,a_hid,batch,runs, e.g. mr,prl,2,128,128,10")


def group_arguments(p: argparse.ArgumentParser, default: str, rounds: int | None = None) -> None:
    """The ``--group`` and ``--episodes`` flags of the scripts that time groups' blocks;
    ``default`` names the groups taken without ``--group``; with ``rounds``, also
    ``--rounds`` (how often each program is called, the programs in turn; ``in_turn``)
    and its default."""
    p.add_argument("--group", action="append", help=f"plant,actor,a_l,a_hid,batch,runs (repeatable; default "
                                                     f"{default})")
    p.add_argument("--episodes", type=int, default=2, help="episodes in the timed block (default 2)")
    if rounds is not None:
        p.add_argument("--rounds", type=int, default=rounds, help=f"calls of each program, in turn (default {rounds})")


def way_blocks(plant: str, actor: str, a_l: int, a_hid: int, batch: int, runs: int, episodes: int, ways,
               using, blocks_kw=lambda way: {}) -> tuple[dict, dict, int]:
    """For each of ``ways`` (traced inside the context manager ``using(way)``, with
    ``Trainer.blocks``'s keyword arguments ``blocks_kw(way)``, by default the sweep's
    ``stops=False`` of the tuned set): a compiled block of training
    of the tuned group (one block of ``episodes``) and its start state (fresh networks, an
    empty buffer); and the block's steps."""
    import jax

    from prl_jax.config import Config
    from prl_jax.train import make_trainer

    config = Config(plant=plant, actor=actor, a_l=a_l, a_hid=a_hid, batch_size=batch, episodes=2 * episodes,
                    eval_every=episodes).with_options("tuned")
    keys = jax.random.split(jax.random.PRNGKey(0), runs)
    progs, starts = {}, {}
    for way in ways:
        with using(way):
            trainer, hp = make_trainer(config), config.hparams()
            starts[way], _ = jax.jit(jax.vmap(trainer.start, (0, None)))(keys, hp)
            kw = {"stops": False, **blocks_kw(way)}  # as a sweep runs the tuned set (patience 0)
            progs[way] = jax.jit(lambda s: jax.vmap(lambda s: trainer.blocks(s, hp, 0, 1, **kw))(s)) \
                .lower(starts[way]).compile()
    return progs, starts, episodes * trainer.system.n_steps


def in_turn(calls: dict, rounds: int, steps: int) -> dict[str, list[float]]:
    """Each of ``calls`` (way -> a call of a compiled block) ``rounds`` times, the ways in
    turn (reversed every other round), so that the machine's drift falls on all alike;
    the ms per step of every call, by way. The calls are warmed first."""
    import jax
    for call in calls.values():
        jax.block_until_ready(call())
    ways, times = list(calls), {w: [] for w in calls}
    for r in range(rounds):
        for w in (ways if r % 2 == 0 else ways[::-1]):
            t0 = time.perf_counter()
            jax.block_until_ready(calls[w]())
            times[w].append((time.perf_counter() - t0) / steps * 1e3)
    return times


def two_ways_in_turn(progs: dict, starts: dict, ways: tuple, rounds: int, steps: int):
    """Two ways' compiled blocks (``way_blocks``) from one state, the first way's block
    run once from its start (a filled buffer, so that every timed step updates), called in
    turn: (whether their outputs are equal bit for bit, best and median ms per step by way)."""
    import jax
    import numpy as np
    state = progs[ways[0]](starts[ways[0]])[0]
    outs = [progs[w](state) for w in ways]
    same = all(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
               for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1])))
    return (same, *best_median(in_turn({w: (lambda w=w: progs[w](state)) for w in ways}, rounds, steps)))


def best_median(times: dict[str, list[float]]) -> tuple[dict, dict]:
    """``in_turn``'s times: the best and the median ms per step, by way."""
    return {w: min(t) for w, t in times.items()}, {w: statistics.median(t) for w, t in times.items()}


def group_label(g: tuple) -> str:
    """'mr PRL (2, 128, 128) x10' of a ``parse_groups`` tuple."""
    return f"{g[0]} {g[1].upper()} ({g[2]}, {g[3]}, {g[4]}) x{g[5]}"


def one_core() -> str:
    """Pin this process to one core and start JAX on it as a sweep runs a group (one host
    device, threefry unrolled; ``PRL_JAX_THREEFRY=rolled``: JAX's loop); before JAX is
    imported. Says where it runs."""
    if hasattr(os, "sched_setaffinity"):       # one group, one core: as a sweep runs it here
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        where = f"pinned to core {core} of {os.cpu_count()}"
    else:
        where = f"not pinned (this OS has no sched_setaffinity), {os.cpu_count()} cores"
    os.environ.setdefault("PRL_JAX_HOST_DEVICES", "1")
    from prl_jax.devices import use_host_devices
    from prl_jax.threefry import use_unrolled_threefry
    use_host_devices()
    use_unrolled_threefry()
    return where


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group_arguments(p, "four tuned Fig. 3 groups")
    p.add_argument("--reps", type=int, default=2, help="timed calls of each program, best kept (default 2)")
    p.add_argument("--kernels", action="store_true", help="also time one block's kernels by kind (a profiler trace)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    args = p.parse_args()
    groups = parse_groups(args.group, "group_profile") if args.group else GROUPS
    where = one_core()
    import jax

    from prl_jax.threefry import lowering
    print(f"machine: {cpu_name()}, {where}, "
          f"jax {jax.__version__}, threefry {lowering()}; tuned option set, blocks of {args.episodes} episodes", flush=True)
    rows = []
    for g in groups:
        r = profile(*g, per_block=args.episodes, reps=args.reps, kernels=args.kernels)
        rows.append(r)
        rt = r["rates_gflops"]
        print(f"\n{r['group']}: {r['mflop_per_update']:.2f} MFLOP per update, {r['steps']} steps", flush=True)
        print(f"  rates of its shapes (GFLOP/s): forward {rt['forward']:.1f}, input gradient {rt['input gradient']:.1f}, "
              f"weight gradient {rt['weight gradient']:.1f}; a layer trained {rt['layer']:.1f}")
        for name, label in (("block", "block (all of training)"), ("updates", "updates, sampled"),
                            ("fixed_batch", "updates, one fixed batch")):
            print(f"  {label:<26} {r[f'{name}_ms_per_step']:7.2f} ms"
                  f" per step  {r[f'{name}_gflops']:6.1f} GFLOP/s = {r[f'{name}_of_forward']:4.0%} of forward,"
                  f" {r[f'{name}_of_layer']:4.0%} of a layer's rate")
        print(f"  of the block: sampling {r['sampling_share']:.0%}, acting and buffer writes {r['acting_share']:.0%}, "
              f"one evaluation {r['evaluation_ms']:.1f} ms; of the updates on one batch: Adam and the Polyak "
              f"averages {r['optimisers_share_of_fixed_batch']:.0%}", flush=True)
        if "kernels" in r:
            k = r["kernels"]
            total = sum(k["us_per_step"].values())
            cut = " (TRUNCATED: the profiler's event cap; use fewer --episodes)" if k["truncated"] else ""
            print(f"  kernels of one block{cut}: {sum(k['per_step'].values()):.0f} a step, {total / 1e3:.2f} ms a step; "
                  "by kind (ms a step, kernels a step): " + ", ".join(
                      f"{n} {v / 1e3:.2f} ({k['per_step'][n]:.0f})" for n, v in list(k["us_per_step"].items())[:8]))
            for d in k["slowest_dots"]:
                print(f"    {d['dot']}: {d['us_per_step']:.0f} us a step, {d['shape']}, {d['op']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": cpu_name(), "groups": rows}, indent=1))


if __name__ == "__main__":
    main()
