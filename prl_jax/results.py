"""Sweep result files: per-group records, params, and the assembled outputs (I/O only).

Layout of a sweep directory:
  groups/<id>.json      one finished group (its runs, with the final trajectories), atomic
  params/<id>.npz       its trained actor/critic parameters, stacked [grid, seed]
  reference/<plant>_dt<dt>.json  the cached reference optimum (prl_jax.optimal)
  results.json, curves.csv, summary.md, fig3.png, trajectories_<plant>.png
Everything is assembled from groups/ alone, so a resumed sweep writes identical files.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import uuid
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import flax.traverse_util as tu
import numpy as np

from .errors import said

if TYPE_CHECKING:  # records.load_policy reads params files through this module
    from .records import RunRecord

TRAJECTORY_KEYS = ("states", "controls", "modes", "choices")


def num(v) -> float | None:
    """A JSON number with float32's 7 significant digits, or None for a non-finite value
    (strict JSON has no NaN)."""
    v = float(v)
    return float(f"{v:.7g}") if math.isfinite(v) else None


def atomic_write(path: Path, data: bytes | str, durable: bool = True) -> None:
    """Write via a temporary file and ``os.replace``: a kill leaves the old file or the new,
    and a failed write (a full disk) leaves the old file and no temporary one. The
    temporary file is this call's own (a random name: processes on other hosts sharing the
    directory may have the same pid and thread id): two sweeps on one ``--out`` assembling
    results.json at the same instant each replace it whole (a shared name let one replace
    the other's temporary file from under it). ``durable``: the data reaches
    the disk (fsync) before the file is replaced, so a power cut leaves one of the two as
    well; off for what any rerun or ``--assemble`` rebuilds from groups/ (results.json,
    curves.csv, summary.md, the figures: about 25 ms a file saved, twice per group)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            if durable:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def create_exclusive(path: Path, data: str) -> bool:
    """Create ``path`` holding ``data``, whole or not at all, only if no file of that name
    exists: written aside (a hidden, random name), then hard-linked into place (``link``
    fails if the name exists, so of two creators exactly one succeeds, and no reader sees
    half a file). False if it existed; the temporary file is gone either way (a full
    disk too)."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        tmp.write_text(data)
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    finally:
        tmp.unlink(missing_ok=True)


def save_figure(fig, path: Path, dpi: int = 110) -> None:
    """A matplotlib figure written as PNG through ``atomic_write`` (never a torn image;
    not fsynced: a figure is redrawn from the records by any rerun)."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    atomic_write(Path(path), buf.getvalue(), durable=False)


def disk_full(error: BaseException) -> bool:
    """``error`` says the disk (or the user's quota) is full."""
    return isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT)


def save_params(path: Path, actor_params, critic_params, best_actor_params=None) -> None:
    """A group's final actor and critic and, where given, its kept-best actor (the actor of
    each run's lowest deterministic evaluation, ``RunResult.best_actor_params``), as one
    npz written atomically."""
    nets = {"actor": actor_params, "critic": critic_params}
    if best_actor_params is not None:
        nets["best_actor"] = best_actor_params
    flat = {f"{net}/" + "/".join(k): np.asarray(v)
            for net, tree in nets.items() for k, v in tu.flatten_dict(tree).items()}
    buf = io.BytesIO()
    np.savez(buf, **flat)
    atomic_write(path, buf.getvalue())


