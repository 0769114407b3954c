"""Training speed of prl_jax, measured, with the ratios taken inside one run.

    python benchmarks/speed.py            # full tables (about 15 minutes on 2 CPU cores)
    python benchmarks/speed.py --quick    # headline, cache and flops at small sizes (< 2 min);
                                          # --quick --only SECTIONS for others
    python benchmarks/speed.py --json out.json

Sections:
  headline   fo, 5 seeds x 200 episodes x 100 steps, (2, 64) networks, batch 64,
             RL and PRL, on all devices and on one; compile and run time apart; the
             PRL / RL run-time ratio
  options    the tuned option set against the paper's, per run (fo and mr, RL and PRL)
  cache      a second identical run in the process; fresh processes with a cold and a
             warm persistent compilation cache, end to end
  torch      a sequential PyTorch DDPG of the same shape (benchmarks/torch_ddpg.py; skipped
             when torch is not installed) against prl_jax end to end, fresh process
  update_cost  one update and one acting step alone, RL against PRL
  compile    a run's three programs compiled in threads (as run does) vs one by one
  prl_layout PRL's sub-policies as separate MLPs (prl_jax) vs one stacked network, and
             for one-layer networks vs one wide first layer (benchmarks/prl_layouts.py)
  progress   the sweep's chunked execution (10 chunks + progress line) vs one call
  seeds      1, 5, 20, 100 seeds vmapped in one program: throughput and time per seed
  n_envs     parallel rollouts per seed
  grid       4 temperatures x 5 seeds in one program vs 4 programs
  baseline   the same JAX episode driven one seed at a time by a Python loop over
             episodes (a straightforward port) vs the one-program run
  flops      FLOPs per update (XLA cost analysis), achieved FLOP/s vs a large matmul
  memory     peak resident memory of a 100-seed MR run (in a subprocess)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prl_jax.devices import use_host_devices
from prl_jax.threefry import use_unrolled_threefry

use_host_devices()  # one host device per core, as execution.run and the sweep get them
use_unrolled_threefry()  # and threefry's lowering, as they get it
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from prl_jax.config import (
    Config,  # noqa: E402
    stack_hparams,  # noqa: E402
)
from prl_jax.execution import run  # noqa: E402
from prl_jax.rules import nstep  # noqa: E402
from prl_jax.train import env_steps, make_trainer  # noqa: E402

NET = dict(a_l=2, a_hid=64, c_l=2, c_hid=64, batch_size=64)


def steps_of(config: Config, seeds: int) -> int:
    """Environment steps of ``seeds`` runs."""
    return seeds * env_steps(config)


REPEAT = 2  # run times are the best of REPEAT runs (1 with --quick)


def timed_run(config, seeds, **kw):
    """Best run time of REPEAT calls; compile time of the first (later calls reuse it)."""
    rs = [run(config, seeds=seeds, **kw) for _ in range(REPEAT)]
    r = min(rs, key=lambda x: x.run_s)
    n = steps_of(config, seeds)
    return {"compile_s": rs[0].compile_s, "run_s": r.run_s, "env_steps_per_s": n / r.run_s,
            "updates_per_s": n / config.n_envs / r.run_s, "final_cost_median": float(np.median(r.final_cost))}


def row(label, d):
    return (f"{label:<44} compile {d['compile_s']:6.1f} s   run {d['run_s']:7.2f} s   "
            f"{d['env_steps_per_s']:9.0f} env steps/s   {d['updates_per_s']:9.0f} updates/s")


def headline(q):
    out = {}
    for algo in ("rl", "prl"):
        cfg = Config(plant="fo", actor=algo, episodes=40 if q else 200, **NET)
        for name, devs in (("all devices", None), ("1 device", jax.devices()[:1])):
            d = timed_run(cfg, 5, devices=devs)
            out[f"{algo} {name}"] = d
            print(row(f"fo {algo.upper()} 5 seeds x {cfg.episodes} ep, {name}", d), flush=True)
    ratio = out["prl all devices"]["run_s"] / out["rl all devices"]["run_s"]
    out["prl_over_rl_run"] = ratio
    print(f"  PRL / RL run time (all devices): {ratio:.2f}x", flush=True)
    return out


def options(q):
    """The tuned option set against the paper's, same plant, actor, shapes and seeds."""
    out = {}
    for plant in ("fo",) if q else ("fo", "mr"):
        for algo in ("rl", "prl"):
            eps = (40 if q else 200) if plant == "fo" else (20 if q else 100)
            paper = Config(plant=plant, actor=algo, episodes=eps, **NET)
            dp, dt = timed_run(paper, 5), timed_run(paper.with_options("tuned"), 5)
            out[f"{plant} {algo}"] = {"paper": dp, "tuned": dt, "ratio": dt["run_s"] / dp["run_s"]}
            print(row(f"{plant} {algo.upper()} paper, 5 seeds x {eps} ep", dp))
            print(row(f"{plant} {algo.upper()} tuned, 5 seeds x {eps} ep", dt))
            print(f"  tuned / paper run time: {dt['run_s'] / dp['run_s']:.2f}x", flush=True)
    return out


