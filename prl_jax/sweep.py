"""``python -m prl_jax.sweep``: multi-seed sweeps that reproduce the paper's Fig. 3.

Runs are grouped by array shapes (SPEC §3); each group is one compiled program that
trains its hyperparameter settings x seeds together, run in chunks so a progress line
can be printed between them. A finished group is written atomically to
``<out>/groups/``; rerunning the same command with the same ``--out`` skips it, and the
assembled outputs (results.json, curves.csv, summary.md, figures) are rebuilt from the
group files, so they come out the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from . import presets, results, systems
from .ddpg import HParams
from .presets import RunSpec
from .train import Config, RunResult, env_steps, run, stack_hparams

TRACED = set(HParams._fields)


@dataclasses.dataclass
class Group:
    """Shape-compatible configs (differing only in traced hyperparameters) x seeds.
    Complete once built by ``group_runs``; ``id`` and ``work`` are computed once."""

    configs: list[Config]
    seeds: list[int]

    @functools.cached_property
    def id(self) -> str:
        blob = json.dumps([[c.to_dict() for c in self.configs], self.seeds], sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    @functools.cached_property
    def work(self) -> int:
        """Environment steps of the whole group (for progress and ETA)."""
        return len(self.configs) * len(self.seeds) * env_steps(self.configs[0])

    def label(self) -> str:
        c = self.configs[0]
        temps = sorted({x.temperature for x in self.configs}) if c.algo != "rl" else []
        t = f" T={','.join(map(str, temps))}" if temps else ""
        return f"{c.plant} {c.algo.upper()} ({c.a_l},{c.a_hid},{c.batch_size}){t} x{len(self.seeds)} seeds"


def shape_key(config: Config) -> tuple:
    return tuple((k, v) for k, v in sorted(config.to_dict().items()) if k not in TRACED)


def run_key(spec: RunSpec) -> tuple:
    return (json.dumps(spec.config.to_dict(), sort_keys=True), spec.seed)


def group_runs(specs: list[RunSpec]) -> list[Group]:
    """One group per distinct (shape key, seed list), configs in first-seen order."""
    by_config: dict[Config, list[int]] = {}
    for s in specs:
        by_config.setdefault(s.config, []).append(s.seed)
    groups: dict[tuple, Group] = {}
    for config, seeds in by_config.items():
        k = (shape_key(config), tuple(seeds))
        groups.setdefault(k, Group([], list(seeds))).configs.append(config)
    return list(groups.values())


def group_record(group: Group, result: RunResult) -> dict[str, Any]:
    """JSON record of a finished group: one entry per (config, seed)."""
    num = lambda v: float(v) if np.isfinite(v) else None  # JSON has no NaN
    runs = []
    for g, config in enumerate(group.configs):
        for s, seed in enumerate(group.seeds):
            spec = RunSpec(config, seed)
            fc = num(result.final_cost[g, s])
            runs.append({
                "key": list(run_key(spec)), "group": group.id, "index_in_group": [g, s],
                "plant": config.plant, "algo": config.algo, "seed": seed,
                "setting": {"a_l": config.a_l, "a_hid": config.a_hid, "bs": config.batch_size},
                "temperature": spec.temperature, "config": config.to_dict(),
                "train_J": [num(v) for v in result.train_J[g, s]],
                "eval": {"episodes": [int(e) for e in result.eval_episodes],
                         "J": [num(-c) for c in result.eval_C[g, s]],
                         "C": [num(c) for c in result.eval_C[g, s]]},
                "final_cost": fc, "final_J": None if fc is None else -fc,
                "diverged": bool(result.diverged_at[g, s] >= 0),
                "diverged_at": int(result.diverged_at[g, s]) if result.diverged_at[g, s] >= 0 else None,
                "compile_s": result.compile_s, "run_s": result.run_s,
            })
    return {"id": group.id, "label": group.label(), "seeds": group.seeds,
            "configs": [c.to_dict() for c in group.configs], "runs": runs,
            "compile_s": result.compile_s, "run_s": result.run_s}


def _chunks(n_blocks: int, target: int = 10) -> int:
    return max(d for d in range(1, min(n_blocks, target) + 1) if n_blocks % d == 0)


def _fmt(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}"


class Progress:
    """One status line: groups done, episodes done in the current group, elapsed, ETA."""

    def __init__(self, groups: list[Group], stream=sys.stderr, enabled: bool = True):
        self.total = sum(g.work for g in groups)
        self.n_groups = len(groups)
        self.done_work, self.done_groups = 0, 0
        self.stream, self.enabled = stream, enabled
        self.t0 = time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def show(self, group: Group, episodes_done: int, episodes: int):
        if not self.enabled:
            return
        work = self.done_work + group.work * episodes_done / max(episodes, 1)
        elapsed = time.perf_counter() - self.t0
        frac = work / max(self.total, 1)
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        line = (f"[group {self.done_groups + 1}/{self.n_groups}] {group.label()}: episode "
                f"{episodes_done}/{episodes} | sweep {100 * frac:.0f}% | elapsed {_fmt(elapsed)}"
                f" | ETA {_fmt(eta) if np.isfinite(eta) else '?'}")
        self.stream.write(("\r" + line.ljust(110)) if self.tty else line + "\n")
        self.stream.flush()

    def finish_group(self, group: Group):
        self.done_work += group.work
        self.done_groups += 1
        if self.enabled and self.tty:
            self.stream.write("\n")

    def skip(self, group: Group):
        self.total -= group.work
        self.n_groups -= 1


def run_group(group: Group, progress: Progress | None = None) -> tuple[dict, RunResult]:
    base = group.configs[0]
    n_blocks = base.episodes // base.eval_every
    cb = None if progress is None else (lambda done, total: progress.show(group, done, total))
    result = run(base, seeds=group.seeds, grid=stack_hparams(group.configs),
                 chunks=_chunks(n_blocks), progress=cb)
    return group_record(group, result), result


def reference_optima(specs: list[RunSpec], out_dir: Path, log=print) -> dict[str, dict | None]:
    """The discrete optimum (``prl_jax.optimal.solve``) of every plant of the sweep at
    the sweep's dt, cached in ``<out>/reference/<plant>_dt<dt>.json``."""
    from . import optimal
    dts: dict[str, set] = {}
    for spec in specs:
        dts.setdefault(spec.config.plant, set()).add(spec.config.dt)
    out = {}
    for plant, plant_dts in dts.items():
        if len(plant_dts) > 1:
            log(f"reference optimum of {plant}: skipped, the sweep uses several dt {sorted(map(str, plant_dts))}")
            out[plant] = None
            continue
        system, params = systems.make(plant)
        dt = plant_dts.pop()
        system = system if dt is None else system.replace(dt=dt)
        path = out_dir / "reference" / f"{_safe(plant)}_dt{system.dt:g}.json"
        if path.is_file():
            out[plant] = json.loads(path.read_text())
            continue
        t0 = time.perf_counter()
        try:
            solution = optimal.solve(system, params)
        except Exception as e:  # no optimum: the sweep still runs, without gaps
            log(f"reference optimum of {plant}: failed ({type(e).__name__}: {str(e).splitlines()[0]})")
            out[plant] = None
            continue
        out[plant] = solution.to_dict()
        results.atomic_write(path, json.dumps(out[plant], indent=1, sort_keys=True))
        log(f"reference optimum of {plant} (dt = {system.dt:g}): C* = {solution.cost:.4f} "
            f"({solution.method}, {time.perf_counter() - t0:.1f} s)")
    return out


