"""The tuned Fig. 3 sweep against its floor and its target, per machine: a figure and a table.

    python benchmarks/fig3_floor.py \\
        --machine "AVX-512, 2026-12-16" benchmarks/roofline_2026-12-16.json experiments/fig3-tuned/results.json 41.3 \\
        --machine "AVX2, 2026-12-18" benchmarks/roofline_2026-12-18.json benchmarks/fig3_groups_2026-12-18.json - \\
        --figure benchmarks/fig3_floor.png

Each ``--machine LABEL ROOFLINE MEASURED WALL_MIN`` pairs ``roofline.py --json``'s floors
with the groups measured on that machine: a sweep's ``results.json`` (every run records
its group's ``compile_s`` and ``run_s``) or a ``{"groups": [{"group", "compile_s",
"run_s"}]}`` file of the groups a stopped sweep finished; WALL_MIN is the whole sweep's
wall time in minutes, or ``-`` when it did not finish. Nothing is estimated: a group
that was not measured is not drawn, and the sweep's bar is drawn only from a finished run.

Left panel: the sweep's training floor at the 2048 x 2048 peak and at its matmul shapes'
rate (the larger of the total work over both devices and its longest group), the measured
wall time, and the issue's 26-minute target. Right panel: each measured group's floor at
its shapes' rate over its run time, against the issue's 80 %.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

TARGET_MIN = 26.0    # issue 19: --preset fig3 cold
TARGET_SHARE = 0.8   # issue 19: every group at >= 80 % of its shapes' rate


def _key(label: str) -> tuple:
    """(plant, actor, setting) of a group label such as 'mr PRL (2,128,128) T=... x5 seeds'."""
    m = re.match(r"(\S+) (\S+) \((\d+),(\d+),(\d+)\)", label)
    if m is None:
        raise ValueError(f"not a Fig. 3 group label: {label!r}")
    plant, actor, *setting = m.groups()
    return plant, actor.lower(), tuple(int(s) for s in setting)


def measured_groups(path: Path) -> dict[tuple, dict]:
    """(plant, actor, setting) -> {compile_s, run_s} from a results.json or a groups file."""
    data = json.loads(path.read_text())
    if "groups" in data:
        return {_key(g["group"]): {"compile_s": g["compile_s"], "run_s": g["run_s"]} for g in data["groups"]}
    out = {}
    for r in data["runs"]:
        s = r["setting"]
        out[(r["plant"], r["actor"], (s["a_l"], s["a_hid"], s["bs"]))] = {"compile_s": r["compile_s"],
                                                                          "run_s": r["run_s"]}
    return out


def machine_rows(roofline: Path, measured: Path) -> tuple[dict, list[dict]]:
    """The sweep's floors (minutes) and one row per group of the tuned sweep."""
    fig3 = json.loads(roofline.read_text())["fig3_tuned"]
    times = measured_groups(measured)
    rows = []
    for g in fig3["groups"]:
        m = times.get(_key(g["group"]))
        rows.append({"group": g["group"].replace(" T=0.001,0.01 x5 seeds", " x10").replace(" seeds", ""),
                     "floor_shapes_s": g["floor_shapes_s"], "floor_peak_s": g["floor_peak_s"],
                     "run_s": None if m is None else m["run_s"],
                     "compile_s": None if m is None else m["compile_s"]})
    floors = {"peak_min": fig3["floor_peak_s"] / 60, "shapes_min": fig3["floor_shapes_s"] / 60}
    return floors, rows


def table(label: str, floors: dict, rows: list[dict], wall_min: float | None) -> str:
    measured = f"{wall_min:.1f} min" if wall_min else "not finished"
    lines = [f"{label}: training floor {floors['peak_min']:.1f} min at peak, {floors['shapes_min']:.1f} min at the "
             f"shapes' rates; measured {measured}; target {TARGET_MIN:g} min",
             "| group | floor at its shapes' rate | run | compile | share |", "|---|---|---|---|---|"]
    for r in rows:
        if r["run_s"] is not None:
            lines.append(f"| {r['group']} | {r['floor_shapes_s']:.0f} s | {r['run_s']:.0f} s | {r['compile_s']:.1f} s "
                         f"| {r['floor_shapes_s'] / r['run_s']:.0%} |")
    return "\n".join(lines)