FRESH = """
import time; t0 = time.perf_counter()
from prl_jax.config import Config
from prl_jax.execution import run
r = run(Config(plant="fo", actor="rl", episodes={episodes}), seeds=5)
print(r.compile_s, r.run_s, time.perf_counter() - t0)
"""


def fresh_process(episodes: int, cache_dir: str) -> dict:
    """A fresh Python process that trains fo RL, 5 seeds: wall time end to end (imports,
    tracing, compilation or cache loads, the run)."""
    env = {**os.environ, "PRL_JAX_CACHE": cache_dir}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", FRESH.format(episodes=episodes)], capture_output=True,
                          text=True, check=True, env=env)
    wall = time.perf_counter() - t0
    compile_s, run_s, inside = (float(v) for v in proc.stdout.split())
    return {"wall_s": wall, "compile_s": compile_s, "run_s": run_s, "in_process_s": inside}


def cache(q):
    """Compiled programs are reused: the same run twice in a process, and fresh processes
    with an empty and a warm persistent compilation cache."""
    cfg = Config(plant="fo", actor="prl", episodes=40 if q else 200, **NET)
    first, second = run(cfg, seeds=5), run(cfg, seeds=5)
    same = bool(np.array_equal(first.train_J, second.train_J) and np.array_equal(first.eval_C, second.eval_C))
    print(f"fo PRL 5 seeds in one process: first call compile {first.compile_s:.2f} s, second {second.compile_s:.3f} s;"
          f" identical results: {same}")
    episodes = 40 if q else 200
    with tempfile.TemporaryDirectory() as d:
        cold, warm = fresh_process(episodes, d), fresh_process(episodes, d)
        n_files = len(list(Path(d).iterdir()))
    for name, r in (("cold cache", cold), ("warm cache", warm)):
        print(f"fresh process, fo RL 5 seeds x {episodes} ep, {name}: wall {r['wall_s']:.1f} s "
              f"(compile {r['compile_s']:.1f} s, run {r['run_s']:.2f} s)", flush=True)
    return {"in_process": {"first_compile_s": first.compile_s, "second_compile_s": second.compile_s,
                           "identical": same},
            "fresh_cold": cold, "fresh_warm": warm, "cache_files": n_files}


def torch_baseline(q):
    """A sequential PyTorch DDPG of the same shape, against prl_jax in a fresh process."""
    try:
        sys.path.insert(0, str(Path(__file__).parent))
        import torch_ddpg
    except ImportError:
        print("torch is not installed: skipped (pip install torch to compare)")
        return {"skipped": "torch not installed"}
    episodes = 40 if q else 200
    t = torch_ddpg.run(5, episodes)
    with tempfile.TemporaryDirectory() as d:
        fresh_process(episodes, d)            # fill the cache
        warm = fresh_process(episodes, d)
    vec = timed_run(Config(plant="fo", actor="rl", episodes=episodes, **NET), 5)
    out = {"torch": t, "prl_jax_fresh_warm": warm, "prl_jax_run": vec,
           "end_to_end_speedup": t["run_s"] / warm["wall_s"], "run_speedup": t["run_s"] / vec["run_s"]}
    print(f"PyTorch {t['torch']} sequential DDPG, fo, 5 seeds x {episodes} ep: {t['run_s']:.1f} s "
          f"(final C median {t['final_cost_median']:.3f})")
    print(f"prl_jax, fresh process, warm cache: {warm['wall_s']:.1f} s end to end -> "
          f"{out['end_to_end_speedup']:.1f}x; run time alone {vec['run_s']:.2f} s -> {out['run_speedup']:.1f}x",
          flush=True)
    return out


