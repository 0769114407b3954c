"""The held-out plant suite: how the option sets do on plants nobody tuned for.

    python experiments/heldout/suite.py            # optima, training, table.md (resumes)
    python experiments/heldout/suite.py optima     # C* and its second opinion only
    python experiments/heldout/suite.py table      # table.md from optima.json, results.json
    python experiments/heldout/suite.py train --variants tuned+pbt50+eval1 --seeds 400-424 --populations-of 5

The plants (``plants.py``) were written before any option was measured on them, and no
option was chosen on them: options are chosen on the tuning plants (fo, mr, spring, ice;
``experiments/learning_quality``) and only reported here, on seeds 100-104. Every gap is
(C - C*)/C* of the final deterministic policy against ``prl_jax.optimal``'s optimum of the
same discretisation, which ``second_opinion.py`` checks by a method that shares no code
with the solver. Rows are appended to ``results.json`` as each (plant, actor, variant,
seeds) finishes, so an interrupted suite resumes where it stopped. A row of an older suite
that lacks the per-seed kept-best costs is trained again, checked against its recorded final
costs (``reproduced``), and replaced.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # the plants are experiments.heldout.plants:<name>

from experiments.heldout import second_opinion  # noqa: E402
from experiments.heldout.plants import PLANTS  # noqa: E402
from experiments.seeds import populations, seed_list  # noqa: E402

SEEDS = list(range(100, 105))
EPISODES = 400
#: variant -> (option set, overrides, episodes): the same for every plant
VARIANTS = {
    "paper": ("paper", {}, EPISODES),
    "tuned": ("tuned", {}, EPISODES),
    "scaled": ("scaled", {}, EPISODES),
    "scaled+patience100": ("scaled", {"patience": 100.0}, 1000),  # stops when converged
    "tuned+pbt50": ("tuned", {"population_every": 50}, EPISODES),  # the population study's choice
    # kept-best from an evaluation after every episode (learning_quality round E1): the
    # same training as without, kept-best over 10x as many policies
    "tuned+eval1": ("tuned", {"eval_every": 1}, EPISODES),
    "tuned+pbt50+eval1": ("tuned", {"population_every": 50, "eval_every": 1}, EPISODES),
    # the same at the budget spring's target needed (learning_quality `study.py budget`), with
    # the population's convergence rule chosen on the tuning plants (`study.py stopping`)
    "tuned+pbt50+eval1+ep4000+stop1000": ("tuned", {"population_every": 50, "eval_every": 1, "patience": 1000.0,
                                                    "patience_tol": 0.01}, 4000),
    # exploration noise from 0.2 falling to 0 (learning_quality rounds R-R3: fewer fo seeds
    # at its non-crossing local optimum); reported here, chosen on the tuning plants
    "tuned+explore": ("tuned", {"sigma": 0.2, "sigma_decay": 1.0}, EPISODES),
}
#: the grid DP's box and resolution per plant (n_x <= 2): wide enough for every sensible path
DP_GRIDS = {"tri": ([-1.0], [4.0], 2001, 241), "furnace": ([0.0], [100.0], 2001, 201),
            "plane": ([-2.0, -1.5], [3.0, 3.0], 121, 15)}


def path(name: str) -> str:
    return f"experiments.heldout.plants:{name}"


def optima(names) -> dict:
    """C* of every plant (prl_jax.optimal), the second method's costs, and C(u = 0)."""
    import jax.numpy as jnp

    from prl_jax import optimal, systems
    out_path = HERE / "optima.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else {}
    for name in names:
        if name in rows:
            continue
        system, params = PLANTS[name]()
        t0 = time.perf_counter()
        sol = optimal.solve(system, params)
        row = {"c_star": sol.cost, "c_star64": sol.cost64, "method": sol.method,
               "switch_times": [list(s) for s in sol.switch_times], "solve_s": time.perf_counter() - t0,
               "zero_cost": float(systems.rollout(system, params, jnp.zeros((system.n_steps, system.n_u))).cost)}
        t0 = time.perf_counter()
        best, costs, best_u = second_opinion.shooting(system, params)
        row["shooting"] = {"best": best, "n_starts": len(costs), "seconds": time.perf_counter() - t0}
        found = [(best, best_u)]
        if name in DP_GRIDS:
            t0 = time.perf_counter()
            v0, greedy, greedy_u = second_opinion.grid_dp(system, params, *DP_GRIDS[name])
            row["grid_dp"] = {"value_x0": v0, "greedy_rollout": greedy, "grid": DP_GRIDS[name][2],
                              "controls": DP_GRIDS[name][3], "seconds": time.perf_counter() - t0}
            found.append((greedy, greedy_u))
        upper, upper_u = min(found, key=lambda f: f[0])
        # no second-method cost may beat C* beyond the float32 replay's rounding and margin
        row["agrees"] = bool(upper >= sol.cost64 * (1 - 1e-4))
        if not row["agrees"]:  # C* is the best cost known: solve again from the better controls
            again = optimal.solve(system, params, init=upper_u)
            row["first_c_star"] = row["c_star"]
            row.update(c_star=again.cost, c_star64=again.cost64,
                       method=f"{again.method}: polished from the second method's controls",
                       switch_times=[list(s) for s in again.switch_times])
        rows[name] = row
        out_path.write_text(json.dumps(rows, indent=1))
        print(f"{name}: C* = {row['c_star']:.6g} ({row['method']}), shooting {best:.6g}"
              + (f", grid DP {row['grid_dp']['value_x0']:.6g} (greedy {row['grid_dp']['greedy_rollout']:.6g})"
                 if "grid_dp" in row else "") + f", agrees: {row['agrees']}", flush=True)
    return rows


