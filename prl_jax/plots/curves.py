"""Fig. 3 of the paper: the training J per episode, one curve per (actor, a_l, a_hid, bs),
one panel per (plant, T), J* as a dotted line.

The paper plots mean +- 1 std over 5 seeds; one seed that ends far off then fills the
whole panel. Here the line is the *median* over seeds and the band the interquartile
range (both say so in the caption), the y-limits come from the data (the bands and J*,
not a multiple of J*), and diverged seeds are left out and counted in the legend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..records import RunRecord
from ..results import curve_groups, n_choices, save_figure


def _smooth(J: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    if width > 1 and J.shape[1] >= width:
        kernel = np.ones(width) / width
        J = np.array([np.convolve(j, kernel, mode="valid") for j in J])
        return J, np.arange(J.shape[1]) + width
    return J, np.arange(1, J.shape[1] + 1)


def fig3(runs: list[RunRecord], path: Path, smooth: int = 5) -> Path:
    """Rows: temperatures (as panels (a)-(c), (d)-(f)); columns: plants."""
    groups = curve_groups(runs)
    plants = list(dict.fromkeys(k[0] for k in groups))
    temps = list(dict.fromkeys(k[1] for k in groups))
    fig = Figure(figsize=(5.2 * len(plants), 3.9 * len(temps) + 0.5))
    axes = fig.subplots(len(temps), len(plants), squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for ti, T in enumerate(temps):
        for pi, plant in enumerate(plants):
            ax = axes[ti, pi]
            keys = [k for k in groups if k[0] == plant and k[1] == T]
            lows, highs = [], []
            for k in keys:
                rs = groups[k]
                J = np.array([r["train_J"] for r in rs if not r["diverged"]], float)
                n_div = len(rs) - len(J)
                label = (f"({k[2].upper()}, {k[3]}, {k[4]}, {k[5]})" + "".join(f", {a}={v}" for a, v in k[6])
                         + (f", {n_div} diverged" if n_div else ""))
                if len(J) == 0:
                    ax.plot([], [], label=label + " (all diverged)")
                    continue
                J, ep = _smooth(J, smooth)
                q25, med, q75 = np.percentile(J, [25, 50, 75], axis=0)
                line, = ax.plot(ep, med, lw=1.2, label=label, ls="-" if n_choices(rs[0]) > 1 else "--")
                ax.fill_between(ep, q25, q75, color=line.get_color(), alpha=0.18)
                tail = slice(len(ep) // 5, None)  # the first fifth (the initial policy) may be far off
                lows.append(np.min(q25[tail]))
                highs.append(np.max(q75[tail]))
            c_star = groups[keys[0]][0].get("optimal_cost") if keys else None
            if c_star is not None:
                ax.axhline(-c_star, color="k", lw=1, ls=":", label=f"J* = {-c_star:.3f}")
                highs.append(-c_star)
                lows.append(-c_star)
            if lows:
                lo, hi = min(lows), max(highs)
                pad = 0.08 * (hi - lo) or 0.1 * abs(hi) or 1.0
                ax.set_ylim(lo - pad, hi + pad)
            i = ti * len(plants) + pi
            ax.set_title(f"({letters[i]}) {plant}" + ("" if T is None else f", T = {T:g}"))
            ax.set_xlabel("episode")
            ax.set_ylabel("J (training, with noise)")
            ax.legend(fontsize=7, loc="lower right")
            ax.grid(alpha=0.3)
    fig.suptitle(f"median over seeds (line) and interquartile range (band) of the training J, "
                 f"{smooth}-episode moving average; diverged seeds left out", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    return path