def progress_overhead(q):
    """The sweep runs its programs in 10 chunks to print progress: what does that cost?"""
    cfg = Config(plant="fo", actor="prl", episodes=40 if q else 200, **NET)
    one = timed_run(cfg, 5)
    n = min(10, cfg.episodes // cfg.eval_every)
    ten = timed_run(cfg, 5, chunks=n, progress=lambda done, metrics: None)
    print(row("fo PRL 5 seeds, one call", one))
    print(row(f"fo PRL 5 seeds, {n} chunks + progress", ten))
    print(f"  chunked / one call run time: {ten['run_s'] / one['run_s']:.3f}", flush=True)
    return {"one_call": one, "ten_chunks": ten, "ratio": ten["run_s"] / one["run_s"]}


def seeds_scaling(q):
    out = {}
    for plant in ("fo",) if q else ("fo", "mr"):
        for algo in ("rl", "prl"):
            cfg = Config(plant=plant, actor=algo, episodes=10 if q else 20, eval_every=10, **NET)
            for n in ((1, 5) if q else (1, 5, 20, 100)):
                d = timed_run(cfg, n)
                d["seconds_per_seed"] = d["run_s"] / n
                out[f"{plant} {algo} {n}"] = d
                print(row(f"{plant} {algo.upper()} {n:3d} seeds x {cfg.episodes} ep", d)
                      + f"   {d['seconds_per_seed']:.3f} s/seed", flush=True)
    return out


def n_envs_scaling(q):
    out = {}
    for algo in ("rl", "prl"):
        for n_envs in ((1, 4) if q else (1, 4, 16)):
            cfg = Config(plant="fo", actor=algo, episodes=10 if q else 40, n_envs=n_envs, **NET)
            d = timed_run(cfg, 5)
            out[f"{algo} {n_envs}"] = d
            print(row(f"fo {algo.upper()} 5 seeds, n_envs = {n_envs}", d), flush=True)
    return out


def grid_scaling(q):
    base = Config(plant="fo", actor="prl", episodes=10 if q else 40, **NET)
    configs = [base.replace(temperature=T) for T in (1.0, 0.1, 0.01, 0.001)]
    t0 = time.perf_counter()
    one = timed_run(base, 5, grid=stack_hparams(configs))
    one["env_steps_per_s"] *= 4
    one["updates_per_s"] *= 4
    print(row("fo PRL 4 T x 5 seeds, one program", one), flush=True)
    sep_compile, sep_run = 0.0, 0.0
    for c in configs:
        d = timed_run(c, 5)
        sep_compile += d["compile_s"]
        sep_run += d["run_s"]
    n = 4 * steps_of(base, 5)
    sep = {"compile_s": sep_compile, "run_s": sep_run, "env_steps_per_s": n / sep_run,
           "updates_per_s": n / sep_run}
    print(row("fo PRL 4 T x 5 seeds, 4 programs", sep), flush=True)
    print(f"  one program / 4 programs: run time ratio {sep_run / one['run_s']:.2f}x, "
          f"compile {sep_compile / one['compile_s']:.2f}x  ({time.perf_counter() - t0:.0f} s)")
    return {"one_program": one, "four_programs": sep}


def sequential_baseline(q):
    """Python loop over seeds and episodes around the same jitted one-episode program."""
    out = {}
    episodes = 10 if q else 40
    for algo in ("rl", "prl"):
        cfg = Config(plant="fo", actor=algo, episodes=episodes, eval_every=1, **NET)
        trainer = make_trainer(cfg)
        hp = cfg.hparams()
        init = jax.jit(lambda k, h: trainer.start(k, h)[0])
        one_episode = jax.jit(lambda s, h, b: trainer.blocks(s, h, b, 1))
        t0 = time.perf_counter()
        state = init(jax.random.PRNGKey(0), hp)
        jax.block_until_ready(one_episode(state, hp, 0))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for seed in range(5):
            state = init(jax.random.PRNGKey(seed), hp)
            for ep in range(episodes):
                state, metrics = one_episode(state, hp, ep)
                float(metrics["train_J"].ravel()[0])  # what a loop that logs each episode does
        run_s = time.perf_counter() - t0
        n = steps_of(cfg, 5)
        seq = {"compile_s": compile_s, "run_s": run_s, "env_steps_per_s": n / run_s, "updates_per_s": n / run_s}
        vec = timed_run(cfg.replace(eval_every=10 if episodes % 10 == 0 else 1), 5)
        out[algo] = {"sequential": seq, "one_program": vec, "speedup": seq["run_s"] / vec["run_s"]}
        print(row(f"fo {algo.upper()} 5 seeds, Python loop over seeds x episodes", seq), flush=True)
        print(row(f"fo {algo.upper()} 5 seeds, one program", vec), flush=True)
        print(f"  speed-up of the one-program design: {out[algo]['speedup']:.2f}x", flush=True)
    return out


def update_scan(rule, batch, hp, n: int):
    """``(state, key) -> state`` after n learning-rule updates on one fixed batch."""
    def updates(state, key):
        body = lambda s, k: (rule.update(s, batch, k, hp)[0], None)
        return jax.lax.scan(body, state, jax.random.split(key, n))[0]
    return updates


def seconds_per_step(fn, states, keys, n: int, repeat: int = 1) -> float:
    """Seconds per step of ``jit(vmap(fn))`` (fn scans n steps), compiled and run once
    first; the best of ``repeat`` timed calls."""
    f = jax.jit(jax.vmap(fn))
    jax.block_until_ready(f(states, keys))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(states, keys))
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def update_cost(q):
    """Where PRL's extra time goes: one learning-rule update alone (a scan of updates on a
    fixed batch) and one acting step alone, RL against PRL, 5 runs vmapped."""
    out = {}
    bs, obs_dim, n = 64, 2, 200 if q else 1000
    for algo in ("rl", "prl"):
        cfg = Config(plant="fo", actor=algo, **NET)
        trainer = make_trainer(cfg)
        hp = cfg.hparams()
        rule = trainer.rule
        keys = jax.random.split(jax.random.PRNGKey(0), 5)
        states = jax.vmap(lambda k: rule.init(k, hp))(keys)
        batch = nstep.NStepBatch(jnp.ones((bs, obs_dim)), jnp.zeros((bs, 1)), -jnp.ones((bs, 1)),
                                 jnp.ones((bs, obs_dim)), jnp.ones((bs, 1), bool), jnp.zeros(bs))

        def acts(state, key):
            def body(c, k):
                u, _ = trainer.actor.apply(rule.actor_params(state), jnp.ones((1, obs_dim)), k, hp["temperature"])
                return c + u.sum(), None
            return jax.lax.scan(body, 0.0, jax.random.split(key, n))[0]

        row_ = {name: seconds_per_step(fn, states, keys, n) * 1e6
                for name, fn in (("update", update_scan(rule, batch, hp, n)), ("act", acts))}
        out[algo] = row_
        print(f"{algo.upper()}: one update {row_['update']:.0f} us, one acting step {row_['act']:.0f} us "
              f"(5 runs vmapped, one device)", flush=True)
    for k in ("update", "act"):
        out[f"prl_over_rl_{k}"] = out["prl"][k] / out["rl"][k]
        print(f"  PRL / RL {k}: {out[f'prl_over_rl_{k}']:.2f}x")
    return out


