"""Fig. 3 of the paper: mean ± 1 std over seeds of the training J per episode, one
curve per (algorithm, a_l, a_hid, bs), one panel per (plant, T), J* as a line."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..results import curve_groups  # noqa: E402


def fig3(runs: list[dict], path: Path, smooth: int = 5) -> Path:
    """Rows: temperatures (as panels (a)-(c), (d)-(f)); columns: plants."""
    groups = curve_groups(runs)
    plants = list(dict.fromkeys(k[0] for k in groups))
    temps = list(dict.fromkeys(k[1] for k in groups))
    fig, axes = plt.subplots(len(temps), len(plants), figsize=(5.2 * len(plants), 3.8 * len(temps)),
                             squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for ti, T in enumerate(temps):
        for pi, plant in enumerate(plants):
            ax = axes[ti, pi]
            keys = [k for k in groups if k[0] == plant and k[1] == T]
            for k in keys:
                J = np.array([r["train_J"] for r in groups[k] if not r["diverged"]], float)
                if len(J) == 0:
                    continue
                if smooth > 1 and J.shape[1] >= smooth:
                    kernel = np.ones(smooth) / smooth
                    J = np.array([np.convolve(j, kernel, mode="valid") for j in J])
                ep = np.arange(J.shape[1]) + (smooth if J.shape[1] >= smooth else 1)
                mean, std = J.mean(0), J.std(0)
                label = f"({k[2].upper()}, {k[3]}, {k[4]}, {k[5]})"
                line, = ax.plot(ep, mean, lw=1.2, label=label,
                                ls="-" if k[2] == "prl" else "--")
                ax.fill_between(ep, mean - std, mean + std, color=line.get_color(), alpha=0.18)
            c_star = groups[keys[0]][0].get("optimal_cost") if keys else None
            if c_star is not None:
                ax.axhline(-c_star, color="k", lw=1, ls=":", label=f"J* = {-c_star:.3f}")
                lo = -c_star - max(3.0, 1.5 * abs(c_star))
                ax.set_ylim(bottom=max(ax.get_ylim()[0], lo), top=-c_star + 0.15 * abs(c_star) + 0.1)
            i = ti * len(plants) + pi
            ax.set_title(f"({letters[i]}) {plant}" + ("" if T is None else f", T = {T}"))
            ax.set_xlabel("episode")
            ax.set_ylabel("J (training, with noise)")
            ax.legend(fontsize=7, loc="lower right")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
