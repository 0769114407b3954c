"""The sweep's command line: flags derived from ``Config``'s declaration, checks of every
input before any work, the run loop with resume, and exit codes (0 done, 1 a group
failed, 2 bad input, 130 interrupted)."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import numpy as np

from .. import evaluation, population, presets, results, systems, trackers
from .. import options as option_sets
from ..attributes import load_attribute
from ..config import CONVERGENCE_FIELDS, Config
from ..devices import fmt_bytes as _gb
from ..devices import memory_available
from ..errors import first_line, said
from ..networks import Critic, make_actor
from ..program_cache import user_code
from ..rules import RuleContext, make_rule
from . import claims, launchers, runner


def _csv(kind):
    def parse(text):
        items = [v.strip() for v in text.split(",")]
        if "" in items:  # 'fo,' or '0.1,,0.2': a slip, not one value fewer
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__} values, got {text!r} "
                                             f"(an empty item)")
        try:
            values = [kind(v) for v in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__} values, "
                                             f"got {text!r}") from None
        if kind is float and not all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
        return values
    return parse


def _setting(text):
    vals = _csv(int)(text)
    if len(vals) != 3 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected a_l,a_hid,bs (three positive ints), got {text!r}")
    return vals


def _typed(field):
    """An argparse type for a declared Config field: a comma-separated list of values (one
    value sets the field, several make it an axis of the sweep's grid), each strict per
    type, 'none' if nullable. A ``comma_list`` field takes its one value whole."""
    meta = field.metadata
    kind, nullable = meta["type"], meta["nullable"]

    def parse(text):
        if meta.get("comma_list"):
            return [one(text)]
        return [one(v) for v in text.split(",")]

    def one(text):
        if nullable and text.lower() in ("none", "null"):
            return None
        if kind is bool:
            if text.lower() in ("true", "1", "yes"):
                return True
            if text.lower() in ("false", "0", "no"):
                return False
            raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'},"
                                             f" got {text!r}") from None
        if kind is float and not np.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        return value
    parse.__name__ = kind.__name__
    return parse


class _InOrder(argparse.Action):
    """Store the value and note the field's place among the Config flags given: the grid's
    axes come in the order they were typed."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        order = getattr(namespace, "field_order", None) or []
        namespace.field_order = [d for d in order if d != self.dest] + [self.dest]


#: Config fields with a flag of their own: every declared field but the sweep's axes
FIELD_FLAGS = [f for f in Config.fields_of() if f.name not in presets.AXIS_FIELDS]


class _Parser(argparse.ArgumentParser):
    """Errors as one line (the usage is long; ``--help`` shows it), exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m prl_jax.sweep",
        description="Multi-seed RL vs PRL sweeps on switched plants (the paper's Fig. 3). "
                    "With no arguments: the 'quick' preset (fo, RL vs PRL, 5 seeds, ~1 min).")
    p.add_argument("--preset", default=None, help=f"one of {', '.join(presets.PRESETS)} (default quick)")
    p.add_argument("--config", metavar="FILE", help="sweep description (.toml or .json, see experiments/)")
    p.add_argument("--options", default=None,
                   help=f"option set: {', '.join(option_sets.OPTION_SETS)} (default paper, the "
                        f"paper's method; see prl_jax/options.py)")
    p.add_argument("--track", choices=trackers.TRACKERS, default=None,
                   help="a live view: each group's chunk metrics to --out/tensorboard (TensorBoard event "
                        "files) or --out/wandb (an offline Weights & Biases run; the trackers extra)")
    p.add_argument("--config-class", metavar="MODULE:ATTR", default=None,
                   help="a Config subclass with fields of its own (set them with --set FIELD=VALUE)")
    p.add_argument("--plant", type=_csv(str), help="plants: registered names or package.module:attr, comma-separated")
    p.add_argument("--actor", "--algo", dest="actor", type=_csv(str),
                   help="actors, comma-separated: rl, prl, a registered name or package.module:attr")
    p.add_argument("--seeds", type=int, help="number of seeds (0..n-1)")
    p.add_argument("--episodes", type=int, help="episodes per run (all plants)")
    p.add_argument("--temperature", type=_csv(float), help="Gumbel-softmax temperatures for PRL, comma-separated")
    p.add_argument("--setting", type=_setting, action="append",
                   help="a_l,a_hid,bs (actor layers, width, batch size); repeatable")
    fields = p.add_argument_group("Config fields (override the option set; a comma-separated list, "
                                  "--n-step 1,5,10, makes the field an axis of the sweep's grid: 'static' "
                                  "values compile a program each, 'traced' ones share one)")
    for f in FIELD_FLAGS:
        fields.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=_typed(f), action=_InOrder,
                            help=f"{f.metadata['doc']} [{f.metadata['kind']}, default {f.default!r}]")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="any Config field by name, e.g. --set x0_noise=0.1 (repeatable)")
    p.add_argument("--out", help="output directory (default runs/<preset>-<timestamp>/); "
                                 "an existing one is resumed")
    p.add_argument("--refine", action="store_true",
                   help="also refine every final policy by gradient on its rollout cost over "
                        "mode schedules (prl_jax.refine; reported apart, labelled model-based)")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="K",
                   help="keep each running group's carry in --out/checkpoints/ every K chunks (a group "
                        "runs in up to 10), so a killed sweep resumes mid-group; 0 turns it off (default 1)")
    p.add_argument("--launcher", choices=launchers.LAUNCHERS, default="local",
                   help="where groups train: local (this process, default), submitit (SLURM, or its local "
                        "executor with --launcher-opt cluster=local) or ray: one job per group on --out")
    p.add_argument("--launcher-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="a launcher parameter, e.g. slurm_partition=gpu, timeout_min=120, cluster=local "
                        "(submitit), address=auto or num_cpus=1 (ray); repeatable")
    p.add_argument("--group", type=int, metavar="N",
                   help="train only group N of the sweep (0-based, in the plan's order): one task of an "
                        "array job; the plan line gives the group count")
    p.add_argument("--assemble", action="store_true",
                   help="train nothing: rebuild results.json, curves.csv, summary.md and the figures from "
                        "the finished groups in --out (after array jobs)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the reference optimum (no gap, no J* line)")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    return p


def key_values(items: list[str], flag: str, example: str) -> dict:
    """``FLAG KEY=VALUE`` items (``--set``, ``--launcher-opt``) -> a dict, VALUE read as
    JSON where it parses (``60`` -> 60, ``gpu`` -> "gpu"); later items win."""
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"{flag} {item!r}: give KEY=VALUE, e.g. {example}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def _title(args, sweep) -> str:
    """The sweep's name: the preset or file, and what the flags changed."""
    base = Path(args.config).stem if args.config else (args.preset or "quick")
    changed = [f"--{k.replace('_', '-')}" for k in ("plant", "actor", "seeds", "episodes", "temperature",
                                                  "setting") if getattr(args, k) is not None]
    changed += [f"--options {args.options}"] if args.options is not None else []
    changed += [f"--config-class {args.config_class}"] if args.config_class is not None else []
    changed += [f"--{f.name.replace('_', '-')}" for f in FIELD_FLAGS if getattr(args, f.name) is not None]
    changed += [f"--set {item.partition('=')[0]}" for item in args.set]
    return base + (f" + {' '.join(changed)}" if changed else "")


def sweep_from_args(args, parser) -> tuple[dict, str]:
    if args.preset is not None and args.preset not in presets.PRESETS:
        parser.error(f"unknown preset {args.preset!r}; choose from {', '.join(presets.PRESETS)}")
    if args.config:
        sweep = presets.load_sweep_file(args.config, args.preset)
    else:
        sweep = json.loads(json.dumps(presets.PRESETS[args.preset or "quick"]))
    for flag, key in (("plant", "plants"), ("actor", "actors"), ("seeds", "seeds"),
                      ("temperature", "temperatures"), ("setting", "settings"),
                      ("episodes", "episodes"), ("options", "options"), ("config_class", "config_class")):
        if getattr(args, flag) is not None:
            sweep[key] = getattr(args, flag)
    cfg, grid = dict(sweep.get("config", {})), dict(sweep.get("grid", {}))
    given = {name: getattr(args, name) for name in getattr(args, "field_order", None) or []}
    try:
        # --set FIELD=[a, b] (a JSON list) is an axis too
        given.update({k: v if isinstance(v, list) else [v]
                      for k, v in key_values(args.set, "--set", "eval_every=10").items()})
    except ValueError as e:
        parser.error(str(e))
    for name, values in given.items():  # a flag replaces the file's value or axis of its field
        cfg.pop(name, None)
        grid.pop(name, None)
        if len(values) == 1:
            cfg[name] = values[0]
        else:
            grid[name] = values
    sweep["config"], sweep["grid"] = cfg, grid
    return presets.validate_sweep(sweep), _title(args, sweep)


def out_dir_problem(path: Path) -> str | None:
    """Why ``path`` cannot hold a sweep (None if it can): a file, under a file, not
    writable. Checked before any work."""
    long = [part for part in path.parts if len(part.encode()) > 255]
    if long:
        return (f"--out: the path component {long[0][:40]}... is {len(long[0].encode())} bytes, more than "
                f"the 255 a file name may have")
    if path.exists() and not path.is_dir():
        return f"--out {path}: is a file, not a directory"
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if p.exists() and not p.is_dir():
        return f"--out {path}: {p} is a file, so no directory can be made under it"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"--out {path}: {p} is not writable"
    return None


MANIFEST = "sweep.json"


def identity(specs, fingerprints) -> str:
    blob = json.dumps([[list(runner.run_key(s)) for s in specs], fingerprints], sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def claim_out_dir(out_dir: Path, title: str, ident: str, n_runs: int) -> str | None:
    """Make ``out_dir`` this sweep's, or say why not: it holds another sweep (or a plant
    changed since), or other files. A directory holding only cached optima (reference/)
    may be used by any sweep."""
    manifest = out_dir / MANIFEST
    for _ in range(2):  # a second look when another process claimed it at the same instant
        if manifest.is_file():
            try:
                old = json.loads(manifest.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
                return (f"--out {out_dir}: its {MANIFEST} is unreadable (not JSON), so which sweep the "
                        f"directory holds is unknown: delete {manifest} to claim it for this sweep, or give "
                        f"a new --out")
            if not isinstance(old, dict):
                old = {}
            if old.get("identity") == ident:
                return None
            return (f"--out {out_dir} holds a different sweep ({old.get('title', '?')!r}, "
                    f"{old.get('n_runs', '?')} runs; or a plant's definition changed since): give a "
                    f"new --out, or delete that directory to start over")
        if out_dir.is_dir() and any(p.name != "reference" and not p.name.startswith(f".{MANIFEST}.")
                                    for p in out_dir.iterdir()):
            return (f"--out {out_dir} is not empty and holds no prl_jax sweep (no {MANIFEST}): "
                    f"give a new or empty directory")
        out_dir.mkdir(parents=True, exist_ok=True)
        # whole or not at all, and only if no other process made it first
        if results.create_exclusive(manifest, json.dumps({"title": title, "identity": ident, "n_runs": n_runs},
                                                         indent=1)):
            return None
    return f"--out {out_dir}: {MANIFEST} changed while it was being claimed; try again"


#: measured on this project's 2-core CPU (benchmarks/speed.py): env steps per second and
#: core for (2, 64) networks, batch 64, with several seeds vmapped
STEPS_PER_CORE_S = {"rl": 14_000, "prl": 7_500}


@dataclasses.dataclass
class Plan:
    """Everything the sweep decided before any work: its runs and groups, where they go,
    which are finished; every input checked (``plan`` exits with code 2 otherwise)."""

    parser: argparse.ArgumentParser
    argv: list[str]
    args: argparse.Namespace
    sweep: dict
    title: str
    out_dir: Path
    specs: list
    groups: list
    fingerprints: dict
    finished: dict      # group id -> record of the groups already in --out
    todo: list          # the groups this process is to train (or send to the launcher)
    launcher_opts: dict
    log: Callable
    err: Callable


@dataclasses.dataclass
class Outcome:
    """What ``execute`` did: the groups trained (here or by another process) and failed."""

    references: dict
    trained: list
    failed: list
    seconds: float


def main(argv: list[str] | None = None) -> int:
    """plan (check everything, print the plan line) -> execute (references, training) ->
    report (assemble the outputs, print the summary); the exit code of the first that
    stops."""
    planned = plan(argv)
    outcome = execute(planned)
    return outcome if isinstance(outcome, int) else report(planned, outcome)


def _out_of_space(out_dir: Path, e: OSError, err) -> int:
    kept = len(results.read_groups(out_dir, lambda m: None))
    err(f"--out {out_dir}: no space left on the device ({e.filename or 'writing'}): {kept} finished "
        f"group(s) are kept whole and nothing half-written is left; free space and rerun with "
        f"--out {out_dir} to resume")
    return 1


def plan(argv: list[str] | None = None) -> Plan:
    """Parse and check the command line, expand the sweep into runs and groups, claim
    ``--out`` and read what it holds: no training, no reference solve (bad input exits
    with code 2 here, before any work)."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.checkpoint_every < 0:
        parser.error(f"--checkpoint-every {args.checkpoint_every}: give a number of chunks >= 1, or 0 for none")
    log = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    err = lambda msg: print(msg, file=sys.stderr, flush=True)  # errors print even with --quiet
    try:
        launcher_opts = key_values(args.launcher_opt, "--launcher-opt", "timeout_min=60")
        launchers.require(args.launcher)
        if args.track is not None:
            trackers.require(args.track)
        if args.launcher == "local" and args.launcher_opt and args.group is None:  # (a job keeps its sweep's)
            parser.error(f"--launcher-opt {args.launcher_opt[0]}: an option of a cluster launcher, and --launcher is "
                         f"local; give --launcher submitit or ray, or drop it")
        if args.launcher != "local" and args.out is None:
            parser.error(f"--launcher {args.launcher}: give --out, the directory every job writes to")
        if args.group is not None and args.assemble:
            parser.error("--group and --assemble: one trains a group, the other trains nothing; give one")
        sweep, title = sweep_from_args(args, parser)
        if args.out is not None and not args.out.strip():
            parser.error("--out: an empty path; give the directory to write to")
        out_dir = Path(args.out) if args.out is not None else Path("runs") / f"{title.split()[0]}-{datetime.now():%Y%m%d-%H%M%S}"
        problem = out_dir_problem(out_dir)
        if problem:
            parser.error(problem)
        plants = {p: systems.make(p) for p in presets.plants(sweep)}
        for system, params in plants.values() if args.refine else ():
            try:                   # the refinement's margins: the plant's own, or derived from its guards
                systems.with_margins(system, params)
            except ValueError as e:
                parser.error(f"--refine: {e}, or drop --refine")
        # sizes first, on one seed per config: a million seeds is refused before a million
        # specs are built
        probe = presets.expand({**sweep, "seeds": 1})
        available = memory_available()
        for config in {s.config for s in probe}:
            system = plants[config.plant][0]
            if config.dt is not None:  # a dt that does not divide t_f is refused here too
                system = system.replace(dt=config.dt)
            steps = config.episodes * system.n_steps * config.n_envs  # train.env_steps
            if steps >= 2 ** 31:
                field = "--dt" if config.dt is not None and system.n_steps > plants[config.plant][0].n_steps \
                    else "--episodes"
                parser.error(f"{field}: plant {config.plant!r} would take {config.episodes:,} episodes x "
                             f"{system.n_steps:,} steps x {config.n_envs} rollouts = {steps:,} transitions per "
                             f"run, more than the replay buffer's int32 counter holds (2**31)")
            need = runner.estimate_bytes(runner.Group([config], [0], ""), system, n_seeds=sweep["seeds"])
            if need > 0.8 * available:
                parser.error(f"--seeds/--buffer-size/--dt: each {config.plant} {config.actor} group of "
                             f"{sweep['seeds']} seeds needs about {_gb(need)} of memory "
                             f"({system.n_steps:,} steps per episode, {config.buffer_size}-transition buffers), "
                             f"more than the {_gb(available)} available")
        specs = presets.expand(sweep)
        for config in {s.config for s in specs}:  # what would otherwise fail after the solve
            for what, name in (("actor", config.actor), ("rule", config.rule)):
                if ":" in name:
                    load_attribute(name, what)
            evaluation.resolve(config)  # an unknown metric
            # the actor and the rule built as the trainer builds them: a combination the rule
            # refuses (ddpg with --policy-delay 2) or a factory that raises is refused now
            system = plants[config.plant][0]
            actor = make_actor(config, system)
            make_rule(RuleContext(config, actor, Critic(c_l=config.c_l, c_hid=config.c_hid), system.obs_dim,
                                  system.n_u, 1))
    except (ValueError, TypeError) as e:
        parser.error(first_line(e))

    from ..devices import use_host_devices
    try:
        n_devices = use_host_devices()
    except ValueError as e:  # PRL_JAX_HOST_DEVICES=abc
        parser.error(str(e))
    groups = runner.group_runs(specs)  # without fingerprints yet: for the sizes only
    dt_system = lambda c: plants[c.plant][0] if c.dt is None else plants[c.plant][0].replace(dt=c.dt)
    for g in groups:
        if g.configs[0].population_every and len(g.configs) * len(g.seeds) < 2:
            parser.error(f"--population-every: group {g.label()} has a single run; a population needs at "
                         f"least 2 (more --seeds, or a grid of traced values)")
        unshared = g.configs[0].population_every and population.unshared_rule(
            {name: [getattr(c, name) for c in g.configs] for name in CONVERGENCE_FIELDS})
        if unshared:  # a group is one population: one convergence rule for its members
            name, values = unshared
            parser.error(f"--{name.replace('_', '-')}: group {g.label()} is one population, whose members "
                         f"share one convergence rule; got {', '.join(f'{v:g}' for v in values)}")
    for g in groups:
        need = runner.estimate_bytes(g, dt_system(g.configs[0]))
        if need > 0.8 * available:
            parser.error(f"group {g.label()} needs about {_gb(need)} of memory ({len(g.configs) * len(g.seeds)} "
                         f"runs x {g.configs[0].buffer_size}-transition buffers), more than the {_gb(available)} "
                         f"available: use fewer seeds, a smaller --buffer-size or fewer settings")
    from ..compilation_cache import cache_dir
    for name, (system, params) in plants.items():  # before any compute is spent on it
        try:
            warnings = systems.require_ok(system, params, cache_dir())
        except ValueError as e:
            parser.error(first_line(e))
        for w in warnings:
            log(f"plant {name!r}: warning: {w}")
    fingerprints = {name: systems.fingerprint(*plant) for name, plant in plants.items()}
    for s in specs:  # an edited user actor, rule or metric (by module:attr, or registered) is trained again
        fingerprints.update(user_code(s.config))
    groups = runner.group_runs(specs, fingerprints)
    if args.group is not None and not 0 <= args.group < len(groups):
        parser.error(f"--group {args.group}: this sweep has {len(groups)} group(s), numbered 0 to {len(groups) - 1}")
    try:
        problem = claim_out_dir(out_dir, title, identity(specs, fingerprints), len(specs))
    except OSError as e:
        problem = f"--out {out_dir}: cannot be created or written ({e.strerror or e})"
    if problem:
        parser.error(problem)

    finished = {k: v for k, v in results.read_groups(out_dir, err).items() if k in {g.id for g in groups}}
    todo = [g for i, g in enumerate(groups) if g.id not in finished and args.group in (None, i)
            and not args.assemble]
    if args.group is not None and not todo:
        log(f"group {args.group} ({groups[args.group].label()}) is finished in {out_dir}")
    if args.assemble and not finished:  # the claim before array jobs, or a mistyped --out: said with --quiet too
        err(f"--assemble: none of the {len(groups)} group(s) of this sweep has finished in {out_dir}; the "
            f"directory is claimed for the sweep and its summary is empty")
    elif args.assemble and len(finished) < len(groups):
        log(f"--assemble: {len(groups) - len(finished)} of {len(groups)} group(s) are not finished; "
            f"the outputs hold the {len(finished)} that are")
    # every group of a sweep gets the same number of devices (runner.device_slots, a function
    # of the whole sweep and the device count): a resume under another count would not
    import jax
    per_group = len(runner.device_slots(len(groups), jax.devices())[0])
    layouts = sorted({r.get("n_devices") for rec in finished.values() for r in rec.get("runs", [])} - {None})
    if todo and layouts and layouts != [per_group]:
        parser.error(f"--out {out_dir}: its {len(finished)} finished group(s) ran on {', '.join(map(str, layouts))} "
                     f"device(s) each and this process ({n_devices} devices) would train the rest on "
                     f"{per_group}: resuming would mix device layouts (and so rounding) in one results.json; "
                     f"rerun with the first attempt's PRL_JAX_HOST_DEVICES, or give a new --out")
    steps = sum(g.work for g in todo)
    # seconds per env step, weighted by each group's share of the work
    per_step = sum(g.work / STEPS_PER_CORE_S.get(g.configs[0].actor, 7_500) for g in todo) / max(steps, 1)
    log(f"sweep {title!r} (options {sweep['options']}): {len(specs)} runs in {len(groups)} compiled "
        f"groups ({len(finished)} already done) -> {out_dir}; {steps:,} env steps to go, "
        f"roughly {runner.fmt_time(steps * per_step / n_devices)} on {n_devices} device(s) plus compilation")
    return Plan(parser, argv, args, sweep, title, out_dir, specs, groups, fingerprints, finished, todo,
                launcher_opts, log, err)


def execute(p: Plan) -> Outcome | int:
    """The reference optima, then the groups of ``p.todo``: trained here on the device
    slots (claims shared with other processes on ``--out``) or sent to ``--launcher``.
    An exit code when it stops early (130 interrupted, 1 out of space, 2 a bad reference)."""
    parser, argv, args, sweep, title, out_dir = p.parser, p.argv, p.args, p.sweep, p.title, p.out_dir
    specs, groups, fingerprints, finished, todo = p.specs, p.groups, p.fingerprints, p.finished, p.todo
    launcher_opts, log, err = p.launcher_opts, p.log, p.err
    checkpoint_file = lambda g: out_dir / "checkpoints" / f"{g.id}.npz"  # a group's carry between chunks

    from ..compilation_cache import use_compilation_cache
    from ..threefry import use_unrolled_threefry
    use_compilation_cache()  # before the reference solves, whose programs a later sweep reuses too
    use_unrolled_threefry()
    try:
        references = ({p: None for p in presets.plants(sweep)} if args.no_reference
                      else runner.reference_optima(specs, out_dir, fingerprints, log))
    except runner.BadReference as e:
        parser.error(str(e))
    except KeyboardInterrupt:
        err(f"interrupted during the reference solve: nothing trained yet; rerun with --out {out_dir}")
        return 130
    except OSError as e:  # writing the solved optimum
        if not results.disk_full(e):
            raise
        return _out_of_space(out_dir, e, err)
    progress = runner.Progress(groups, enabled=not args.quiet)
    for g in groups:
        if g.id in finished:
            progress.skip(g)
            try:  # a process killed between writing a group's record and removing its checkpoint
                checkpoint_file(g).unlink(missing_ok=True)
            except OSError as e:
                err(f"checkpoints/{g.id}.npz of the finished group {g.label()} could not be removed ({e})")
    failed = []

    # one claim per group (claims.py): a second process on this --out trains other groups,
    # waits for the ones this one holds, and takes over those of a process that died
    claims_dir = out_dir / "claims"
    mine: dict[str, claims.Claim] = {}
    trained: list = []
    told: set[str] = set()
    last_beat = [time.monotonic()]
    # the heartbeat runs in a thread of its own (runner.run_groups): without the lock a
    # refresh that read a claim as ours could rewrite its file just after unclaim removed it
    held = threading.Lock()

    def claim(g) -> str:
        with held:
            return _claim(g)

    def _claim(g) -> str:
        if g.id in mine and claims.holds(mine[g.id]):
            return "mine"
        if results.read_group(out_dir, g.id) is not None:
            if g.id in told:
                log(f"group {g.label()} was trained by another process")
            progress.skip(g)
            return "done"
        c = claims.try_claim(claims_dir, g.id)
        if c is None:
            if g.id not in told:
                told.add(g.id)
                log(f"group {g.label()} is being trained by {claims.holder_of(claims_dir, g.id) or 'another process'}"
                    f": waiting for it (or to take it over if that process stops)")
            return "held"
        if results.read_group(out_dir, g.id) is not None:  # written between the two looks
            claims.release(c)
            progress.skip(g)
            return "done"
        mine[g.id] = c
        return "mine"

    failing: dict[str, float] = {}  # group id -> when refreshing its claim began to fail

    def heartbeat() -> None:
        """Refresh the claims held every TTL/4 (``claims.refresh_held``), at every beat while
        one fails."""
        if time.monotonic() - last_beat[0] >= claims.TTL_S / 4 or failing:
            last_beat[0] = time.monotonic()
            with held:
                claims.refresh_held(mine, failing, err)

    def unclaim(g) -> None:
        with held:
            c = mine.pop(g.id, None)
            if c is not None:
                claims.release(c)

    def refine_failed(g, e):
        if results.disk_full(e):
            raise e
        err(f"refinement of {g.label()} failed ({said(e)}): the trained group is kept without refined rows")

    def done(g, result):
        record = runner.group_record(g, result)
        if args.refine:
            try:
                runner.refine_record(record, result.trainer, result.actor_params)
            except KeyboardInterrupt:
                raise
            except Exception as e:  # the trained group is kept; only its refined rows are missing
                refine_failed(g, e)
        results.save_params(out_dir / "params" / f"{g.id}.npz", result.actor_params, result.critic_params,
                            result.best_actor_params)
        results.atomic_write(out_dir / "groups" / f"{g.id}.json", json.dumps(record, sort_keys=True))
        trained.append(g)
        try:  # the group is written: what follows is no reason to report it failed
            after_written(g, record, result)
        except KeyboardInterrupt:
            raise
        except Exception as e:
            if results.disk_full(e):
                raise
            err(f"group {g.label()} is written (groups/{g.id}.json); after it: {said(e)}")

    def after_written(g, record, result):
        checkpoint_file(g).unlink(missing_ok=True)
        unclaim(g)
        progress.finish_group(g)
        n_div = sum(r["diverged"] for r in record["runs"])
        costs = [r["final_cost"] for r in record["runs"] if r["final_cost"] is not None]
        refined = [r["refined"]["cost"] for r in record["runs"] if r.get("refined", {}).get("cost") is not None]
        line = (f"done {g.label()}: final C median {np.median(costs) if costs else float('nan'):.4f}"
                f", compile {result.compile_s:.1f} s"
                + (" (programs from the disk cache)" if result.programs_from == "disk" else "")
                + f", run {result.run_s:.1f} s"
                + (f"; refined (model-based) C median {np.median(refined):.4f} in "
                   f"{record['runs'][0]['refined']['seconds']:.1f} s" if refined else "")
                + (f", {n_div} of {len(record['runs'])} seed(s) DIVERGED" if n_div else ""))
        (err if n_div else log)(line)
        runner.assemble(out_dir, groups, specs, title, references, figures=False)

    def checkpoint_of(g) -> Path | None:
        if not args.checkpoint_every:
            return None
        path = checkpoint_file(g)
        # a write that a kill cut short leaves its temporary file (the size of a carry); the
        # group is this process's now, so no other is writing one
        for tmp in path.parent.glob(f"{g.id}.npz.*.tmp"):
            tmp.unlink(missing_ok=True)
        if path.is_file():
            log(f"group {g.label()} resumes from its checkpoint ({path.relative_to(out_dir)})")
        return path

    def unusable_checkpoint(g, reason: str) -> None:
        # a checkpoint is a cache of work: one this code cannot resume (another version of
        # prl_jax or of its packages wrote it, or it is torn) is dropped, not a failed group
        path = checkpoint_file(g)
        err(f"group {g.label()} starts afresh: {reason.split(';')[0]}")  # work is lost: said with --quiet too
        try:
            path.unlink(missing_ok=True)
        except OSError as e:
            err(f"checkpoints/{g.id}.npz could not be removed ({said(e)}); the group's first checkpoint "
                f"replaces it")

    def group_failed(g, e):
        unclaim(g)
        failed.append(g)
        err(f"group {g.label()} failed: {said(e)}")
        progress.skip(g)

    def send_to_launcher(todo) -> None:
        """Each group as a job of --launcher (launchers.py); a group whose record the job did
        not write is reported failed."""
        index = {g.id: i for i, g in enumerate(groups)}
        try:
            codes = launchers.launch(args.launcher, argv, [index[g.id] for g in todo], [g.label() for g in todo],
                                     out_dir, launcher_opts, log)
        except KeyboardInterrupt:
            raise
        except Exception as e:  # the engine itself failed (no cluster, a bad parameter)
            err(f"--launcher {args.launcher}: {said(e)}")
            codes = {}
        for g in todo:
            if results.read_group(out_dir, g.id) is not None:
                trained.append(g)
            else:
                failed.append(g)
                err(f"group {g.label()} was not written by its job (exit code {codes.get(index[g.id], '?')})")

    t_train = time.perf_counter()

    try:
        for g in groups:
            if g.id in finished and args.refine and any("refined" not in r for r in finished[g.id]["runs"]):
                log(f"refining the finished group {g.label()} (model-based)")
                try:
                    actor, _ = results.load_params(out_dir / "params" / f"{g.id}.npz")
                    from ..execution import cached_trainer
                    record = runner.refine_record(finished[g.id], cached_trainer(g.configs[0]), actor)
                except KeyboardInterrupt:
                    raise
                except Exception as e:  # e.g. its params/ file removed to save space
                    refine_failed(g, e)
                    continue
                results.atomic_write(out_dir / "groups" / f"{g.id}.json", json.dumps(record, sort_keys=True))
        import jax
        try:
            if args.launcher != "local" and todo:
                send_to_launcher(todo)
            else:
                tracker = None if args.track is None else trackers.make(args.track, out_dir / args.track)
                try:
                    slots = runner.device_slots(len(groups), jax.devices())
                    if args.group is not None:  # a job: its group's slot in a local sweep
                        slots = [runner.job_slot(groups, args.group, slots)]
                    runner.run_groups(todo, slots, progress, done,
                                      group_failed, claim=claim, heartbeat=heartbeat, checkpoint=checkpoint_of,
                                      checkpoint_every=max(args.checkpoint_every, 1), track=tracker,
                                      unusable_checkpoint=unusable_checkpoint)
                finally:
                    if tracker is not None:
                        tracker.close()
        finally:  # interrupted, a full disk, anything: the groups this process held are free
            with held:
                for c in list(mine.values()):
                    claims.release(c)
    except KeyboardInterrupt:
        err(f"interrupted: finished groups are kept in {out_dir}; rerun with --out {out_dir} to resume")
        try:
            runner.assemble(out_dir, groups, specs, title, references, figures=False)
        except KeyboardInterrupt:
            pass
        except OSError as e:
            if not results.disk_full(e):
                raise
        return 130
    except OSError as e:
        if not results.disk_full(e):
            raise
        return _out_of_space(out_dir, e, err)
    return Outcome(references, trained, failed, time.perf_counter() - t_train)


def report(p: Plan, outcome: Outcome) -> int:
    """Assemble results.json, curves.csv, summary.md and the figures from the finished
    groups and print the summary; exit code 1 if a group failed."""
    args, out_dir, todo, log, err = p.args, p.out_dir, p.todo, p.log, p.err
    trained, failed = outcome.trained, outcome.failed

    if todo:
        log(f"trained {len(trained)} group(s) in {runner.fmt_time(outcome.seconds)}"
            + (f" ({len(todo) - len(trained) - len(failed)} by another process)"
               if len(todo) - len(trained) - len(failed) else ""))
    try:
        runs = runner.assemble(out_dir, p.groups, p.specs, p.title, outcome.references, figures=not args.no_figures)
    except OSError as e:
        if not results.disk_full(e):
            raise
        return _out_of_space(out_dir, e, err)
    log(f"wrote {len(runs)} runs: {out_dir}/results.json, curves.csv, summary.md"
        + ("" if args.no_figures else ", fig3.png, trajectories_*.png"))
    if not args.quiet:
        print((out_dir / "summary.md").read_text())
    return 1 if failed else 0