def _key(row) -> tuple:
    return row["plant"], row["actor"], row["variant"], tuple(row["seeds"])


def train(names, variants, actors, seeds=SEEDS, populations_of: int | None = None) -> None:
    """Each (plant, actor, variant) on ``seeds`` as one program, or with ``populations_of``
    as one program (a row, and for a population variant one population) per consecutive
    ``populations_of`` seeds."""
    if populations_of:
        for pop in populations(seeds, populations_of):
            train(names, variants, actors, pop)
        return
    from prl_jax.config import Config
    from prl_jax.execution import run
    from prl_jax.metrics import selector_report
    cstars = optima(names)
    out_path = HERE / "results.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else []
    for name in names:
        cstar = cstars[name]["c_star"]
        for actor in actors:
            for variant in variants:
                key = (name, actor, variant, tuple(seeds))
                old = next((r for r in rows if _key(r) == key), None)
                if old is not None and "best_costs" in old:
                    continue
                option_set, overrides, episodes = VARIANTS[variant]
                config = Config(plant=path(name), actor=actor, episodes=episodes).with_options(option_set, **overrides)
                t0 = time.perf_counter()
                result = run(config, seeds=seeds)
                gaps = (result.final_cost - cstar) / cstar
                best = (result.best_cost - cstar) / cstar
                reports = [selector_report(c, m, int(c.max()) + 1, int(m.max()) + 1)
                           for c, m in zip(result.final["choices"], result.final["modes"])]
                row = {"plant": name, "actor": actor, "variant": variant, "options": config.option_set,
                       "seeds": list(seeds), "c_star": cstar, "costs": result.final_cost.tolist(),
                       "gap_median": float(np.median(gaps)), "gap_worst": float(np.max(gaps)),
                       "best_costs": result.best_cost.tolist(), "best_gap_median": float(np.median(best)),
                       "best_gap_worst": float(np.max(best)),
                       "below_zero": int(np.sum(result.final_cost < cstars[name]["zero_cost"])),
                       "multi_region": int(sum(len(r["regions_visited"]) >= 2 for r in reports)),
                       "diverged": int(result.diverged.sum()),
                       "episodes_max": episodes, "episodes_run": result.episodes_run,
                       "stopped_at": result.stopped_at.tolist(),
                       "compile_s": result.compile_s, "run_s": result.run_s,
                       "wall_s": time.perf_counter() - t0}
                if old is not None:  # an older row without kept-best costs: the rerun must reproduce it
                    row["reproduced"] = bool(np.array_equal(old["costs"], row["costs"]))
                    rows[rows.index(old)] = row
                else:
                    rows.append(row)
                out_path.write_text(json.dumps(rows, indent=1))
                print(f"{name} {actor} {variant} seeds {seeds[0]}-{seeds[-1]}: final median "
                      f"{100 * row['gap_median']:.2f} %, worst {100 * row['gap_worst']:.2f} %; kept-best "
                      f"{100 * row['best_gap_median']:.2f} % / {100 * row['best_gap_worst']:.2f} %; "
                      f"{row['episodes_run']} episodes, run {row['run_s']:.1f} s"
                      + ("" if old is None else f", reproduces the older row: {row['reproduced']}"), flush=True)


