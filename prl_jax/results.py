"""Sweep result files: per-group records, params, and the assembled outputs.

Layout of a sweep directory:
  groups/<id>.json      one finished group (its runs), written atomically
  params/<id>.npz       its trained actor/critic parameters, stacked [grid, seed]
  reference/<plant>_dt<dt>.json  the cached reference optimum (prl_jax.optimal)
  results.json, curves.csv, summary.md, fig3.png, trajectories_<plant>.png
Everything but the figures is assembled from groups/ alone, so a resumed sweep writes
byte-identical files.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import flax.traverse_util as tu
import jax
import numpy as np

from .train import Config, Trainer, make_trainer


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write via a temporary file and ``os.replace``: a kill leaves the old file or the new."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_params(path: Path, actor_params, critic_params) -> None:
    flat = {"actor/" + "/".join(k): np.asarray(v) for k, v in tu.flatten_dict(actor_params).items()}
    flat.update({"critic/" + "/".join(k): np.asarray(v)
                 for k, v in tu.flatten_dict(critic_params).items()})
    buf = io.BytesIO()
    np.savez(buf, **flat)
    atomic_write(path, buf.getvalue())


def load_params(path: Path) -> tuple[dict, dict]:
    """(actor_params, critic_params) with their stacked leading axes."""
    with np.load(path) as z:
        nets = {"actor": {}, "critic": {}}
        for name in z.files:
            net, _, rest = name.partition("/")
            nets[net][tuple(rest.split("/"))] = z[name]
    return tu.unflatten_dict(nets["actor"]), tu.unflatten_dict(nets["critic"])


def load_policy(out_dir: str | Path, run: dict) -> tuple[Trainer, Any, Any]:
    """Rebuild the trainer of a run from ``results.json`` and load its trained
    (actor_params, critic_params): ``prl_jax.train.evaluate(trainer, actor)`` then
    replays the policy."""
    out_dir = Path(out_dir)
    actor, critic = load_params(out_dir / "params" / f"{run['group']}.npz")
    g, s = run["index_in_group"]
    pick = lambda tree: jax.tree.map(lambda a: a[g, s], tree)
    trainer = make_trainer(Config(**run["config"]))
    return trainer, pick(actor), pick(critic)


def read_groups(out_dir: Path) -> dict[str, dict]:
    groups = {}
    for path in sorted((out_dir / "groups").glob("*.json")):
        try:
            groups[path.stem] = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue  # a torn file cannot happen with atomic_write; ignore foreign ones
    return groups


def ordered_runs(groups: dict[str, dict], order: list[tuple]) -> list[dict]:
    """All runs of the finished groups, in sweep order (``order``: run keys)."""
    by_key = {tuple(r["key"]): r for g in groups.values() for r in g["runs"]}
    return [by_key[k] for k in order if k in by_key]


def with_gaps(runs: list[dict], optima: dict[str, float | None]) -> list[dict]:
    out = []
    for r in runs:
        c_star = optima.get(r["plant"])
        gap = None if c_star is None or r["diverged"] else (r["final_cost"] - c_star) / c_star
        out.append({**r, "gap": gap, "optimal_cost": c_star})
    return out


def write_results(out_dir: Path, runs: list[dict]) -> None:
    public = [{k: v for k, v in r.items() if k != "key"} for r in runs]
    atomic_write(out_dir / "results.json", json.dumps({"runs": public}, indent=1, sort_keys=True))


def write_curves(out_dir: Path, runs: list[dict]) -> None:
    """Long format, one row per run x episode (pandas.read_csv reads it directly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "plant", "algo", "a_l", "a_hid", "bs", "temperature", "seed",
                "episode", "train_J", "eval_J"])
    for i, r in enumerate(runs):
        eval_at = dict(zip(r["eval"]["episodes"], r["eval"]["J"]))
        s = r["setting"]
        cell = lambda v: "" if v is None else repr(v)  # empty: non-finite (a diverged run)
        for ep, j in enumerate(r["train_J"], start=1):
            w.writerow([i, r["plant"], r["algo"], s["a_l"], s["a_hid"], s["bs"],
                        cell(r["temperature"]), r["seed"], ep, cell(j), cell(eval_at.get(ep))])
    atomic_write(out_dir / "curves.csv", buf.getvalue())


