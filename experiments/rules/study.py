"""DDPG, TD3 and SAC through the rule seam, on the tuning plants and then the held-out ones.

    python experiments/rules/study.py screen    # tuning plants, seeds 0-4, PRL, the tuned set
    python experiments/rules/study.py heldout   # every rule on the held-out plants, seeds 100-104
    python experiments/rules/study.py table     # table.md from results.json

Every rule runs with the ``tuned`` set's options (n-step 10, 4 rollouts, perturbed starts,
tau 0.01, saturation guard, parameter average). TD3 adds its own defaults (policy delay 2,
target smoothing 0.2 clipped at 0.5); SAC explores by sampling its policy, so the set's
sigma and noise correlation are not read (``prl_jax.rules.sac``), and it keeps its
defaults (alpha from 0.01, tuned to an entropy of -1 per action dimension). Nothing was
tuned for a rule here: this is a screen, not a tuning. The answer rule (lowest mean median
gap on the tuning plants) is the one the held-out stage reports beside DDPG.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from experiments.heldout import suite as heldout  # noqa: E402
from experiments.learning_quality import study as tuning  # noqa: E402

RULES = {"ddpg": {"rule": "ddpg"}, "td3": {"rule": "td3", "policy_delay": 2}, "sac": {"rule": "sac"}}


def short(plant: str) -> str:
    """fo, or the held-out suite's tri, or ice for experiments.learning_quality.ice:plant."""
    mod, _, attr = plant.partition(":")
    return plant if not attr else (attr if attr != "plant" else mod.split(".")[-1])


def _rows() -> list:
    path = HERE / "results.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    return rows + _ddpg_from_population(rows)


def _ddpg_from_population(rows) -> list:
    """DDPG with the tuned set on the tuning plants is the population study's
    ``independent`` variant (same config, seeds and code): its rows, not a rerun."""
    have = {(r["stage"], r["plant"], r["actor"]) for r in rows if r["rule"] == "ddpg"}
    path = HERE.parent / "population" / "results.json"
    out = []
    for r in json.loads(path.read_text()) if path.is_file() else []:
        if r["variant"] == "independent" and r["stage"] == "screen" and (r["stage"], r["plant"], r["actor"]) not in have:
            gap = (np.asarray(r["costs"]) - r["c_star"]) / r["c_star"]
            out.append({**{k: r[k] for k in ("stage", "plant", "actor", "seeds", "episodes", "c_star", "costs",
                                               "gap_median", "gap_worst", "best_gap_median", "run_s")},
                        "rule": "ddpg", "from": "experiments/population/results.json"})
            assert abs(float(np.median(gap)) - r["gap_median"]) < 1e-6
    return out


def _train(stage, plants, rules, actors, seeds, episodes_of, cstar_of) -> None:
    from prl_jax.config import Config
    from prl_jax.execution import run
    rows = [r for r in _rows() if "from" not in r]
    done = {(r["stage"], r["plant"], r["actor"], r["rule"]) for r in _rows()}
    for plant in plants:
        for actor in actors:
            for rule in rules:
                if (stage, plant, actor, rule) in done:
                    continue
                config = Config(plant=plant, actor=actor, episodes=episodes_of(plant)).with_options(
                    "tuned", **RULES[rule])
                t0 = time.perf_counter()
                result = run(config, seeds=seeds)
                cstar = cstar_of(plant)
                gap = (np.asarray(result.final_cost) - cstar) / cstar
                row = {"stage": stage, "plant": plant, "actor": actor, "rule": rule,
                       "options": config.option_set, "seeds": seeds, "episodes": config.episodes,
                       "c_star": cstar, "costs": result.final_cost.tolist(), "gap_median": float(np.median(gap)),
                       "gap_worst": float(np.max(gap)),
                       "best_gap_median": float(np.median((result.best_cost - cstar) / cstar)),
                       "diverged": int(result.diverged.sum()), "compile_s": result.compile_s,
                       "run_s": result.run_s, "wall_s": time.perf_counter() - t0}
                rows.append(row)
                (HERE / "results.json").write_text(json.dumps(rows, indent=1))
                print(f"{stage} {plant} {actor} {rule}: median {100 * row['gap_median']:.2f} %, worst "
                      f"{100 * row['gap_worst']:.2f} %, run {row['run_s']:.0f} s", flush=True)


def chosen() -> str:
    rows = [r for r in _rows() if r["stage"] == "screen"]
    by = {k: [r["gap_median"] for r in rows if r["rule"] == k] for k in RULES}
    complete = {k: float(np.mean(g)) for k, g in by.items() if len(g) == len(tuning.PLANTS)}
    if len(complete) < len(RULES):
        raise SystemExit("rules study: run the screen stage first")
    return min(complete, key=complete.get)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stage", choices=("screen", "heldout", "table"))
    p.add_argument("--actors", default="prl")
    p.add_argument("--rules", default=",".join(RULES))
    args = p.parse_args()
    from prl_jax.devices import use_host_devices
    use_host_devices()
    if args.stage == "screen":
        cache = {}
        _train("screen", list(tuning.PLANTS), args.rules.split(","), args.actors.split(","), tuning.SCREEN_SEEDS,
               lambda q: tuning.PLANTS[q], lambda q: cache.setdefault(q, tuning.c_star(q)))
    elif args.stage == "heldout":
        if chosen() == "ddpg":
            print("rules study: the screen chose ddpg, whose held-out rows are experiments/heldout's tuned rows")
            return table()
        opt = json.loads((HERE.parent / "heldout" / "optima.json").read_text())
        _train("heldout", [heldout.path(n) for n in heldout.PLANTS], [chosen()], args.actors.split(","),
               heldout.SEEDS, lambda q: heldout.EPISODES, lambda q: opt[q.split(":")[1]]["c_star"])
    table()


def table() -> None:
    pct = lambda v: f"{100 * v:.1f} %"
    rows = _rows()
    lines = ["# Learning rules through the seam: DDPG, TD3, SAC with the `tuned` set", "",
             "Generated by `python experiments/rules/study.py table`. Final deterministic policy; gap "
             "(C - C*)/C*, median and worst over the seeds.", ""]
    for stage, title in (("screen", "Tuning plants, PRL, seeds 0-4"),
                         ("heldout", "Held-out plants, seeds 100-104, 400 episodes")):
        part = [r for r in rows if r["stage"] == stage]
        if not part:
            continue
        lines += [f"## {title}", "", "| plant | actor | rule | gap median | gap worst | kept-best median | run time |",
                  "|---|---|---|---|---|---|---|"]
        for r in sorted(part, key=lambda r: (r["plant"], r["actor"], list(RULES).index(r["rule"]))):
            lines.append(f"| {short(r['plant'])} | {r['actor'].upper()} | {r['rule']} | "
                         f"{pct(r['gap_median'])} | {pct(r['gap_worst'])} | {pct(r['best_gap_median'])} | "
                         f"{r['run_s']:.0f} s |")
        lines.append("")
    (HERE / "table.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