def flops(q, headline_rates):
    from roofline import update_flops  # the same cost analysis as the floors of roofline.py
    out = {}
    for algo in ("rl", "prl"):
        f = update_flops(Config(plant="fo", actor=algo, **NET))
        rate = headline_rates.get(f"{algo} all devices", {}).get("updates_per_s", float("nan"))
        out[algo] = {"flops_per_update": f, "achieved_flops_per_s": f * rate}
        print(f"{algo.upper()} update: {f / 1e6:.2f} MFLOP (XLA cost analysis); at "
              f"{rate:.0f} updates/s that is {f * rate / 1e9:.2f} GFLOP/s", flush=True)
    n = 1024 if q else 2048
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda x: x @ x)
    jax.block_until_ready(mm(a))
    reps = 5 if q else 20
    t0 = time.perf_counter()
    for _ in range(reps):
        r = mm(a)
    jax.block_until_ready(r)
    peak = 2 * n ** 3 * reps / (time.perf_counter() - t0)
    out["matmul_flops_per_s"] = peak
    print(f"{n}x{n} float32 matmul on one device: {peak / 1e9:.1f} GFLOP/s")
    for algo in ("rl", "prl"):
        frac = out[algo]["achieved_flops_per_s"] / peak
        out[algo]["fraction_of_matmul"] = frac
        print(f"  {algo.upper()} training reaches {100 * frac:.1f} % of the matmul rate")
    return out


