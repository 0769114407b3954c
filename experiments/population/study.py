"""Population-based training (``Config.population_every``) against independent seeds.

    python experiments/population/study.py screen    # tuning plants, seeds 0-4: choose a variant
    python experiments/population/study.py heldout   # the chosen variant on the held-out plants
    python experiments/population/study.py table     # table.md from results.json

A population of P = 5 members is the 5 runs of one program, so it costs what 5 independent
seeds cost (same episodes, same networks; the population step is a sort and a gather).
Both are judged the same way: the *answer* is the member (or seed) whose final
deterministic cost from x0 is lowest -- model-free, the signal kept-best uses -- and the
median and worst member say what a single run gives. Variants are chosen on the tuning
plants (fo, mr, spring, ice) and only reported on the held-out plants
(``experiments/heldout``, seeds 100-104, 400 episodes), whose independent rows are that
suite's own ``tuned`` rows. Rows are appended to results.json as they finish (resumes).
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

#: variant -> overrides of the tuned set
VARIANTS = {
    "independent": {},
    "pbt50": {"population_every": 50},
    "pbt100": {"population_every": 100},
}


def chosen() -> str:
    """The population variant the screen chose: the lowest mean answer gap over the tuning
    plants (the held-out plants play no part)."""
    rows = [r for r in _rows() if r["stage"] == "screen" and r["variant"] != "independent"]
    by = {v: [r["answer_gap"] for r in rows if r["variant"] == v] for v in VARIANTS if v != "independent"}
    complete = {v: float(np.mean(g)) for v, g in by.items() if len(g) == len(tuning.PLANTS)}
    if not complete:
        raise SystemExit("population study: run the screen stage first (it chooses the variant)")
    return min(complete, key=complete.get)


def summary(result, cstar: float) -> dict:
    final = np.asarray(result.final_cost)
    gap = (final - cstar) / cstar
    pick = int(np.argmin(np.where(np.isfinite(final), final, np.inf)))
    pop = result.population
    return {"costs": final.tolist(), "answer_gap": float(gap[pick]), "gap_median": float(np.median(gap)),
            "gap_worst": float(np.max(gap)),
            "best_gap_median": float(np.median((result.best_cost - cstar) / cstar)),
            "copies": None if pop is None else int(np.sum(pop["source"] >= 0)),
            "final_hp": None if pop is None else {k: np.asarray(v)[:, -1].tolist()
                                                  for k, v in pop.items() if k != "source"},
            "compile_s": result.compile_s, "run_s": result.run_s}


def short(plant: str) -> str:
    """fo, or the held-out suite's tri, or ice for experiments.learning_quality.ice:plant."""
    mod, _, attr = plant.partition(":")
    return plant if not attr else (attr if attr != "plant" else mod.split(".")[-1])


def _rows() -> list:
    path = HERE / "results.json"
    return json.loads(path.read_text()) if path.is_file() else []


def _train(stage, plants, variants, actors, seeds, episodes_of, cstar_of) -> None:
    from prl_jax.config import Config
    from prl_jax.execution import run
    rows = _rows()
    done = {(r["stage"], r["plant"], r["actor"], r["variant"]) for r in rows}
    for plant in plants:
        for actor in actors:
            for variant in variants:
                if (stage, plant, actor, variant) in done:
                    continue
                config = Config(plant=plant, actor=actor, episodes=episodes_of(plant)).with_options(
                    "tuned", **VARIANTS[variant])
                t0 = time.perf_counter()
                result = run(config, seeds=seeds)
                row = {"stage": stage, "plant": plant, "actor": actor, "variant": variant,
                       "options": config.option_set, "seeds": seeds, "episodes": config.episodes,
                       "c_star": cstar_of(plant), **summary(result, cstar_of(plant)),
                       "wall_s": time.perf_counter() - t0}
                rows.append(row)
                (HERE / "results.json").write_text(json.dumps(rows, indent=1))
                print(f"{stage} {plant} {actor} {variant}: answer {100 * row['answer_gap']:.2f} %, median "
                      f"{100 * row['gap_median']:.2f} %, worst {100 * row['gap_worst']:.2f} %, "
                      f"run {row['run_s']:.0f} s", flush=True)


def screen() -> None:
    cache = {}
    cstar = lambda p: cache.setdefault(p, tuning.c_star(p))
    _train("screen", list(tuning.PLANTS), list(VARIANTS), ["prl"], tuning.SCREEN_SEEDS,
           lambda p: tuning.PLANTS[p], cstar)


def heldout_stage(actors) -> None:
    opt = json.loads((HERE.parent / "heldout" / "optima.json").read_text())
    _train("heldout", [heldout.path(n) for n in heldout.PLANTS], [chosen()], actors, heldout.SEEDS,
           lambda p: heldout.EPISODES, lambda p: opt[p.split(":")[1]]["c_star"])


def _independent_heldout() -> list:
    """The held-out suite's own tuned rows, in this study's terms (same seeds, episodes, code)."""
    out = []
    for r in json.loads((HERE.parent / "heldout" / "results.json").read_text()):
        if r["variant"] != "tuned":
            continue
        gap = (np.asarray(r["costs"]) - r["c_star"]) / r["c_star"]
        out.append({"stage": "heldout", "plant": heldout.path(r["plant"]), "actor": r["actor"],
                    "variant": "independent", "seeds": r["seeds"], "answer_gap": float(gap.min()),
                    "gap_median": float(np.median(gap)), "gap_worst": float(gap.max()),
                    "copies": None, "run_s": r["run_s"], "from": "experiments/heldout/results.json"})
    return out


def table() -> None:
    pct = lambda v: f"{100 * v:.1f} %"
    rows = _rows()
    lines = ["# Population-based training against independent seeds, PRL and RL, `tuned` set", "",
             "Generated by `python experiments/population/study.py table`. P = 5 members or seeds, same "
             "episodes. *answer*: the member with the lowest final deterministic cost (model-free "
             "selection); median and worst over the 5.", ""]
    for stage, title, extra in (("screen", "Tuning plants (seeds 0-4): the choice", []),
                                ("heldout", "Held-out plants (seeds 100-104, 400 episodes): the screen's choice",
                                 _independent_heldout())):
        part = [r for r in rows if r["stage"] == stage] + extra
        if not part:
            continue
        lines += [f"## {title}", "", "| plant | actor | variant | answer gap | gap median | gap worst | copies "
                  "| run time |", "|---|---|---|---|---|---|---|---|"]
        order = {v: i for i, v in enumerate(VARIANTS)}
        for r in sorted(part, key=lambda r: (r["plant"], r["actor"] != "prl", order[r["variant"]])):
            lines.append(f"| {short(r['plant'])} | {r['actor'].upper()} | {r['variant']} | {pct(r['answer_gap'])} | "
                         f"{pct(r['gap_median'])} | {pct(r['gap_worst'])} | "
                         f"{'' if r['copies'] is None else r['copies']} | {r['run_s']:.0f} s |")
        lines.append("")
    (HERE / "table.md").write_text("\n".join(lines))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stage", choices=("screen", "heldout", "table"))
    p.add_argument("--actors", default="prl,rl")
    args = p.parse_args()
    from prl_jax.devices import use_host_devices
    use_host_devices()
    if args.stage == "screen":
        screen()
    elif args.stage == "heldout":
        heldout_stage(args.actors.split(","))
    table()


if __name__ == "__main__":
    main()
