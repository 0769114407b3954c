"""Model-based refinement (``prl_jax.refine``) of the policies a Fig. 3 sweep trained.

    python experiments/refine_fig3.py experiments/fig3-tuned --plants mr,spring

For each plant and actor, the runs of one setting (default (2, 64, 64); PRL at T = 0.01)
are loaded from the sweep's ``params/`` (kept locally, not committed), refined together
with ``make_refiner``'s defaults, and compared with the learned policy. Writes
``refined.json`` and ``refined.md`` into the sweep directory after every row, keeping the
rows of earlier calls. The refinement uses the plant's model and gradients: its rows are
labelled model-based.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from prl_jax.execution import evaluate
from prl_jax.records import RunRecord, load_policy
from prl_jax.refine import make_refiner


def pick(runs, plant, actor, setting, temperature):
    s = dict(zip(("a_l", "a_hid", "bs"), setting))
    return [r for r in runs if r["plant"] == plant and r["actor"] == actor and r["setting"] == s
            and r["temperature"] in (None, temperature)]  # None: an actor without one


def refine_runs(out_dir: Path, runs: list[RunRecord]) -> dict:
    loaded = [load_policy(out_dir, r) for r in runs]
    trainer = loaded[0][0]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *[actor for _, actor, _ in loaded])
    replay = [evaluate(trainer, actor)["cost"] for _, actor, _ in loaded]
    t0 = time.perf_counter()
    out = make_refiner(trainer)(stacked)
    jax.block_until_ready(out.cost)
    seconds = time.perf_counter() - t0
    c_star = runs[0]["optimal_cost"]
    before = np.array([r["final_cost"] for r in runs])
    after = np.asarray(out.cost, float)
    return {"seeds": [r["seed"] for r in runs], "optimal_cost": c_star, "learned_cost": before.tolist(),
            "replayed_cost": [float(c) for c in replay], "refined_cost": after.tolist(),
            "learned_gap": ((before - c_star) / c_star).tolist(), "refined_gap": ((after - c_star) / c_star).tolist(),
            "refined_regions": [sorted(set(np.asarray(s).tolist())) for s in out.schedules], "seconds": seconds}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir", type=Path)
    p.add_argument("--plants", default="fo,mr,spring")
    p.add_argument("--actors", default="rl,prl")
    p.add_argument("--setting", default="2,64,64")
    p.add_argument("--temperature", type=float, default=0.01)
    args = p.parse_args()
    runs = json.loads((args.sweep_dir / "results.json").read_text())["runs"]
    setting = [int(v) for v in args.setting.split(",")]
    path = args.sweep_dir / "refined.json"
    results = {}
    if path.is_file():  # rows of earlier calls (other plants or actors) are kept
        old = json.loads(path.read_text())
        if (old["setting"], old["temperature"]) == (setting, args.temperature):
            results = old["results"]
    for plant in args.plants.split(","):
        for actor in args.actors.split(","):
            chosen = pick(runs, plant, actor, setting, args.temperature)
            if not chosen:
                raise SystemExit(f"no runs of {plant} {actor} {setting} in {args.sweep_dir}")
            r = refine_runs(args.sweep_dir, chosen)
            np.testing.assert_allclose(r["replayed_cost"], r["learned_cost"], rtol=1e-4)  # the right params
            results[f"{plant} {actor}"] = r
            print(row(plant, actor, r), flush=True)
            write(args.sweep_dir, setting, args.temperature, results)  # after every row


def row(plant: str, actor: str, r: RunRecord) -> str:
    lg, rg = 100 * np.array(r["learned_gap"]), 100 * np.array(r["refined_gap"])
    return (f"| {plant} | {actor.upper()} | {len(lg)} | {np.median(lg):.1f} % / {lg.max():.1f} % | "
            f"{np.median(rg):.1f} % / {rg.max():.1f} % | {r['seconds']:.0f} s |")


def write(sweep_dir: Path, setting, temperature, results: dict):
    table = ["| plant | actor | seeds | learned gap, median / worst | refined (model-based), median / worst | "
             "refine time |", "|---|---|---|---|---|---|",
             *[row(*name.split(), r) for name, r in results.items()]]
    (sweep_dir / "refined.json").write_text(json.dumps({"setting": setting, "temperature": temperature,
                                                        "results": results}, indent=1))
    (sweep_dir / "refined.md").write_text(
        f"# Model-based refinement of `{sweep_dir.name}`, setting ({', '.join(map(str, setting))}), PRL at "
        f"T = {temperature:g}\n\n`python experiments/refine_fig3.py {sweep_dir} --plants P --actors A` "
        f"(`prl_jax.refine.make_refiner` defaults; the seeds of a row refined together in one call; "
        f"time on this project's 2-core CPU). Gaps against the plant's discrete optimum.\n\n"
        + "\n".join(table) + "\n")


if __name__ == "__main__":
    main()