def compile_threads(q):
    """A run's three programs (start, chunk, finish) compiled side by side in threads, as
    ``run`` does, against one after the other: the in-process caches emptied before each
    call and the persistent cache off, so every call compiles; ``RunResult.compile_s``."""
    import prl_jax.execution as T
    out, saved = {}, (T.COMPILE_THREADS, jax.config.jax_enable_compilation_cache)
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        for algo in ("rl", "prl"):
            # the programs' size does not depend on the episode count: train briefly
            cfg = Config(plant="fo", actor=algo, episodes=20, eval_every=10, **NET)
            times = {"threads": [], "sequential": []}
            for _ in range(1 if q else 2):
                for mode, n in (("sequential", 1), ("threads", 3)):
                    T.COMPILE_THREADS = n
                    T._TRAINERS.clear()
                    T._PROGRAMS.clear()
                    times[mode].append(run(cfg, seeds=5).compile_s)
            row_ = {k: min(v) for k, v in times.items()}
            row_["speedup"] = row_["sequential"] / row_["threads"]
            out[algo] = row_
            print(f"{algo.upper()}: lower + compile, one after the other {row_['sequential']:.2f} s, "
                  f"compiled in threads {row_['threads']:.2f} s ({row_['speedup']:.2f}x)", flush=True)
    finally:
        T.COMPILE_THREADS = saved[0]
        jax.config.update("jax_enable_compilation_cache", saved[1])
    return out


