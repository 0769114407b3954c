"""Trajectory figure per plant: x(t) and u(t) of the best seed of each algorithm
against the reference optimum, the active region shaded, PRL's acting sub-policy."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results import load_policy  # noqa: E402
from ..train import evaluate  # noqa: E402

REGION_COLORS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860"]


def _shade_modes(ax, times, modes, names):
    """Shade the time axis by the region of a trajectory (one colour per region)."""
    start = 0
    for k in range(1, len(modes) + 1):
        if k == len(modes) or modes[k] != modes[start]:
            ax.axvspan(times[start], times[k], color=REGION_COLORS[modes[start] % 6], alpha=0.08, lw=0)
            start = k
    for q, name in enumerate(names):
        ax.plot([], [], color=REGION_COLORS[q % 6], alpha=0.3, lw=6, label=name)


def plant_figure(out_dir: Path, runs: list[dict], reference: dict | None, path: Path) -> Path:
    best = {}
    for r in runs:
        if r["diverged"]:
            continue
        if r["algo"] not in best or r["final_cost"] < best[r["algo"]]["final_cost"]:
            best[r["algo"]] = r
    evals = {}
    for algo, r in best.items():
        trainer, actor, _ = load_policy(out_dir, r)
        evals[algo] = (r, evaluate(trainer, actor), trainer.system)
    if not evals:
        return path
    system = next(iter(evals.values()))[2]
    n_x = system.n_x
    has_prl = "prl" in evals
    rows = n_x + 1 + int(has_prl)
    fig, axes = plt.subplots(rows, 1, figsize=(8, 2.1 * rows), sharex=True, squeeze=False)
    axes = axes[:, 0]
    names = system.state_names or tuple(f"x{i + 1}" for i in range(n_x))
    ref_modes = None
    for algo, (r, ev, _) in evals.items():
        t = ev["times"]
        lab = f"{algo.upper()} ({r['setting']['a_l']},{r['setting']['a_hid']},{r['setting']['bs']})" \
              f" seed {r['seed']}: C = {ev['cost']:.4f}"
        for i in range(n_x):
            axes[i].plot(t, ev["states"][:, i], label=lab, ls="-" if algo == "prl" else "--")
        axes[n_x].step(t[:-1], ev["controls"][:, 0], where="post", label=lab,
                       ls="-" if algo == "prl" else "--")
        if algo == "prl":
            axes[n_x + 1].step(t[:-1], ev["choices"], where="post", color="C0",
                               label=f"acting sub-policy (agreement {100 * ev['agreement']:.0f} %)")
            axes[n_x + 1].step(t[:-1], ev["modes"], where="post", color="k", ls=":", label="plant region")
    if reference is not None:
        xs, us = np.asarray(reference["states"]), np.asarray(reference["controls"])
        t = np.arange(len(xs)) * system.dt
        for i in range(n_x):
            axes[i].plot(t, xs[:, i], color="k", lw=1, label=f"optimal: C* = {reference['cost']:.4f}")
        axes[n_x].step(t[:-1], us[:, 0], where="post", color="k", lw=1, label="optimal")
        ref_modes = np.asarray(reference["modes"])
    shade = ref_modes if ref_modes is not None else next(iter(evals.values()))[1]["modes"]
    t = np.arange(len(shade) + 1) * system.dt
    for ax in axes[: n_x + 1]:
        _shade_modes(ax, t, shade, system.region_names if ax is axes[0] else ())
    for i in range(n_x):
        axes[i].set_ylabel(names[i])
    axes[n_x].set_ylabel("u")
    if has_prl:
        axes[n_x + 1].set_ylabel("index")
    axes[-1].set_xlabel("t" + (" (shading: regions along the optimal trajectory)" if ref_modes is not None
                               else " (shading: regions along the first trajectory)"))
    for ax in axes:
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{system.name}: best seed of each algorithm")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