def assemble(out_dir: Path, specs: list[RunSpec], title: str, references: dict,
             figures: bool = True) -> list[dict]:
    """Rebuild results.json, curves.csv, summary.md (and the figures) from groups/."""
    groups = results.read_groups(out_dir)
    order = [run_key(s) for s in specs]
    optima = {p: (None if ref is None else ref["cost"]) for p, ref in references.items()}
    runs = results.with_gaps(results.ordered_runs(groups, order), optima)
    results.write_results(out_dir, runs)
    results.write_curves(out_dir, runs)
    results.write_summary(out_dir, runs, title)
    if figures and runs:
        from .plots import curves, trajectories
        curves.fig3(runs, out_dir / "fig3.png")
        for plant in dict.fromkeys(r["plant"] for r in runs):
            trajectories.plant_figure(out_dir, [r for r in runs if r["plant"] == plant],
                                      references.get(plant), out_dir / f"trajectories_{_safe(plant)}.png")
    return runs


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


# ---------------------------------------------------------------------------------------
# command line


def _csv(kind):
    def parse(text):
        try:
            return [kind(v) for v in text.split(",") if v != ""]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__} values, "
                                             f"got {text!r}") from None
    return parse


def _setting(text):
    vals = _csv(int)(text)
    if len(vals) != 3 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected a_l,a_hid,bs (three positive ints), got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m prl_jax.sweep",
        description="Multi-seed RL vs PRL sweeps on switched plants (the paper's Fig. 3). "
                    "With no arguments: the 'quick' preset (fo, RL vs PRL, 5 seeds, ~1 min).")
    p.add_argument("--preset", default=None, help=f"one of {', '.join(presets.PRESETS)} (default quick)")
    p.add_argument("--config", metavar="FILE", help="sweep description (.toml or .json, see experiments/)")
    p.add_argument("--plant", type=_csv(str), help="plants: registered names or package.module:attr, comma-separated")
    p.add_argument("--algo", type=_csv(str), help="algorithms, comma-separated: rl,prl")
    p.add_argument("--seeds", type=int, help="number of seeds (0..n-1)")
    p.add_argument("--episodes", type=int, help="episodes per run (all plants)")
    p.add_argument("--temperature", type=_csv(float), help="Gumbel-softmax temperatures for PRL, comma-separated")
    p.add_argument("--setting", type=_setting, action="append",
                   help="a_l,a_hid,bs (actor layers, width, batch size); repeatable")
    p.add_argument("--actor-lr", type=float, help="actor learning rate")
    p.add_argument("--critic-lr", type=float, help="critic learning rate")
    p.add_argument("--sigma", type=float, help="exploration noise std (normalised action units)")
    p.add_argument("--n-d", type=int, help="number of PRL sub-policies (default: number of regions)")
    p.add_argument("--eval-every", type=int, help="episodes between deterministic evaluations")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any other Config field, e.g. --set x0_noise=0.1 (repeatable)")
    p.add_argument("--out", help="output directory (default runs/<preset>-<timestamp>/); "
                                 "an existing one is resumed")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the reference optimum (no gap, no J* line)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    return p


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def sweep_from_args(args, parser) -> tuple[dict, str]:
    if args.preset is not None and args.preset not in presets.PRESETS:
        parser.error(f"unknown preset {args.preset!r}; choose from {', '.join(presets.PRESETS)}")
    if args.config:
        sweep = presets.load_sweep_file(args.config)
        title = Path(args.config).stem
    else:
        title = args.preset or "quick"
        sweep = json.loads(json.dumps(presets.PRESETS[title]))
    for flag, key in (("plant", "plants"), ("algo", "algos"), ("seeds", "seeds"),
                      ("temperature", "temperatures"), ("setting", "settings"), ("episodes", "episodes")):
        if getattr(args, flag) is not None:
            sweep[key] = getattr(args, flag)
    cfg = dict(sweep.get("config", {}))
    for flag, field in (("actor_lr", "actor_lr"), ("critic_lr", "critic_lr"), ("sigma", "sigma"),
                        ("n_d", "n_d"), ("eval_every", "eval_every")):
        if getattr(args, flag) is not None:
            cfg[field] = getattr(args, flag)
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set expects FIELD=VALUE, got {item!r}")
        cfg[field] = _parse_value(value)
    sweep["config"] = cfg
    return sweep, title


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        sweep, title = sweep_from_args(args, parser)
        for plant in sweep.get("plants") or []:
            systems.make(plant)
        specs = presets.expand(sweep)
    except (ValueError, TypeError) as e:
        parser.error(str(e).splitlines()[0])
    log = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    out_dir = Path(args.out) if args.out else Path("runs") / f"{title}-{datetime.now():%Y%m%d-%H%M%S}"
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_runs(specs)
    finished = results.read_groups(out_dir)
    todo = [g for g in groups if g.id not in finished]
    log(f"sweep {title!r}: {len(specs)} runs in {len(groups)} compiled groups "
        f"({len(groups) - len(todo)} already done) -> {out_dir}")
    references = ({p: None for p in sweep["plants"]} if args.no_reference
                  else reference_optima(specs, out_dir, log))
    progress = Progress(groups, enabled=not args.quiet)
    for g in groups:
        if g.id in finished:
            progress.skip(g)
    failed = []
    try:
        for g in todo:
            try:
                record, result = run_group(g, progress)
            except Exception as e:  # a broken group is reported; the others go on
                failed.append(g)
                log(f"group {g.label()} failed: {type(e).__name__}: {str(e).splitlines()[0]}")
                progress.skip(g)
                continue
            results.save_params(out_dir / "params" / f"{g.id}.npz", result.actor_params,
                                result.critic_params)
            results.atomic_write(out_dir / "groups" / f"{g.id}.json", json.dumps(record, sort_keys=True))
            progress.finish_group(g)
            n_div = sum(r["diverged"] for r in record["runs"])
            costs = [r["final_cost"] for r in record["runs"] if r["final_cost"] is not None]
            log(f"done {g.label()}: final C median {np.median(costs) if costs else float('nan'):.4f}"
                f", compile {result.compile_s:.1f} s, run {result.run_s:.1f} s"
                + (f", {n_div} seed(s) DIVERGED" if n_div else ""))
            assemble(out_dir, specs, title, references, figures=False)
    except KeyboardInterrupt:
        log(f"\ninterrupted: finished groups are kept in {out_dir}; rerun with --out {out_dir} to resume")
        assemble(out_dir, specs, title, references, figures=False)
        return 130
    runs = assemble(out_dir, specs, title, references, figures=not args.no_figures)
    log(f"wrote {len(runs)} runs: {out_dir}/results.json, curves.csv, summary.md"
        + ("" if args.no_figures else ", fig3.png, trajectories_*.png"))
    if not args.quiet:
        print((out_dir / "summary.md").read_text())
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