def table() -> None:
    pct = lambda v: f"{100 * v:.1f} %"
    lines = ["# Held-out plants: the final and the kept-best deterministic policy", "",
             "Generated by `python experiments/heldout/suite.py table`; no option was chosen on these plants.",
             "*kept-best*: the actor of the lowest deterministic evaluation from x0 during training "
             "(`best_cost`, model-free); its worst seed is recorded from the rows trained on 2026-12-18 on.", "",
             "## Optima and their second opinion", "",
             "| plant | n_x | C* (`prl_jax.optimal`) | switches | second method | agrees | C(u = 0) |",
             "|---|---|---|---|---|---|---|"]
    opt = json.loads((HERE / "optima.json").read_text())
    for name, o in sorted(opt.items(), key=lambda item: list(PLANTS).index(item[0])):
        system = PLANTS[name]()[0]
        second = f"shooting {o['shooting']['best']:.5g} ({o['shooting']['n_starts']} starts)"
        if "grid_dp" in o:
            g = o["grid_dp"]
            second += (f"; grid DP {g['value_x0']:.5g}, its greedy rollout {g['greedy_rollout']:.5g} "
                       f"({g['grid']}^{system.n_x} states, {g['controls']}^{system.n_u} controls)")
        switches = ", ".join(f"{t:.2f}: {system.region_names[a]} → {system.region_names[b]}"
                             for t, a, b in o["switch_times"]) or "none"
        agrees = "yes" if o["agrees"] else f"**no**: the solver alone gave {o['first_c_star']:.5g}"
        lines.append(f"| {name} | {system.n_x} | {o['c_star']:.5g} ({o['method']}) | {switches} | {second} | "
                     f"{agrees} | {o['zero_cost']:.4g} |")
    res_path = HERE / "results.json"
    if res_path.is_file():
        rows = json.loads(res_path.read_text())
        order = {v: i for i, v in enumerate(VARIANTS)}
        # seed sets trained as several programs (--populations-of): one table over all of them
        blocks: dict = {}
        for r in sorted(rows, key=lambda r: r["seeds"][0]):
            if r["seeds"][0] >= 400:  # per program size; a row whose seeds an earlier row has is left out
                group = blocks.setdefault((r["plant"], r["actor"], r["variant"], len(r["seeds"])), [])
                if not set(r["seeds"]) & {s for other in group for s in other["seeds"]}:
                    group.append(r)
        if blocks:
            lines += ["", "## Training, seeds from 400 on, as several programs (for a population variant, a "
                      "population each)", "",
                      "| plant | actor | variant | seeds | programs of | gap median | gap worst | kept-best median "
                      "| kept-best worst | kept-best above 6 % | programs with a kept-best median above 3 % "
                      "| episodes run, per program | run time |",
                      "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
            for (plant, actor, variant, size), rs in sorted(blocks.items(), key=lambda kv: (
                    list(PLANTS).index(kv[0][0]), kv[0][1] != "prl", order.get(kv[0][2], 99), kv[0][3])):
                gaps = [(c - r["c_star"]) / r["c_star"] for r in rs for c in r["costs"]]
                best = [(c - r["c_star"]) / r["c_star"] for r in rs for c in r["best_costs"]]
                lines.append(f"| {plant} | {actor.upper()} | {variant} | {rs[0]['seeds'][0]}-{rs[-1]['seeds'][-1]} | "
                             f"{len(rs)} x {size} | {pct(float(np.median(gaps)))} | {pct(max(gaps))} | "
                             f"{pct(float(np.median(best)))} | {pct(max(best))} | {sum(b > 0.06 for b in best)} of "
                             f"{len(best)} | {sum(r['best_gap_median'] > 0.03 for r in rs)} of {len(rs)} | "
                             + (f"{', '.join(str(r['episodes_run']) for r in rs)} of {rs[0]['episodes_max']}"
                                if any(r["episodes_run"] < r["episodes_max"] for r in rs) else f"{rs[0]['episodes_max']}")
                             + f" | {sum(r['run_s'] for r in rs):.0f} s |")
        for seeds in sorted({tuple(r["seeds"]) for r in rows if r["seeds"][0] < 400}):
            lines += ["", f"## Training, seeds {seeds[0]}-{seeds[-1]}", "",
                      "| plant | actor | variant | gap median | gap worst | kept-best median | kept-best worst "
                      "| ≥ 2 regions | C < C(u = 0) | episodes run | run time |",
                      "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in sorted((r for r in rows if tuple(r["seeds"]) == seeds),
                            key=lambda r: (list(PLANTS).index(r["plant"]), r["actor"] != "prl",
                                           order.get(r["variant"], 99))):
                n = len(r["seeds"])
                worst = pct(r["best_gap_worst"]) if "best_gap_worst" in r else "not recorded"
                lines.append(f"| {r['plant']} | {r['actor'].upper()} | {r['variant']} | {pct(r['gap_median'])} | "
                             f"{pct(r['gap_worst'])} | {pct(r['best_gap_median'])} | {worst} | {r['multi_region']}/{n} | "
                             f"{r['below_zero']}/{n} | {r['episodes_run']} of {r['episodes_max']} | {r['run_s']:.0f} s |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stage", nargs="?", choices=("all", "optima", "train", "table"), default="all")
    p.add_argument("--plants", default=",".join(PLANTS), help="comma-separated subset of the suite")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of VARIANTS")
    p.add_argument("--actors", default="prl,rl")
    p.add_argument("--seeds", default=f"{SEEDS[0]}-{SEEDS[-1]}",
                   help="first-last (inclusive) or a comma-separated list; never seeds 0-4, the tuning seeds")
    p.add_argument("--populations-of", type=int, default=None,
                   help="train the seeds as programs of this many (a population each, for a population variant)")
    args = p.parse_args()
    try:
        seeds = seed_list(args.seeds)
    except ValueError as e:
        p.error(f"--seeds {e}")
    if not seeds or set(seeds) & set(range(5)):
        p.error(f"--seeds {args.seeds}: give fresh seeds, none of 0-4 (the tuning plants' seeds)")
    from prl_jax.devices import use_host_devices
    use_host_devices()
    names = [n for n in args.plants.split(",") if n]
    unknown = [n for n in names if n not in PLANTS] + [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        p.error(f"unknown plants or variants: {unknown}")
    if args.stage in ("all", "optima"):
        optima(names)
    if args.stage in ("all", "train"):
        train(names, args.variants.split(","), args.actors.split(","), seeds, args.populations_of)
    table()


if __name__ == "__main__":
    main()
