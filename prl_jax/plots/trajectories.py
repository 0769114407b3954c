"""Trajectory figure per plant, drawn from the arrays a sweep stored: x(t) and u(t) of the
best seed of each actor against the reference optimum, regions shaded, and PRL's acting
sub-policy next to the plant's region on the same (region) labelling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..metrics import best_relabelling
from ..records import RunRecord
from ..results import n_choices, save_figure

REGION_COLORS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860"]


def best_runs(runs: list[RunRecord], key: str = "actor") -> dict[str, RunRecord]:
    """The non-diverged run with the lowest final cost per value of ``run[key]``."""
    best: dict[str, dict] = {}
    for r in runs:
        if r["diverged"] or r["final_cost"] is None:
            continue
        if r[key] not in best or r["final_cost"] < best[r[key]]["final_cost"]:
            best[r[key]] = r
    return best


def _shade_modes(ax, times, modes, names):
    """Shade the time axis by the region of a trajectory (one colour per region)."""
    start = 0
    for k in range(1, len(modes) + 1):
        if k == len(modes) or modes[k] != modes[start]:
            ax.axvspan(times[start], times[k], color=REGION_COLORS[modes[start] % 6], alpha=0.08, lw=0)
            start = k
    for q, name in enumerate(names):
        ax.plot([], [], color=REGION_COLORS[q % 6], alpha=0.3, lw=6, label=name)


def plant_figure(runs: list[RunRecord], reference: dict | None, path: Path, *, dt: float,
                 region_names, state_names=None) -> Path | None:
    """One figure for the runs of one plant (records with a ``trajectory``); None when
    every run diverged."""
    best = best_runs([r for r in runs if "trajectory" in r])
    if not best:
        return None
    first = next(iter(best.values()))["trajectory"]
    n_x = len(first["states"][0])
    region_names = list(region_names)
    names = state_names or tuple(f"x{i + 1}" for i in range(n_x))
    piecewise = {a: r for a, r in best.items() if len(set(r["trajectory"]["choices"])) > 1 or n_choices(r) > 1}
    rows = n_x + 1 + len(piecewise)
    fig = Figure(figsize=(8, 2.1 * rows))
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for actor, r in best.items():
        tr = r["trajectory"]
        states, controls = np.asarray(tr["states"]), np.asarray(tr["controls"])
        t = np.arange(len(states)) * dt
        s = r["setting"]
        lab = f"{actor.upper()} ({s['a_l']},{s['a_hid']},{s['bs']}) seed {r['seed']}: C = {r['final_cost']:.4f}"
        ls = "-" if n_choices(r) > 1 else "--"  # piecewise solid, single policy dashed
        for i in range(n_x):
            axes[i].plot(t, states[:, i], label=lab, ls=ls)
        axes[n_x].step(t[:-1], controls[:, 0], where="post", label=lab, ls=ls)
    for row, (actor, r) in enumerate(piecewise.items(), start=n_x + 1):
        tr = r["trajectory"]
        choices, modes = np.asarray(tr["choices"]), np.asarray(tr["modes"])
        t = np.arange(len(modes) + 1) * dt
        agreement, mapping = best_relabelling(choices, modes, int(choices.max()) + 1, len(region_names))
        shown = np.array([mapping.get(int(c), int(c)) for c in choices])
        sel = r.get("selector", {})
        text = ("agreement n/a: one region visited" if sel.get("agreement") is None
                else f"agreement {100 * agreement:.0f} %")
        ax = axes[row]
        ax.step(t[:-1], shown, where="post", color="C0", lw=2,
                label=f"{actor.upper()} acting sub-policy, as the region it is matched to ({text})")
        ax.step(t[:-1], modes, where="post", color="k", ls=":", label="plant region")
        ax.set_yticks(range(len(region_names)), region_names)
        ax.set_ylim(-0.5, len(region_names) - 0.5)
        ax.set_ylabel("region")
    ref_modes = None
    if reference is not None:
        xs, us = np.asarray(reference["states"]), np.asarray(reference["controls"])
        t = np.arange(len(xs)) * dt
        for i in range(n_x):
            axes[i].plot(t, xs[:, i], color="k", lw=1, label=f"optimal: C* = {reference['cost']:.4f}")
        axes[n_x].step(t[:-1], us[:, 0], where="post", color="k", lw=1, label="optimal")
        ref_modes = np.asarray(reference["modes"])
    shade = ref_modes if ref_modes is not None else np.asarray(first["modes"])
    t = np.arange(len(shade) + 1) * dt
    for ax in axes[: n_x + 1]:
        _shade_modes(ax, t, shade, region_names if ax is axes[0] else ())
    for i in range(n_x):
        axes[i].set_ylabel(names[i])
    axes[n_x].set_ylabel("u")
    axes[-1].set_xlabel("t" + (" (shading: regions along the optimal trajectory)" if ref_modes is not None
                               else " (shading: regions along the first trajectory)"))
    for ax in axes:
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{runs[0]['plant']}: best seed of each actor")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    return path