def figure(machines: list, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1, 1.6]})
    colors = [plt.get_cmap("tab10")(i % 10) for i in range(len(machines))]
    for i, (_, floors, _, wall) in enumerate(machines):
        y = len(machines) - 1 - i
        ax0.barh(y + 0.25, floors["shapes_min"], 0.22, color=colors[i], alpha=0.45,
                 label="training floor at the shapes' rates" if i == 0 else None)
        ax0.barh(y, floors["peak_min"], 0.22, color=colors[i], alpha=0.25, hatch="//",
                 label="training floor at the matmul peak" if i == 0 else None)
        if wall:
            ax0.barh(y - 0.25, wall, 0.22, color=colors[i],
                     label="measured (cold unless the label says warm)" if i == 0 else None)
            ax0.text(wall, y - 0.25, f" {wall:.1f}", va="center")
        else:
            ax0.text(0.3, y - 0.25, "measured: not finished", va="center", fontsize=8)
        for v, dy in ((floors["shapes_min"], 0.25), (floors["peak_min"], 0)):
            ax0.text(v, y + dy, f" {v:.1f}", va="center", fontsize=8)
    ax0.axvline(TARGET_MIN, color="k", ls="--", lw=1)
    ax0.text(TARGET_MIN, -0.5, f" target {TARGET_MIN:g} min", fontsize=8)
    ax0.set_ylim(-0.6, len(machines) + 0.4)
    ax0.set_yticks(range(len(machines)), [m[0] for m in machines][::-1])
    ax0.set_xlabel("minutes (compile, start-up and the rest not included in a floor)")
    ax0.set_title("--preset fig3 --options tuned: the sweep", fontsize=10)
    ax0.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13))  # below: the bars fill the axes

    names = [r["group"] for r in machines[0][2]]
    width = 0.8 / len(machines)
    top = 1.0
    for i, (label, _, rows, _) in enumerate(machines):
        xs = [j + (i - (len(machines) - 1) / 2) * width for j in range(len(rows))]
        vals = [r["floor_shapes_s"] / r["run_s"] if r["run_s"] else 0.0 for r in rows]
        ax1.bar(xs, vals, width, color=colors[i], label=label)
        top = max([top, *vals])
    ax1.axhline(TARGET_SHARE, color="k", ls="--", lw=1)
    ax1.text(-0.5, TARGET_SHARE + 0.02, f"target {TARGET_SHARE:.0%}", fontsize=8)
    ax1.set_xticks(range(len(names)), names, rotation=70, ha="right", fontsize=7)
    # above 1: faster than the rate its shapes' matmuls were timed at; headroom for the legend
    ax1.set_ylim(0, top * (1.12 + 0.06 * ((len(machines) + 1) // 2)))
    ax1.set_ylabel("floor at its shapes' rate / run time")
    ax1.set_title("each group against its floor (no bar: not measured)", fontsize=10)
    ax1.legend(fontsize=8, ncol=2, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--machine", nargs=4, action="append", required=True,
                   metavar=("LABEL", "ROOFLINE_JSON", "MEASURED_JSON", "WALL_MIN"))
    p.add_argument("--figure", help="write the figure here (PNG)")
    args = p.parse_args(argv)
    machines = []
    for label, roofline, measured, wall in args.machine:
        floors, rows = machine_rows(Path(roofline), Path(measured))
        wall_min = None if wall == "-" else float(wall)
        print(table(label, floors, rows, wall_min), end="\n\n")
        machines.append((label, floors, rows, wall_min))
    if args.figure:
        figure(machines, Path(args.figure))
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