def load_params(path: Path, kept_best: bool = False) -> tuple[dict, dict]:
    """(actor_params, critic_params) with their stacked leading axes; with ``kept_best``
    the actor is the kept-best one (files written before it was saved have none: an error
    says so)."""
    nets = {"actor": {}, "critic": {}, "best_actor": {}}
    not_ours = lambda why: ValueError(f"{path} is not a params file that a sweep wrote ({why}): rerun its group, "
                                      f"or delete the file")
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path} is missing (params/ not kept, or another sweep's group)")
    if not zipfile.is_zipfile(path):
        raise not_ours("not an .npz archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            for name in z.files:
                net, _, rest = name.partition("/")
                nets[net][tuple(rest.split("/"))] = z[name]
    except KeyError as e:
        raise not_ours(f"an array {e} that is not actor/, critic/ or best_actor/") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise not_ours(said(e)) from None
    if not nets["actor"]:
        raise not_ours("no actor/ arrays")
    if kept_best and not nets["best_actor"]:
        raise ValueError(f"{path} holds no kept-best actor (written by a prl_jax that saved only the "
                         f"final one); load it with kept_best=False")
    actor = nets["best_actor"] if kept_best else nets["actor"]
    return tu.unflatten_dict(actor), tu.unflatten_dict(nets["critic"])


def _group_problem(record) -> str | None:
    """Why a parsed group file is not a group record (None if it is one)."""
    if not isinstance(record, dict) or not isinstance(record.get("runs"), list) or not record["runs"]:
        return "holds no runs"
    if not all(isinstance(r, dict) and isinstance(r.get("key"), list) for r in record["runs"]):
        return "has runs without keys"
    return None


def read_group(out_dir: Path, group_id: str) -> dict | None:
    """One finished group's record, or None (missing, unreadable or ill-formed)."""
    try:
        record = json.loads((out_dir / "groups" / f"{group_id}.json").read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        return None
    return record if _group_problem(record) is None else None


def read_groups(out_dir: Path, log=None) -> dict[str, dict]:
    """The finished groups of a sweep directory. A file that cannot be read or is not a
    group record (torn, not UTF-8, ``{}``, ``[]``) is skipped, with one line through
    ``log``, so its group is trained again and the file rewritten."""
    groups = {}
    for path in sorted((out_dir / "groups").glob("*.json")):
        try:
            record = json.loads(path.read_text())
            problem = _group_problem(record)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            problem = "is not readable JSON"
        except OSError as e:  # a directory of that name, no permission: as read_group, not a crash
            problem = f"cannot be read ({e.strerror or type(e).__name__})"
        if problem is None:
            groups[path.stem] = record
        elif log is not None:
            log(f"group file {path.name} {problem}: its group is trained again")
    return groups


def ordered_runs(groups: dict[str, dict], order: list[tuple]) -> list[RunRecord]:
    """All runs of the finished groups, in sweep order (``order``: run keys)."""
    by_key = {tuple(r["key"]): r for g in groups.values() for r in g["runs"]}
    return [by_key[k] for k in order if k in by_key]


def with_gaps(runs: list[RunRecord], optima: dict[str, float | None]) -> list[RunRecord]:
    """Each run with ``optimal_cost`` C*, ``gap`` (final policy) and ``best_gap``
    (the best-evaluated policy), (C - C*)/|C*| (above 0 when C is worse, whatever C*'s
    sign); None without C*, where C* = 0 (no relative gap) or for a diverged run."""
    out = []
    for r in runs:
        c_star = optima.get(r["plant"])
        gap = lambda c: (None if c_star is None or c_star == 0 or c is None or r["diverged"]
                         else num((c - c_star) / abs(c_star)))
        extra = {}
        if "refined" in r:
            extra["refined"] = {**r["refined"], "gap": gap(r["refined"]["cost"])}
        out.append({**r, "gap": gap(r["final_cost"]), "best_gap": gap(r.get("best_cost")),
                    "optimal_cost": c_star, **extra})
    return out


def write_results(out_dir: Path, runs: list[RunRecord]) -> None:
    public = [{k: v for k, v in r.items() if k not in ("key", "trajectory")} for r in runs]
    atomic_write(out_dir / "results.json", json.dumps({"runs": public}, indent=1, sort_keys=True), durable=False)


def write_curves(out_dir: Path, runs: list[RunRecord]) -> None:
    """Long format, one row per run x episode (``pandas.read_csv`` reads it directly):
    the training J of every episode (episode 0, the evaluation before training, has none)
    and, on evaluation episodes, every evaluation metric
    (deterministic C and J, the critic's V(x0, 0), the rule's losses over the block)."""
    eval_keys = sorted({k for r in runs for k in r["eval"] if k != "episodes"})
    columns = ["run", "plant", "actor", "rule", "options", "a_l", "a_hid", "bs", "temperature"]
    # the grid's own axes, as declared, each a column (rule has one already)
    axes = [a for a in dict.fromkeys(k for r in runs for k in grid_axes(r)) if a not in columns]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns + axes + ["seed", "episode", "train_J"] + [f"eval_{k}" for k in eval_keys])
    cell = lambda v: "" if v is None else repr(v)  # empty: not evaluated, or non-finite
    for i, r in enumerate(runs):
        at = {ep: j for j, ep in enumerate(r["eval"]["episodes"])}
        s = r["setting"]
        mine = grid_axes(r)
        head = ([i, r["plant"], r["actor"], r["rule"], r["options"], s["a_l"], s["a_hid"], s["bs"],
                 cell(r["temperature"])] + [axis_cell(mine[a]) if a in mine else "" for a in axes] + [r["seed"]])
        # episode 0: the evaluation before training (no training J)
        for ep, j in ([(0, None)] if 0 in at else []) + list(enumerate(r["train_J"], start=1)):
            k = at.get(ep)
            w.writerow(head + [ep, cell(j)] + [cell(None if k is None else r["eval"][name][k])
                                               for name in eval_keys])
    atomic_write(out_dir / "curves.csv", buf.getvalue(), durable=False)


def n_choices(record: RunRecord) -> int:
    """The sub-policies a run's actor picks among, from its record (records written before
    they carried ``n_choices`` know only the actor's name: PRL's is at least 2)."""
    n = record.get("n_choices")
    return int(n) if n is not None else (2 if record.get("actor") == "prl" else 1)


def grid_axes(record: RunRecord) -> dict:
    """A run's values of the grid's own axes (``n_step``, ``rule``, ...: every declared axis
    but plant, actor, setting and temperature); {} for a record of a sweep with none."""
    from .presets import BUILTIN_AXES
    axes = record.get("axes") or {}
    order = [k for k in record.get("axis_names") or [] if k in axes] + sorted(axes)
    return {k: axes[k] for k in dict.fromkeys(order) if k not in BUILTIN_AXES}


def axis_cell(value) -> str:
    """An axis value in a table or CSV cell: a table of fields as compact JSON."""
    return json.dumps(value, sort_keys=True, separators=(",", ":")) if isinstance(value, dict) else str(value)


def curve_groups(runs: list[RunRecord]) -> dict[tuple, list[RunRecord]]:
    """Runs grouped by (plant, temperature panel, actor, a_l, a_hid, bs, the grid's own
    axes as ((name, cell), ...)); a T-independent actor (temperature None) joins every T
    panel of its plant."""
    out: dict[tuple, list[RunRecord]] = {}
    for plant in dict.fromkeys(r["plant"] for r in runs):
        mine = [r for r in runs if r["plant"] == plant]
        temps = sorted({r["temperature"] for r in mine if r["temperature"] is not None}, reverse=True)
        for r in mine:
            s = r["setting"]
            extra = tuple((k, axis_cell(v)) for k, v in grid_axes(r).items())
            for T in ([r["temperature"]] if r["temperature"] is not None else temps or [None]):
                out.setdefault((plant, T, r["actor"], s["a_l"], s["a_hid"], s["bs"], extra), []).append(r)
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


def _median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def summary_rows(runs: list[RunRecord]) -> list[dict]:
    """Statistics over the seeds of each curve group; diverged seeds are counted, not averaged."""
    rows = []
    for (plant, T, actor, a_l, a_hid, bs, extra), all_rs in curve_groups(runs).items():
        rs = [r for r in all_rs if not r["diverged"]]
        final_J = np.array([r["final_J"] for r in rs], float)
        curve = np.mean([r["train_J"] for r in rs], axis=0) if rs else None
        gaps = [r["gap"] for r in rs if r["gap"] is not None]
        rows.append({
            "plant": plant, "temperature": T, "actor": actor, "setting": (a_l, a_hid, bs), "axes": dict(extra),
            "seeds": len(all_rs), "n_ok": len(rs),
            "final_J_mean": float(np.mean(final_J)) if rs else None,
            "final_J_std": float(np.std(final_J)) if rs else None,
            "episodes_to_5pct": episodes_to_within(curve) if rs else None,
            "J_star": None if all_rs[0]["optimal_cost"] is None else -all_rs[0]["optimal_cost"],
            "gap_median": _median(gaps), "gap_worst": max(gaps) if gaps else None,
            "best_gap_median": _median([r["best_gap"] for r in rs]),
            "best_gap_worst": max([r["best_gap"] for r in rs if r["best_gap"] is not None], default=None),
            "multi_region": sum(len(r["selector"]["regions_visited"]) >= 2 for r in rs),
            "critic_bias": _median([r["critic_bias"] for r in rs]),
            "agreement": _median([r["selector"]["agreement"] for r in rs]),
            "diverged": int(sum(r["diverged"] for r in all_rs)),
            "refined_gap_median": _median([r["refined"]["gap"] for r in rs if "refined" in r]),
            "refined_gap_worst": max([r["refined"]["gap"] for r in rs if "refined" in r
                                      and r["refined"]["gap"] is not None], default=None),
            "refined_multi_region": sum(len(r["refined"]["regions_visited"]) >= 2
                                        for r in rs if "refined" in r),
            "refined": sum("refined" in r for r in rs),
            "refine_s": max([r["refined"].get("seconds") or 0.0 for r in rs if "refined" in r], default=None),
            # the metrics' own summary keys: median over the seeds of the final evaluation
            "metrics": {k: _median([r["eval"][k][-1] for r in rs if r["eval"].get(k)])
                        for k in dict.fromkeys(k for r in all_rs for k in r.get("summary_metrics") or [])},
        })
    return rows


def _seconds(s) -> str:
    return "n/a" if s is None else f"{s:.1f} s"


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f} %"


def write_summary(out_dir: Path, runs: list[RunRecord], title: str) -> None:
    options = sorted({r["options"] for r in runs})
    lines = [f"# Sweep `{title}` (option set: {', '.join(options) or 'n/a'})", "",
             "J = -C (higher is better). *final J*: the deterministic (noise-free) policy after the "
             "last episode, mean ± std over seeds. *gap*: (C - C*)/|C*| of the final policy against "
             "the discrete optimum (`prl_jax.optimal`), median and worst seed; *kept-best*: the gap of "
             "each seed's policy with the best deterministic evaluation during training (model-free: "
             "a rollout from x0, as the final one), median and worst seed. *≥ 2 regions*: "
             "seeds whose final trajectory visits at least two regions. *critic bias*: the critic's "
             "V(x0, 0) minus the policy's actual C at the end (median; < 0 is optimistic). "
             "*agreement*: how often PRL's acting sub-policy matches the plant's region (best "
             "relabelling), median over the seeds that visit ≥ 2 regions. *episodes to 5 %*: first "
             "episode from which the 10-episode moving average of the seed-mean training J stays "
             "within 5 % of its final value. Diverged seeds are counted and left out of the rest.", ""]
    rows = summary_rows(runs)
    axes = list(dict.fromkeys(k for r in rows for k in r["axes"]))  # the grid's own axes, as declared
    ax_head, ax_rule = "".join(f" {a} |" for a in axes), "---|" * len(axes)
    ax_cells = lambda r: "".join(f" {r['axes'].get(a, 'n/a')} |" for a in axes)
    shown = list(dict.fromkeys(k for r in rows for k in r["metrics"]))  # the metrics' summary keys
    m_head, m_rule = "".join(f" {k} |" for k in shown), "---|" * len(shown)
    m_cells = lambda r: "".join(" n/a |" if r["metrics"].get(k) is None else f" {r['metrics'][k]:.4g} |"
                                for k in shown)
    if shown:
        lines[-2] += (" Columns after *diverged*: the evaluation metrics' own summary keys "
                      "(`prl_jax.evaluation`), median over the seeds of the final evaluation.")
    for plant in dict.fromkeys(r["plant"] for r in rows):
        for T in dict.fromkeys(r["temperature"] for r in rows if r["plant"] == plant):
            sel = [r for r in rows if r["plant"] == plant and r["temperature"] == T]
            j_star = sel[0]["J_star"]
            head = f"## {plant}" + ("" if T is None else f", T = {T:g}")
            lines += [head + ("" if j_star is None else f" (J* = {j_star:.4f})"), "",
                      f"| actor | (a_l, a_hid, bs) |{ax_head} seeds | final J | gap median | gap worst | "
                      f"kept-best median | kept-best worst | ≥ 2 regions | critic bias | agreement | "
                      f"episodes to 5 % | diverged |{m_head}",
                      f"|---|---|{ax_rule}---|---|---|---|---|---|---|---|---|---|---|{m_rule}"]
            for r in sel:
                final = ("n/a" if r["final_J_mean"] is None
                         else f"{r['final_J_mean']:.4f} ± {r['final_J_std']:.4f}")
                bias = "n/a" if r["critic_bias"] is None else f"{r['critic_bias']:+.3f}"
                lines.append(
                    f"| {r['actor'].upper()} | {r['setting']} |{ax_cells(r)} {r['seeds']} | {final} | "
                    f"{_pct(r['gap_median'])} | {_pct(r['gap_worst'])} | {_pct(r['best_gap_median'])} | "
                    f"{_pct(r['best_gap_worst'])} | {r['multi_region']}/{r['n_ok']} | {bias} | {_pct(r['agreement'])} | "
                    f"{r['episodes_to_5pct'] or 'n/a'} | {r['diverged']} |{m_cells(r)}")
            lines.append("")
            if any(r["refined"] for r in sel):
                lines += ["**Model-based** refinement of the final policies beside them (`prl_jax.refine`: a schedule "
                          "search in the open loop, the policy fitted to it and descended through the plant; never "
                          "worse than its input) -- the refined columns are not a model-free result:", "",
                          f"| actor | (a_l, a_hid, bs) |{ax_head} model-free gap median | model-free gap worst | "
                          f"refined gap median | refined gap worst | ≥ 2 regions | refine time |",
                          f"|---|---|{ax_rule}---|---|---|---|---|---|"]
                lines += [f"| {r['actor'].upper()} + refine | {r['setting']} |{ax_cells(r)} {_pct(r['gap_median'])} | "
                          f"{_pct(r['gap_worst'])} | {_pct(r['refined_gap_median'])} | "
                          f"{_pct(r['refined_gap_worst'])} | {r['refined_multi_region']}/{r['refined']} | "
                          f"{_seconds(r['refine_s'])} |"
                          for r in sel if r["refined"]]
                lines.append("")
    atomic_write(out_dir / "summary.md", "\n".join(lines), durable=False)