def curve_groups(runs: list[dict]) -> dict[tuple, list[dict]]:
    """Runs grouped by (plant, temperature panel, algo, setting); RL joins every T panel."""
    temps = sorted({r["temperature"] for r in runs if r["temperature"] is not None}, reverse=True)
    temps = temps or [None]
    out: dict[tuple, list[dict]] = {}
    for r in runs:
        s = r["setting"]
        for T in ([r["temperature"]] if r["temperature"] is not None else temps):
            out.setdefault((r["plant"], T, r["algo"], s["a_l"], s["a_hid"], s["bs"]), []).append(r)
    return out


def episodes_to_within(curve: np.ndarray, frac: float = 0.05, window: int = 10) -> int:
    """First episode at which the ``window``-episode moving average of the mean training
    curve comes within ``frac`` of its final value (the last window's average)."""
    w = min(window, len(curve))
    smooth = np.convolve(curve, np.ones(w) / w, mode="valid")
    final = smooth[-1]
    inside = np.abs(smooth - final) <= frac * abs(final)
    # the first index from which the curve stays inside
    outside = np.nonzero(~inside)[0]
    first = 0 if len(outside) == 0 else int(outside[-1]) + 1
    return first + w  # episode number (1-based) at the end of that window


def summary_rows(runs: list[dict]) -> list[dict]:
    """Statistics over the seeds of each curve group; diverged seeds are counted, not averaged."""
    rows = []
    for (plant, T, algo, a_l, a_hid, bs), all_rs in curve_groups(runs).items():
        rs = [r for r in all_rs if not r["diverged"]]
        final_J = np.array([r["final_J"] for r in rs], float)
        curve = np.mean([r["train_J"] for r in rs], axis=0) if rs else None
        gaps = [r["gap"] for r in rs if r["gap"] is not None]
        rows.append({
            "plant": plant, "temperature": T, "algo": algo, "setting": (a_l, a_hid, bs),
            "seeds": len(all_rs), "final_J_mean": float(np.mean(final_J)) if rs else float("nan"),
            "final_J_std": float(np.std(final_J)) if rs else float("nan"),
            "episodes_to_5pct": episodes_to_within(curve) if rs else None,
            "J_star": None if rs[0]["optimal_cost"] is None else -rs[0]["optimal_cost"],
            "gap_mean": float(np.mean(gaps)) if gaps else None,
            "gap_median": float(np.median(gaps)) if gaps else None,
            "diverged": int(sum(r["diverged"] for r in all_rs)),
        })
    return rows


def write_summary(out_dir: Path, runs: list[dict], title: str) -> None:
    lines = [f"# Sweep `{title}`", "",
             "J = -C (higher is better). *final J*: deterministic (noise-free) policy after the "
             "last episode, mean ± std over seeds. *episodes to 5 %*: first episode at which "
             "the 10-episode moving average of the seed-mean training J stays within 5 % of its "
             "final value. *gap*: (C - C*)/C* of the final policy against the discrete optimum "
             "(`prl_jax.optimal`), mean (median) over seeds. Diverged seeds are counted in "
             "their column and left out of the other statistics.", ""]
    rows = summary_rows(runs)
    for plant in dict.fromkeys(r["plant"] for r in rows):
        for T in dict.fromkeys(r["temperature"] for r in rows if r["plant"] == plant):
            sel = [r for r in rows if r["plant"] == plant and r["temperature"] == T]
            j_star = sel[0]["J_star"]
            lines += [f"## {plant}, T = {T}" + ("" if j_star is None else f" (J* = {j_star:.4f})"), "",
                      "| algo | (a_l, a_hid, bs) | seeds | final J | episodes to 5 % | gap to J* | diverged |",
                      "|---|---|---|---|---|---|---|"]
            for r in sel:
                gap = "n/a" if r["gap_mean"] is None else \
                    f"{100 * r['gap_mean']:.1f} % ({100 * r['gap_median']:.1f} %)"
                final = ("n/a" if r["episodes_to_5pct"] is None
                         else f"{r['final_J_mean']:.4f} ± {r['final_J_std']:.4f}")
                lines.append(f"| {r['algo'].upper()} | {r['setting']} | {r['seeds']} | {final} | "
                             f"{r['episodes_to_5pct'] or 'n/a'} | {gap} | {r['diverged']} |")
            lines.append("")
    atomic_write(out_dir / "summary.md", "\n".join(lines))