def prl_layout(q):
    """One PRL update with the sub-policies as separate MLPs (prl_jax's layout) against
    one stacked network and, for one-layer networks, one wide first layer over the same
    parameters and over parameters kept wide (benchmarks/prl_layouts.py); the layouts'
    calls in turn, the best of the rounds."""
    sys.path.insert(0, str(Path(__file__).parent))
    from prl_layouts import StackedPiecewiseActor, WideParamsPiecewiseActor, WidePiecewiseActor, loop_instructions
    n, rounds = (100, 2) if q else (300, 5)
    out = {}
    # the 2026-12-16 shapes (paper set), then the tuned set's one-layer Fig. 3 groups (2026-12-24)
    for plant, a_l, hid, runs, opts in (("fo", 2, 64, 5, "paper"), ("fo", 2, 128, 10, "paper"),
                                        ("mr", 2, 128, 10, "paper"), ("fo", 1, 64, 10, "tuned"),
                                        ("mr", 1, 64, 10, "tuned"), ("spring", 1, 64, 10, "tuned")):
        cfg = Config(plant=plant, actor="prl", a_l=a_l, a_hid=hid, c_l=2, c_hid=hid, batch_size=hid).with_options(opts)
        base = make_trainer(cfg)
        a = base.actor
        kw = dict(n_u=a.n_u, n_d=a.n_d, a_l=a.a_l, a_hid=a.a_hid, head_scale=a.head_scale)
        layouts = {"separate": base, "stacked": make_trainer(cfg, actor=StackedPiecewiseActor(**kw))}
        if a_l == 1:
            layouts["wide"] = make_trainer(cfg, actor=WidePiecewiseActor(**kw))
            layouts["wide_params"] = make_trainer(cfg, actor=WideParamsPiecewiseActor(**kw))
        hp, bs, obs_dim = cfg.hparams(), cfg.batch_size, base.system.obs_dim
        kb = jax.random.split(jax.random.PRNGKey(9), 3)
        n_u, window = base.system.n_u, cfg.n_step  # an n-step window for the tuned rows
        batch = nstep.NStepBatch(jax.random.normal(kb[0], (bs, obs_dim)),
                                 jax.random.uniform(kb[1], (bs, n_u), minval=-1, maxval=1), -jnp.ones((bs, window)),
                                 jax.random.normal(kb[2], (bs, obs_dim)), jnp.ones((bs, window), bool),
                                 jnp.zeros(bs))
        keys = jax.random.split(jax.random.PRNGKey(0), runs)
        calls, outputs, instructions = {}, {}, {}
        for name, tr in layouts.items():
            rule = tr.rule
            states = jax.vmap(lambda k, r=rule: r.init(k, hp))(keys)
            f = jax.jit(jax.vmap(update_scan(rule, batch, hp, n))).lower(states, keys).compile()
            instructions[name] = loop_instructions(f.as_text())
            jax.block_until_ready(f(states, keys))
            calls[name] = (f, states)
            outputs[name] = np.asarray(jax.vmap(lambda s, r=rule, t=tr: t.actor.apply(
                r.actor_params(s), batch.obs, jax.random.PRNGKey(1), 0.01)[0])(states))
        best = dict.fromkeys(layouts, float("inf"))
        for _ in range(rounds):
            for name, (f, states) in calls.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(states, keys))
                best[name] = min(best[name], (time.perf_counter() - t0) / n)
        row_ = {name: best[name] / runs * 1e6 for name in layouts}
        row_["loop_instructions"] = instructions
        # the layouts that read prl_jax's parameter tree compute its function
        row_["same_outputs"] = all(bool(np.allclose(outputs["separate"], outputs[name], rtol=1e-5, atol=1e-6))
                                   for name in layouts if name != "wide_params")
        out[f"{plant} ({a_l}, {hid}) x{runs} {opts}"] = row_
        times = ", ".join(f"{row_[name]:.0f} us ({name}, {row_[name] / row_['separate']:.2f}x, {instructions[name]} instructions)"
                          for name in layouts)
        print(f"{plant} PRL ({a_l}, {hid}, {hid}) {opts}, {runs} runs vmapped: one update per run {times}; "
              f"same outputs: {row_['same_outputs']}", flush=True)
    return out


def memory(q):
    seeds, episodes = (20, 2) if q else (100, 10)
    code = (
        "import resource, sys\n"
        "from prl_jax.config import Config\nfrom prl_jax.execution import run\n"
        f"r = run(Config(plant='mr', actor='prl', episodes={episodes}, eval_every={episodes}), seeds={seeds})\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    kib = int(proc.stdout.strip().splitlines()[-1])
    print(f"peak resident memory, MR PRL, {seeds} seeds x {episodes} episodes (buffer 50 000 "
          f"per seed): {kib / 1024:.0f} MiB")
    return {"seeds": seeds, "episodes": episodes, "peak_rss_mib": kib / 1024}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="small sizes; by default only the headline and flops sections (under a minute)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.add_argument("--only", help="comma-separated sections (headline,options,cache,torch,update_cost,"
                                  "compile,prl_layout,progress,seeds,n_envs,grid,baseline,flops,memory)")
    args = p.parse_args()
    global REPEAT
    REPEAT = 1 if args.quick else REPEAT
    print(f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} JAX devices "
          f"({jax.devices()[0].platform}), jax {jax.__version__}", flush=True)
    sections = (args.only.split(",") if args.only else ["headline", "cache", "flops"] if args.quick else
                ["headline", "options", "cache", "torch", "update_cost", "compile", "prl_layout", "progress",
                 "seeds", "n_envs", "grid", "baseline", "flops", "memory"])
    res, t0 = {}, time.perf_counter()
    for s in sections:
        print(f"\n== {s} ==", flush=True)
        if s == "flops":
            res[s] = flops(args.quick, res.get("headline", {}))
        else:
            res[s] = {"headline": headline, "options": options, "cache": cache, "torch": torch_baseline,
                      "update_cost": update_cost, "compile": compile_threads, "prl_layout": prl_layout,
                      "progress": progress_overhead, "seeds": seeds_scaling, "n_envs": n_envs_scaling,
                      "grid": grid_scaling, "baseline": sequential_baseline, "memory": memory}[s](args.quick)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
