"""The learning-quality study: which model-free options bring the final policy near the
optimum, chosen on seeds 0-4 and confirmed on fresh seeds 100-109.

    python experiments/learning_quality/study.py confirm            # paper vs tuned (+ refine)
    python experiments/learning_quality/study.py screen --round F   # one screening round
    python experiments/learning_quality/study.py converge           # the convergence rule, mr and fo
    python experiments/learning_quality/study.py budget --seeds 0-4  # spring with 4000 episodes
    python experiments/learning_quality/study.py budget --episodes 2000 --eval-every 1 --population-every 50
    python experiments/learning_quality/study.py recommended        # the README's set on seeds 100-109
    python experiments/learning_quality/study.py recommended --plants fo --actors prl --seeds 400-449
    python experiments/learning_quality/study.py table              # rebuild table.md

``screen`` trains the variants of a round (a static base and traced changes, all in one
program) on seeds 0-4 of fo and mr, PRL; ``confirm`` trains the paper and the tuned option
set, RL and PRL, on seeds 100-109 of every plant of the study (and refines the final
policies, model-based), and records wall times measured in the same process. Results go
to ``screen.jsonl`` / ``confirm.json`` beside this file; ``table`` writes ``table.md``.
Every gap is (C - C*)/C* of a deterministic policy against ``prl_jax.optimal``'s optimum of
the same discretisation. No option uses knowledge of the optimal trajectory.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # the ice plant is experiments.learning_quality.ice
from experiments.seeds import populations, seed_list  # noqa: E402
from experiments.stopping import kept_best_steps, stopped  # noqa: E402

PLANTS = {"fo": 500, "mr": 300, "spring": 500, "experiments.learning_quality.ice:plant": 300}
SCREEN_SEEDS, CONFIRM_SEEDS = list(range(5)), list(range(100, 110))
#: the README's recommended model-free set: tuned + a population step every 50 episodes over
#: the 5 runs of a program + an evaluation after every episode, answered by the kept-best actor
RECOMMENDED = dict(population_every=50, eval_every=1)
#: the population's convergence rule (``Config.patience``, ``patience_tol``) at the generous
#: budget: the candidates, read off the recommended set's 4000-episode runs on seeds 0-4
#: (``stopping``). Fixed before those runs: the rule chosen is the one that runs the fewest
#: episodes over the four tuning plants while every plant still meets its issue-17 target
#: at the stop (fo, mr, ice: PRL kept-best median <= 2 %, worst <= 5 %; spring: median
#: <= 25 %, every seed below u = 0).
STOPPING = [(p, t) for t in (0.001, 0.01) for p in (100.0, 250.0, 500.0, 1000.0)]
#: the recommended set with a generous budget and the rule chosen from STOPPING
GENEROUS = dict(RECOMMENDED, patience=1000.0, patience_tol=0.01)
GENEROUS_EPISODES = 4000

# the screening rounds, in the order they ran (screen.jsonl holds what they measured;
# rounds 0 and A-C ran on an earlier revision of the trainer, the same algorithm):
# (plants, static base, [(name, traced changes)])
_P0 = dict(x0_noise=0.5, sat_guard=1.0)
_P1 = dict(_P0, tau=0.01, policy_average=0.002)
_P2 = dict(_P1, noise_correlation=0.99)
_P3 = dict(_P2, policy_average=0.0005)
_N = dict(n_step=10, n_envs=4)
FO_MR = ("fo", "mr")
ALL = tuple(PLANTS)
_T = dict(_P3, x0_noise=0.25, x0_noise_decay=1.0)  # the tuned set's traced values
ROUNDS = {
    "A": (FO_MR, _N, [("n10 e4 x0n.5 guard", _P0), ("lrdec.9", dict(_P0, actor_lr_decay=0.9, critic_lr_decay=0.9)),
                      ("sigdec1", dict(_P0, sigma_decay=1.0)), ("tau.02", dict(_P0, tau=0.02)),
                      ("clr1e-3", dict(_P0, critic_lr=1e-3)), ("x0n1", dict(_P0, x0_noise=1.0))]),
    "B": (FO_MR, _N, [("pa.002", dict(_P0, policy_average=0.002)), ("pa.0005", dict(_P0, policy_average=0.0005)),
                      ("sig.03", dict(_P0, sigma=0.03)), ("alr5e-4", dict(_P0, actor_lr=5e-4)),
                      ("tau.01", dict(_P0, tau=0.01))]),
    "C": (FO_MR, _N, [("t01pa002", _P1), ("+x0n.25", dict(_P1, x0_noise=0.25)),
                      ("+cdec.9", dict(_P1, critic_lr_decay=0.9)), ("+adec.9", dict(_P1, actor_lr_decay=0.9)),
                      ("+sig.02", dict(_P1, sigma=0.02))]),
    "D": (FO_MR, _N, [("base", _P1), ("rho.9", dict(_P1, noise_correlation=0.9)),
                      ("rho.97", dict(_P1, noise_correlation=0.97)), ("rho.99", _P2),
                      ("rho.9 sig.1", dict(_P1, noise_correlation=0.9, sigma=0.1)),
                      ("bal.1", dict(_P1, selector_balance=0.1)), ("bal1", dict(_P1, selector_balance=1.0))]),
    "F": (FO_MR, _N, [("rho.99", _P2), ("rho.99 sig.1", dict(_P2, sigma=0.1)), ("rho.99 sig.03", dict(_P2, sigma=0.03)),
                      ("rho.995", dict(_P2, noise_correlation=0.995)), ("rho.99 bal.1", dict(_P2, selector_balance=0.1)),
                      ("rho.99 pa.0005", _P3), ("rho.99 tau.005", dict(_P2, tau=0.005)),
                      ("rho.99 x0n.25", dict(_P2, x0_noise=0.25))]),
    "G": (("spring",), _N, [("rho.99", _P2), ("rho.99 sig.01", dict(_P2, sigma=0.01)),
                            ("rho.99 x0n.05", dict(_P2, x0_noise=0.05))]),
    "I": (("fo", "mr", "spring"), _N, [("x0n0", dict(_P3, x0_noise=0.0)), ("x0n.05", dict(_P3, x0_noise=0.05)),
                                       ("x0n.1", dict(_P3, x0_noise=0.1)), ("x0n.5", _P3)]),
    "K": (("fo", "mr", "spring"), _N, [("x0n.5 dec1", dict(_P3, x0_noise_decay=1.0)),
                                       ("x0n.5 dec.9", dict(_P3, x0_noise_decay=0.9)),
                                       ("x0n.25 dec1", dict(_P3, x0_noise=0.25, x0_noise_decay=1.0)),
                                       ("x0n1 dec1", dict(_P3, x0_noise=1.0, x0_noise_decay=1.0)),
                                       ("x0n.1", dict(_P3, x0_noise=0.1))]),
    # scale-free options (issue: unseen plants), against tuned on the same seeds, all tuning plants
    "S0": (ALL, _N, [("tuned", _T)]),
    "S1": (ALL, dict(_N, scaled_obs=True, scaled_reward=True), [("obs+reward scaled, x0n.25 abs", _T)]),
    # x0n .1 in the plant's state scale is fo's tuned perturbation in its own units (0.25 / 2.98)
    "S2": (ALL, dict(_N, scaled_obs=True, scaled_reward=True, scaled_x0_noise=True),
           [("all scaled, x0n.1 (the scaled set)", dict(_T, x0_noise=0.1))]),
    # kept-best from an evaluation after every episode instead of every 10th (the same
    # training, if evaluating consumes no randomness: S0's final costs again)
    "E1": (ALL, dict(_N, eval_every=1), [("tuned, evaluated every episode", _T)]),
    # and with the population study's choice (a step every 50 episodes over the 5 seeds)
    "E2": (ALL, dict(_N, eval_every=1, population_every=50), [("tuned + pbt50, evaluated every episode", _T)]),
    # fo's fresh seeds 105-109 (and 3 of 10 of 100-109) end at the local optimum that does not
    # cross x = 1 (C = 6.94-6.97, 5.2-5.6 %), which seeds 0-4 never showed: more exploration,
    # screened on 15 more choosing seeds (5-19, --seeds 5-19) for its rate of such seeds
    "R": (("fo",), _N, [("tuned", _T), ("x0n.5 dec.9", dict(_T, x0_noise=0.5, x0_noise_decay=0.9)),
                        ("x0n1", dict(_T, x0_noise=1.0)), ("sig.1 sigdec1", dict(_T, sigma=0.1, sigma_decay=1.0)),
                        ("sig.2 sigdec1", dict(_T, sigma=0.2, sigma_decay=1.0)), ("alr5e-4", dict(_T, actor_lr=5e-4))]),
    # round R's two variants without a seed above 5 % on fo, on the other tuning plants'
    # choosing seeds 0-4 (a variant for every plant must not cost them; x0n.5 is absolute
    # and cost spring in round K)
    "R2": (("mr", "spring", "experiments.learning_quality.ice:plant"), _N,
           [("tuned", _T), ("x0n.5 dec.9", dict(_T, x0_noise=0.5, x0_noise_decay=0.9)),
            ("sig.2 sigdec1", dict(_T, sigma=0.2, sigma_decay=1.0))]),
    # the one that passed R and R2, against tuned on fresh seeds (--seeds 300-309), every
    # tuning plant: its confirmation
    "R3": (ALL, _N, [("tuned", _T), ("sig.2 sigdec1", dict(_T, sigma=0.2, sigma_decay=1.0))]),
    # R3's exploration inside the recommended set (a population of 5 copies its best member
    # into its worst, so one crossing member could carry the others over x = 1): fo's 15 more
    # choosing seeds (--seeds 5-19, three populations), counting kept-best seeds above 5 %.
    # The rule, fixed before it ran: it goes to P2 if it has fewer such seeds than the
    # recommended set and a kept-best median at most 0.3 points higher
    "P": (("fo",), dict(_N, **RECOMMENDED), [("recommended", _T),
                                             ("recommended+explore", dict(_T, sigma=0.2, sigma_decay=1.0))]),
    # ... on the other tuning plants' choosing seeds 0-4 (one population each): it must not
    # cost them (kept-best median at most 0.3 points higher on mr and ice, 10 on spring);
    # then P3, fresh seeds 400-409 of every tuning plant (--seeds 400-409, two populations).
    # Neither ran: P's rule stopped the exploration variant
    "P2": (("mr", "spring", "experiments.learning_quality.ice:plant"), dict(_N, **RECOMMENDED),
           [("recommended", _T), ("recommended+explore", dict(_T, sigma=0.2, sigma_decay=1.0))]),
    "P3": (ALL, dict(_N, **RECOMMENDED), [("recommended", _T),
                                          ("recommended+explore", dict(_T, sigma=0.2, sigma_decay=1.0))]),
    # P ended both with no seed above 5 % (the explore variant's median 0.56 points higher:
    # out). The recommended set's recorded miss on fresh seeds (105-109: 3 of 5 runs at the
    # non-crossing optimum) was thought to be a population's, so: 25 more choosing seeds
    # (--seeds 20-44, five populations), and two ways for a crossing member to reach more of
    # the others -- two copiers a step instead of one, or a step every 25 episodes instead
    # of 50. The rule, fixed before it ran: a variant with fewer kept-best seeds above 5 %
    # than the recommended set and a median at most 0.3 points higher goes to the other
    # plants. (That miss had run without the population: ``recommended`` dropped it until
    # 2026-12-24, see recommended.json's ``corrected``; rerun with it, 105-109 end at most 2.1 %.)
    "P4": (("fo",), dict(_N, **RECOMMENDED), [("recommended", _T), ("recommended, 2 copiers", dict(_T, population_fraction=0.4)),
                                             ("recommended, pbt25", dict(_T, population_every=25))]),
}


def c_star(plant: str) -> float:
    from prl_jax import optimal, systems
    return float(optimal.solve(*systems.make(plant)).cost)


def zero_cost(plant: str) -> float:
    """C of u = 0 throughout: the do-nothing baseline a learned policy must beat."""
    import jax.numpy as jnp

    from prl_jax import systems
    system, params = systems.make(plant)
    return float(systems.rollout(system, params, jnp.zeros((system.n_steps, system.n_u))).cost)


def summarise(result, idx: tuple, cstar: float, more=()) -> dict:
    """The seeds of one grid point (``idx``: (g,), or () without a grid) of a RunResult,
    and of the same point of each RunResult in ``more`` (other seeds: populations of 5)."""
    from prl_jax.metrics import selector_report
    results = [result, *more]
    cat = lambda get: np.concatenate([np.asarray(get(r)[idx]) for r in results])
    fc, bc = cat(lambda r: r.final_cost), cat(lambda r: r.best_cost)
    gap = (fc - cstar) / cstar
    reports = [selector_report(c, m, int(c.max()) + 1, int(m.max()) + 1)
               for c, m in zip(cat(lambda r: r.final["choices"]), cat(lambda r: r.final["modes"]))]
    return {"costs": fc.tolist(), "best_costs": bc.tolist(), "gap_median": float(np.median(gap)),
            "gap_worst": float(np.max(gap)), "best_gap_median": float(np.median((bc - cstar) / cstar)),
            "multi_region": int(sum(len(r["regions_visited"]) >= 2 for r in reports)),
            "agreement": [r["agreement"] for r in reports],
            "subpolicies_used": [len(r["subpolicies_used"]) for r in reports],
            "critic_bias": float(np.median(cat(lambda r: r.eval_metrics["V_pred"])[:, -1] - fc)),
            "diverged": int(cat(lambda r: r.diverged).sum())}


def screen(round_name: str, plants=None, seeds=tuple(SCREEN_SEEDS)) -> None:
    """A round's variants on ``seeds``, PRL: all in one program (a grid of traced changes),
    or, where the round's static base has a population step, each variant as populations
    of 5 seeds of its own (a population spans a program's runs: variants must not mix)."""
    from prl_jax.config import Config, stack_hparams
    from prl_jax.execution import run
    round_plants, static, variants = ROUNDS[round_name]
    seeds = list(seeds)
    for plant in plants or round_plants:
        cstar = c_star(plant)
        base = Config(plant=plant, actor="prl", episodes=PLANTS[plant], **static)
        configs = [base.replace(**changes) for _, changes in variants]
        t0 = time.perf_counter()
        if static.get("population_every"):
            summaries = []
            for config in configs:
                results = [run(config, seeds=pop) for pop in populations(seeds)]
                summaries.append(summarise(results[0], (), cstar, results[1:]))
        else:
            result = run(base, seeds=seeds, grid=stack_hparams(configs))
            summaries = [summarise(result, (g,), cstar) for g in range(len(configs))]
        with open(HERE / "screen.jsonl", "a") as f:
            for (name, changes), summary in zip(variants, summaries):
                row = {"round": round_name, "plant": plant, "actor": "prl", "variant": name,
                       "static": static, "changes": changes, "seeds": seeds,
                       **summary, "wall_s": time.perf_counter() - t0}
                f.write(json.dumps(row) + "\n")
                above = sum(c > 1.05 * cstar for c in row["best_costs"])
                print(f"{round_name} {plant} {name:28s} median {100 * row['gap_median']:6.2f} %  "
                      f"worst {100 * row['gap_worst']:6.2f} %  kept-best {100 * row['best_gap_median']:6.2f} % / "
                      f"{100 * (max(row['best_costs']) / cstar - 1):6.2f} %, {above} above 5 %", flush=True)


def confirm(plants=tuple(PLANTS), refine=True) -> None:
    from prl_jax.config import Config
    from prl_jax.execution import run
    from prl_jax.refine import make_refiner
    out_path = HERE / "confirm.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else []
    done = {(r["plant"], r["actor"], r["options"]) for r in rows}
    for plant in plants:
        cstar = c_star(plant)
        for actor in ("prl", "rl"):
            for options in ("paper", "tuned"):
                if (plant, actor, options) in done:
                    continue
                config = Config(plant=plant, actor=actor, episodes=PLANTS[plant]).with_options(options)
                t0 = time.perf_counter()
                result = run(config, seeds=CONFIRM_SEEDS)
                row = {"plant": plant, "actor": actor, "options": options, "seeds": CONFIRM_SEEDS,
                       "c_star": cstar, "config": config.to_dict(), **summarise(result, (), cstar),
                       "compile_s": result.compile_s, "run_s": result.run_s,
                       "wall_s": time.perf_counter() - t0}
                if refine and options == "tuned":
                    t1 = time.perf_counter()
                    ref = make_refiner(result.trainer)(result.actor_params)
                    gaps = (ref.cost - cstar) / cstar
                    row["refined"] = {"costs": ref.cost.tolist(), "gap_median": float(np.median(gaps)),
                                      "gap_worst": float(np.max(gaps)),
                                      "multi_region": int(sum(len(set(s.tolist())) >= 2 for s in ref.schedules)),
                                      "seconds": time.perf_counter() - t1}
                rows.append(row)
                out_path.write_text(json.dumps(rows, indent=1))
                print(f"{plant} {actor} {options}: median {100 * row['gap_median']:.2f} %, worst "
                      f"{100 * row['gap_worst']:.2f} %, run {row['run_s']:.1f} s", flush=True)


def converge(plants=("mr", "fo"), patience=100.0, max_episodes=1000) -> None:
    """The convergence rule: tuned PRL on seeds 0-4 with a generous budget; where it stops,
    and the gap and wall time against the fixed-length screening row (S0) of the same seeds."""
    from prl_jax.config import Config
    from prl_jax.execution import run
    out_path = HERE / "converge.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else []
    for plant in plants:
        cstar = c_star(plant)
        config = Config(plant=plant, actor="prl", episodes=max_episodes).with_options("tuned", patience=patience)
        t0 = time.perf_counter()
        result = run(config, seeds=SCREEN_SEEDS)
        row = {"plant": plant, "actor": "prl", "options": config.option_set, "seeds": SCREEN_SEEDS,
               "episodes_max": max_episodes, "episodes_run": result.episodes_run,
               "stopped_at": result.stopped_at.tolist(), **summarise(result, (), cstar),
               "compile_s": result.compile_s, "run_s": result.run_s, "wall_s": time.perf_counter() - t0}
        rows.append(row)
        out_path.write_text(json.dumps(rows, indent=1))
        print(f"converge {plant}: stopped at {row['stopped_at']}, ran {row['episodes_run']} of {max_episodes}, "
              f"median {100 * row['gap_median']:.2f} %, worst {100 * row['gap_worst']:.2f} %, run {row['run_s']:.0f} s",
              flush=True)


def budget(plant="spring", episodes=4000, seeds=tuple(SCREEN_SEEDS), marks=(500, 1000, 2000, 3000, 4000),
           eval_every=10, population_every=0) -> None:
    """Tuned PRL with a long budget: one run's deterministic gap at each of ``marks``
    (episodes) and the kept-best gap up to it, then the final and kept-best policies. A run
    of 4000 episodes is not a 500-episode run continued: the schedules that depend on the
    budget (x0 noise decay, learning-rate decay) stretch with it. ``eval_every=1`` and
    ``population_every=50`` make it the README's recommended set (round E2's settings)."""
    from prl_jax.config import Config
    from prl_jax.execution import run
    out_path = HERE / "budget.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else []
    cstar, zero = c_star(plant), zero_cost(plant)
    config = Config(plant=plant, actor="prl", episodes=episodes).with_options(
        "tuned", eval_every=eval_every, population_every=population_every)
    t0 = time.perf_counter()
    result = run(config, seeds=list(seeds))
    gap = lambda c: ((np.asarray(c, float) - cstar) / cstar).tolist()
    eval_C = np.asarray(result.eval_C)          # (seeds, 1 + episodes / eval_every): the first is before training
    every = config.eval_every
    row = {"plant": plant, "actor": "prl", "options": config.option_set, "seeds": list(seeds), "episodes": episodes,
           "c_star": cstar, "zero_cost": zero, "eval_every": every, "population_every": population_every,
           "final_gap": gap(result.final_cost), "best_gap": gap(result.best_cost),
           "best_episode": np.asarray(result.best_episode).tolist(), "diverged": int(result.diverged.sum()),
           "marks": {str(m): {"gap": gap(eval_C[:, m // every]), "kept_best_gap": gap(eval_C[:, 1:m // every + 1].min(1))}
                     for m in marks if m <= episodes},
           "compile_s": result.compile_s, "run_s": result.run_s, "wall_s": time.perf_counter() - t0}
    key = lambda r: (r["plant"], r["episodes"], tuple(r["seeds"]), r.get("eval_every", 10), r.get("population_every", 0))
    old = next((r for r in rows if key(r) == key(row)), None)
    if old is not None:  # the same run again (to record its kept-best steps): it must reproduce the row
        row["reproduced"] = old["best_gap"] == row["best_gap"] and old["final_gap"] == row["final_gap"]
        rows[rows.index(old)] = row
    else:
        rows.append(row)
    out_path.write_text(json.dumps(rows, indent=1))
    if population_every:  # each member's kept-best steps, for the population's convergence rule
        steps_path = HERE / "budget_steps.jsonl"
        kept = [line for line in (steps_path.read_text().splitlines() if steps_path.is_file() else [])
                if tuple(json.loads(line)["key"]) != key(row)]
        kept.append(json.dumps({"key": list(key(row)), "run_s": result.run_s, "c_star": cstar, "zero_cost": zero,
                                "steps": kept_best_steps(result.eval_C, result.eval_episodes)}))
        steps_path.write_text("\n".join(kept) + "\n")
    med = lambda v: 100 * float(np.median(v))
    print(("" if old is None else f"(reproduces the earlier row: {row['reproduced']}) ") +
          f"budget {plant} {episodes} episodes, eval_every {every}, population_every {population_every}, "
          f"seeds {seeds[0]}-{seeds[-1]}: final {med(row['final_gap']):.1f} % / "
          f"{100 * max(row['final_gap']):.1f} %, kept-best {med(row['best_gap']):.1f} % / "
          f"{100 * max(row['best_gap']):.1f} %, run {row['run_s']:.0f} s", flush=True)


def stopping(rules=tuple(STOPPING)) -> list[dict]:
    """The population's convergence rule on the recorded 4000-episode runs of the
    recommended set (``budget_steps.jsonl``): per candidate (patience, tol) and plant,
    where the population would have stopped and its kept-best gaps there (exact: until it
    stops the run is the run without the rule); ``chosen`` marks the one the criterion
    beside ``STOPPING`` (the candidates) picks."""
    from prl_jax.execution import converging_chunks
    path = HERE / "budget_steps.jsonl"
    runs = [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []
    rows = []
    for patience, tol in rules:
        per_plant = []
        for r in runs:
            plant, episodes, seeds, every, _ = r["key"]
            chunk = episodes // converging_chunks(episodes // every, every)
            out = stopped(r["steps"], episodes, every, patience, tol, chunk, r["run_s"])
            gaps = [(c - r["c_star"]) / r["c_star"] for c in out["best_costs"]]
            target = (np.median(gaps) <= 0.25 and all(c < r["zero_cost"] for c in out["best_costs"])
                      if plant == "spring" else np.median(gaps) <= 0.02 and max(gaps) <= 0.05)
            per_plant.append({"plant": plant, "seeds": seeds, "episodes": episodes, **out, "gaps": gaps,
                              "meets_target": bool(target), "run_s": r["run_s"]})
        rows.append({"patience": patience, "tol": tol, "plants": per_plant,
                     "episodes_run": sum(p["episodes_run"] for p in per_plant),
                     "all_met": all(p["meets_target"] for p in per_plant)})
    met = [r for r in rows if r["all_met"] and len(r["plants"]) == len(PLANTS)]
    chosen = min(met, key=lambda r: r["episodes_run"]) if met else None
    for r in rows:
        r["chosen"] = r is chosen
    return rows


def recommended(plants=tuple(PLANTS), seeds=tuple(CONFIRM_SEEDS), actors=("prl", "rl"), population=True,
                generous=False) -> None:
    """The recommended set on the tuning plants' fresh seeds (100-109), as populations of 5
    (100-104, 105-109: a population is the 5 runs of one program, as on the held-out
    plants), RL and PRL. Chosen on seeds 0-4 (rounds E1, E2) and never run on these seeds
    before: this is its confirmation, beside ``confirm``'s independent tuned rows.
    ``population=False``: the same without the population step (tuned + an evaluation
    every episode, independent seeds), on the same seeds. ``generous``: the set with
    ``GENEROUS_EPISODES`` and the population's convergence rule (``GENEROUS``)."""
    from prl_jax.config import Config
    from prl_jax.execution import run
    out_path = HERE / "recommended.json"
    rows = json.loads(out_path.read_text()) if out_path.is_file() else []
    done = {(r["plant"], r["actor"], tuple(r["seeds"]), r["population_every"], r.get("patience", 0.0)) for r in rows}
    chosen = GENEROUS if generous else RECOMMENDED if population else dict(RECOMMENDED, population_every=0)
    picked = next((r for r in stopping() if r["chosen"]), None) if generous else None
    if picked is not None and (picked["patience"], picked["tol"]) != (GENEROUS["patience"], GENEROUS["patience_tol"]):
        raise SystemExit(f"GENEROUS gives patience {GENEROUS['patience']:g}, tol {GENEROUS['patience_tol']:g}, but "
                         f"`stopping` chose {picked['patience']:g}, {picked['tol']:g}: update GENEROUS")
    for plant in plants:
        cstar, zero = c_star(plant), zero_cost(plant)
        for actor in actors:
            for pop in populations(seeds):
                if (plant, actor, tuple(pop), chosen["population_every"], chosen.get("patience", 0.0)) in done:
                    continue
                episodes = GENEROUS_EPISODES if generous else PLANTS[plant]
                config = Config(plant=plant, actor=actor, episodes=episodes).with_options("tuned", **chosen)
                t0 = time.perf_counter()
                result = run(config, seeds=pop)
                gap = lambda c: ((np.asarray(c, float) - cstar) / cstar).tolist()
                row = {"plant": plant, "actor": actor, "options": config.option_set,
                       "population_every": config.population_every, "eval_every": config.eval_every, "seeds": pop,
                       "episodes": config.episodes, "patience": config.patience, "patience_tol": config.patience_tol,
                       "episodes_run": result.episodes_run, "c_star": cstar, "zero_cost": zero,
                       "final_gap": gap(result.final_cost), "best_gap": gap(result.best_cost),
                       "diverged": int(result.diverged.sum()), "compile_s": result.compile_s,
                       "run_s": result.run_s, "wall_s": time.perf_counter() - t0}
                rows.append(row)
                out_path.write_text(json.dumps(rows, indent=1))
                med = lambda v: 100 * float(np.median(v))
                print(f"recommended {plant} {actor} pbt{config.population_every} seeds {pop[0]}-{pop[-1]}: "
                      f"kept-best {med(row['best_gap']):.2f} % "
                      f"/ {100 * max(row['best_gap']):.2f} %, final {med(row['final_gap']):.2f} % / "
                      f"{100 * max(row['final_gap']):.2f} %, run {row['run_s']:.0f} s", flush=True)


def table() -> None:
    lines = []
    confirm_rows = json.loads((HERE / "confirm.json").read_text()) if (HERE / "confirm.json").is_file() else []
    pct = lambda v: f"{100 * v:.1f} %"
    if confirm_rows:
        zero = {p: zero_cost(p) for p in dict.fromkeys(r["plant"] for r in confirm_rows)}
        lines += ["## Confirmation: seeds 100-109 (fresh), final deterministic policy", "",
                  "| plant | actor | options | gap median | gap worst | kept-best gap | ≥ 2 regions | C < C(u = 0) "
                  "| agreement | critic bias | model-based refine: median / worst | run time |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in confirm_rows:
            ref = r.get("refined")
            plant = r["plant"].split(":")[0].rsplit(".", 1)[-1]
            agree = [a for a in r["agreement"] if a is not None]
            lines.append(f"| {plant} | {r['actor'].upper()} | {r['options']} | {pct(r['gap_median'])} | "
                         f"{pct(r['gap_worst'])} | {pct(r['best_gap_median'])} | {r['multi_region']}/{len(r['seeds'])} | "
                         f"{sum(c < zero[r['plant']] for c in r['costs'])}/{len(r['seeds'])} | "
                         + (f"{pct(float(np.median(agree)))} ({len(agree)})" if r["actor"] == "prl" and agree else "")
                         + f" | {r['critic_bias']:+.3f} | "
                         + (f"{pct(ref['gap_median'])} / {pct(ref['gap_worst'])}" if ref else "not run")
                         + f" | {r['run_s']:.1f} s |")
        lines.append("")
    rec_path = HERE / "recommended.json"
    if rec_path.is_file():
        lines += ["## The recommended set, confirmed on fresh seeds, as populations of 5", "",
                  "*recommended*: tuned + `population_every=50` + `eval_every=1`; *without population*: tuned + "
                  "`eval_every=1`, independent seeds, the same seeds. Kept-best: the actor of each run's lowest "
                  "deterministic evaluation from x0 (model-free). Cells: median / worst seed over all seeds, then "
                  "per population (of two). Rows recorded before 2026-12-24 as recommended ran without a "
                  "population (`corrected` in recommended.json).", "",
                  "| plant | actor | set | seeds | kept-best: all seeds | kept-best: per population | kept-best above 5 % "
                  "| final: all seeds | every seed below u = 0 | run time (all programs) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        both = lambda v: f"{pct(float(np.median(v)))} / {pct(max(v))}"
        groups: dict = {}
        for r in json.loads(rec_path.read_text()):
            block = (r["seeds"][0] // 100) * 100
            groups.setdefault((r["plant"], r["actor"], r["population_every"], block, r.get("patience", 0.0)),
                              []).append(r)
        for (plant, actor, every, _, patience), rs in sorted(groups.items(), key=lambda kv: (
                list(PLANTS).index(kv[0][0]), kv[0][1], kv[0][3], -kv[0][2], kv[0][4])):
            rs = sorted(rs, key=lambda r: r["seeds"][0])
            best = [g for r in rs for g in r["best_gap"]]
            final = [g for r in rs for g in r["final_gap"]]
            below = all(r["c_star"] * (1 + g) < r["zero_cost"] for r in rs for g in r["best_gap"])
            per = " \\| ".join(both(r["best_gap"]) for r in rs) if len(rs) <= 2 else f"{len(rs)} populations"
            label = (f"recommended, {rs[0]['episodes']} episodes, stops after {patience:g} without a "
                     f"{rs[0]['patience_tol']:g} gain (ran {', '.join(str(r['episodes_run']) for r in rs)})"
                     if patience else "recommended" if every else "without population")
            lines.append(f"| {plant.split(':')[0].rsplit('.', 1)[-1]} | {actor.upper()} | "
                         f"{label} | {rs[0]['seeds'][0]}-{rs[-1]['seeds'][-1]} | "
                         f"{both(best)} | {per} | {sum(g > 0.05 for g in best)} of {len(best)} | {both(final)} | "
                         f"{'yes' if below else 'no'} | {sum(r['run_s'] for r in rs):.0f} s |")
        lines.append("")
    converge_path = HERE / "converge.json"
    if converge_path.is_file():
        lines += ["## Convergence rule: tuned PRL, seeds 0-4, patience 100 episodes", "",
                  "| plant | episodes run (budget) | stopped at | gap median | gap worst | run time |",
                  "|---|---|---|---|---|---|"]
        for r in json.loads(converge_path.read_text()):
            lines.append(f"| {r['plant']} | {r['episodes_run']} ({r['episodes_max']}) | {r['stopped_at']} | "
                         f"{pct(r['gap_median'])} | {pct(r['gap_worst'])} | {r['run_s']:.0f} s |")
        lines.append("")
    budget_path = HERE / "budget.json"
    if budget_path.is_file():
        lines += ["## A longer budget: tuned PRL (the deterministic gap of one run at each mark; "
                  "kept-best: the policy of the run's lowest evaluation)", "",
                  "| plant | variant | seeds | episodes | at 500 | at 1000 | at 2000 | at 3000 | final | kept-best "
                  "| every seed below u = 0 | run time |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        both = lambda v: f"{pct(float(np.median(v)))} / {pct(max(v))}"
        for r in json.loads(budget_path.read_text()):
            marks = [both(r["marks"][m]["gap"]) if m in r["marks"] else "" for m in ("500", "1000", "2000", "3000")]
            below = all(r["c_star"] * (1 + g) < r["zero_cost"] for g in r["final_gap"])
            every = {10: "", 1: ", evaluated every episode"}.get(r["eval_every"], f", evaluated every {r['eval_every']}")
            variant = "tuned" + every + (f" + pbt{r['population_every']}" if r.get("population_every") else "")
            lines.append(f"| {r['plant']} | {variant} | {r['seeds'][0]}-{r['seeds'][-1]} | {r['episodes']} "
                         f"| {' | '.join(marks)} "
                         f"| {both(r['final_gap'])} "
                         f"| {both(r['best_gap'])} | {'yes' if below else 'no'} | {r['run_s']:.0f} s |")
        lines += ["", "(cells: median / worst seed)", ""]
    rules = stopping()
    if rules and rules[0]["plants"]:
        lines += ["## The population's convergence rule on the recommended set's 4000-episode runs "
                  "(seeds 0-4, one population; `stopping`)", "",
                  "Read off the runs' kept-best steps (`budget_steps.jsonl`): until the rule stops the population "
                  "the run is the run without it, so where it stops and what each member keeps are exact; the "
                  "run time is pro rata of the episodes. The rule chosen (**bold**) runs the fewest episodes with "
                  "every plant at its target (`STOPPING`).", "",
                  "| patience | tol | " + " | ".join(p["plant"].split(":")[0].rsplit(".", 1)[-1] + ": stopped at, "
                                                     "kept-best" for p in rules[0]["plants"])
                  + " | episodes run (of) | run time, pro rata (of) | all targets met |",
                  "|---|---|" + "---|" * len(rules[0]["plants"]) + "---|---|---|"]
        for r in rules:
            cells = [f"{p['stopped_at'] if p['stopped_at'] > 0 else 'never'}, {pct(float(np.median(p['gaps'])))} / "
                     f"{pct(max(p['gaps']))}"
                     + ("" if p["meets_target"] else " (missed)") for p in r["plants"]]
            patience = f"**{r['patience']:g}**" if r["chosen"] else f"{r['patience']:g}"
            lines.append(f"| {patience} | {r['tol']:g} | {' | '.join(cells)} | "
                         f"{r['episodes_run']} ({sum(p['episodes'] for p in r['plants'])}) | "
                         f"{sum(p['run_s_pro_rata'] for p in r['plants']):.0f} s "
                         f"({sum(p['run_s'] for p in r['plants']):.0f} s) | "
                         f"{'yes' if r['all_met'] else 'no'} |")
        lines.append("")
    screen_path = HERE / "screen.jsonl"
    if screen_path.is_file():
        lines += ["## Screening: seeds 0-4 (round 0: 0-9), PRL, final deterministic policy", "",
                  "| round | plant | variant | gap median | gap worst | kept-best median | kept-best worst "
                  "| ≥ 2 regions | sub-policies used |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for line in screen_path.read_text().splitlines():
            r = json.loads(line)
            cstar = max(r["costs"]) / (1 + r["gap_worst"])   # the rows keep the gaps, not C*
            best_worst = pct(max(r["best_costs"]) / cstar - 1) if r.get("best_costs") else "n/a"
            lines.append(f"| {r['round']} | {r['plant']} | {r['variant']} | {pct(r['gap_median'])} | "
                         f"{pct(r['gap_worst'])} | {pct(r['best_gap_median'])} | {best_worst} | "
                         f"{r['multi_region']}/{len(r['seeds'])} | {r['subpolicies_used'] or ''} |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("stage", choices=("screen", "confirm", "converge", "budget", "recommended", "stopping", "table"))
    p.add_argument("--seeds", default=None, help="screen, budget, recommended: first-last or a comma-separated list "
                                                 "(default: 0-4 to choose; recommended: the fresh 100-109)")
    p.add_argument("--round", choices=tuple(ROUNDS), default="K")
    p.add_argument("--plants", default=None, help="comma-separated (default: the stage's)")
    p.add_argument("--actors", default="prl,rl", help="recommended: comma-separated")
    p.add_argument("--no-population", action="store_true", help="recommended: without its population step")
    p.add_argument("--generous", action="store_true",
                   help="recommended: 4000 episodes and the population's convergence rule (GENEROUS)")
    p.add_argument("--no-refine", action="store_true")
    p.add_argument("--episodes", type=int, default=4000, help="budget: the run's episodes")
    p.add_argument("--eval-every", type=int, default=10, help="budget: 1 for the recommended set")
    p.add_argument("--population-every", type=int, default=0, help="budget: 50 for the recommended set")
    args = p.parse_args()
    from prl_jax.devices import use_host_devices
    use_host_devices()
    plants = tuple(args.plants.split(",")) if args.plants else None
    default = CONFIRM_SEEDS if args.stage == "recommended" else SCREEN_SEEDS
    try:
        seeds = tuple(default if args.seeds is None else seed_list(args.seeds))
    except ValueError as e:
        p.error(f"--seeds {e}")
    if args.stage == "recommended" and set(seeds) & set(range(45)):
        p.error(f"--seeds {args.seeds}: the recommended set's confirmation takes fresh seeds, none of 0-44 "
                f"(the seeds its options were chosen on)")
    if args.stage == "screen":
        screen(args.round, plants, seeds)
    elif args.stage == "confirm":
        confirm(plants or tuple(PLANTS), refine=not args.no_refine)
    elif args.stage == "converge":
        converge(plants or ("mr", "fo"))
    elif args.stage == "recommended":
        recommended(plants or tuple(PLANTS), seeds, tuple(args.actors.split(",")), population=not args.no_population,
                    generous=args.generous)
    elif args.stage == "budget":
        budget((plants or ("spring",))[0], episodes=args.episodes, seeds=tuple(seeds),
               eval_every=args.eval_every, population_every=args.population_every)
    table()


if __name__ == "__main__":
    main()
