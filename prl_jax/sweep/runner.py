"""Executing a sweep: runs grouped into compiled programs, progress, records, outputs.

Runs are grouped by their static fields (``Config.static_key``); each group is one
compiled program that trains its traced hyperparameter settings x seeds together, run
in chunks so a progress line can be printed between them. A group's id hashes its
configs, seeds and the plant's fingerprint, so an edited plant never reuses stale work.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .. import evaluation, results, systems
from ..config import Config, stack_hparams
from ..errors import said
from ..execution import Launched, RunResult, launch
from ..metrics import selector_report
from ..networks import actor_info, config_actor_info
from ..presets import RunSpec, class_name
from ..program_cache import config_class_key, environment
from ..records import RunRecord
from ..results import num
from ..train import env_steps

#: the layout of group records and parameter files; part of every group id, so that a
#: resumed sweep never reuses a group written by an incompatible version (2: PRL
#: sub-policies as modules policy_0..policy_{n_d-1})
RECORD_FORMAT = 2


@functools.cache
def code_digest(rule: str) -> str:
    """``_code_digest(rule)``; for a built-in rule, which prl_jax's sources alone fix, kept
    on disk under their digest (``program_cache.environment``) in ``cache_dir()/code_digest``,
    so that a later process skips parsing the package's syntax trees (0.05-0.1 s of every
    warm sweep on this project's 2-core CPU). A file that cannot be read is computed
    again and replaced."""
    from ..compilation_cache import cache_dir
    from ..rules import RULES
    root = cache_dir() if rule in RULES else None
    # the sources as they are now (``environment()`` keeps the process's first reading)
    path = None if root is None else Path(root) / "code_digest" / f"{environment.__wrapped__()[:32]}-{rule}"
    try:
        known = path.read_text() if path is not None else ""
    except OSError:
        known = ""
    if len(known) == 12 and all(c in "0123456789abcdef" for c in known):
        return known
    digest = _code_digest(rule)
    if path is not None:
        try:
            results.atomic_write(path, digest, durable=False)
        except OSError:  # a full disk or a read-only cache: computed again next time
            pass
    return digest


def _code_digest(rule: str) -> str:
    """A digest of the prl_jax code a group of ``rule`` runs: its execution, the trainer and
    everything they import (networks, buffer, config, options, population, scales, rules' seam), plus the
    built-in rule's own module and what it imports. Part of every group id, so that editing
    the trainer retrains every group and editing a rule retrains that rule's groups only.
    The built-in plants' modules are left out (each group's plant fingerprint covers what
    its plant computes), not the plant machinery (Euler steps, rewards, rollouts: what
    every plant runs). A user rule's own source digest is in the fingerprint; the built-in
    rules its modules import are covered here."""
    import importlib

    from ..attributes import digest_files, imported_modules, package_sources
    from ..rules import RULES
    from ..systems import PLANT_MODULES
    rules = tuple(f"prl_jax.rules.{r}" for r in RULES)
    files = package_sources("prl_jax.execution", exclude=PLANT_MODULES + rules)
    # the built-in rule's module, or those a user rule's modules import (a rule built on
    # ddpg's pieces), and the rule modules each imports itself (td3 uses ddpg's pieces);
    # not the others that the rules package names for lookup
    for own in [f"prl_jax.rules.{rule}"] if rule in RULES else _rules_imported_by(rule, rules):
        uses = set(imported_modules(importlib.import_module(own)))
        others = tuple(r for r in rules if r != own and r not in uses and not any(u.startswith(r + ".") for u in uses))
        files += package_sources(own, exclude=PLANT_MODULES + others)
    return digest_files(sorted(set(files)))


def _rules_imported_by(rule: str, rules: tuple[str, ...]) -> list[str]:
    """The built-in rule modules that a user rule's own modules import (``module:attr``, or
    registered from a user module; ``import prl_jax.rules.ddpg``, ``from prl_jax.rules import
    ddpg``, not a module reached as an attribute: ``from prl_jax import rules; rules.ddpg``)."""
    import importlib

    from ..attributes import imported_modules, user_sources
    from ..registry import user_module
    source = rule.partition(":")[0] if ":" in rule else user_module("rule", rule)  # or registered
    if source is None:
        return []
    try:
        module = importlib.import_module(source)
    except Exception:  # the rule's own check reports it
        return []
    files = set(user_sources(module))
    mods = [m for m in list(sys.modules.values()) if isinstance(getattr(m, "__file__", None), str)
            and Path(m.__file__) in files]
    names = {n for m in mods for n in imported_modules(m)}
    return [r for r in rules if any(n == r or n.startswith(r + ".") for n in names)]


@dataclasses.dataclass
class Group:
    """Shape-compatible configs (differing only in traced hyperparameters) x seeds.
    Complete once built by ``group_runs``; ``id`` and ``work`` are computed once."""

    configs: list[Config]
    seeds: list[int]
    fingerprint: str = ""  # the plant's (``systems.fingerprint``), + a user actor's or rule's source
    axes: tuple = ()  # the sweep's axes and the fields each sets (``RunSpec.axes``); not in the id

    @functools.cached_property
    def code(self) -> str:
        """prl_jax's version and the digest of the code the group runs (``code_digest``)."""
        from .. import __version__
        return f"{__version__}+{code_digest(self.configs[0].rule)}"

    @functools.cached_property
    def id(self) -> str:
        blob = json.dumps([[c.to_dict() for c in self.configs], self.seeds, self.fingerprint, RECORD_FORMAT,
                           self.code], sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    @functools.cached_property
    def work(self) -> int:
        """Environment steps of the whole group (for progress and ETA)."""
        return len(self.configs) * len(self.seeds) * env_steps(self.configs[0])

    def label(self) -> str:
        """What the group trains: plant, actor, setting, then the values of the grid's other
        axes (several for a traced axis, whose values share the program), T, seeds."""
        c = self.configs[0]
        temps = sorted({x.temperature for x in self.configs}) if config_actor_info(c).uses_temperature else []
        t = f" T={','.join(map(str, temps))}" if temps else ""
        extra = ""
        names = [name for name, _ in self.axes]
        points = [results.grid_axes({"axes": RunSpec(x, 0, self.axes).axis_values(), "axis_names": names})
                  for x in self.configs]
        for name in dict.fromkeys(k for p in points for k in p):
            extra += f" {name}={','.join(dict.fromkeys(results.axis_cell(p[name]) for p in points))}"
        return f"{c.plant} {c.actor.upper()} ({c.a_l},{c.a_hid},{c.batch_size}){extra}{t} x{len(self.seeds)} seeds"


def shape_key(config: Config) -> tuple:
    """Configs with equal keys compile to one program (``Config.static_key``)."""
    return config.static_key()


def run_key(spec: RunSpec) -> tuple:
    return (json.dumps(spec.config.to_dict(), sort_keys=True), spec.seed)


def group_runs(specs: list[RunSpec], fingerprints: dict[str, str] | None = None) -> list[Group]:
    """One group per distinct (shape key, seed list), configs in first-seen order;
    ``fingerprints`` (plant, or a user's actor, rule or Config subclass, by
    ``module:attribute`` or by a registered name -> fingerprint; ``program_cache.user_code``)
    go into the group ids."""
    fingerprints = fingerprints or {}
    by_config: dict[Config, list[int]] = {}
    for s in specs:
        by_config.setdefault(s.config, []).append(s.seed)
    axes = specs[0].axes if specs else ()
    groups: dict[tuple, Group] = {}
    for config, seeds in by_config.items():
        k = (shape_key(config), tuple(seeds))
        names = (config.actor, config.rule) + evaluation.names(config) + (config_class_key(type(config)),)
        fp = "+".join([fingerprints.get(config.plant, "")] + [fingerprints[n] for n in names if n in fingerprints])
        groups.setdefault(k, Group([], list(seeds), fp, axes)).configs.append(config)
    return list(groups.values())


def group_record(group: Group, result: RunResult) -> dict[str, Any]:
    """JSON record of a finished group: one ``RunRecord`` per (config, seed), with the final
    policy's trajectory (for the figures) and every metric the run produced."""
    runs = []
    n_d = actor_info(result.trainer.actor).n_choices
    system = result.trainer.system
    ev = result.eval_metrics
    ep = result.episode_metrics
    per_block = group.configs[0].eval_every
    # the metrics are static: one list for the group's configs
    summary_metrics = list(evaluation.summary_keys(evaluation.resolve(group.configs[0])))
    for g, config in enumerate(group.configs):
        for s, seed in enumerate(group.seeds):
            spec = RunSpec(config, seed, group.axes)
            pick = lambda a: np.asarray(a[g, s])
            final = {k: pick(result.final[k]) for k in results.TRAJECTORY_KEYS}
            fc, vp = num(result.final_cost[g, s]), num(ev["V_pred"][g, s, -1])
            # the rule's metrics, averaged over each block of episodes before an evaluation
            blocks = {k: [None] + [num(v) for v in pick(a).reshape(-1, per_block).mean(axis=1)]
                      for k, a in ep.items() if k != "train_J"}
            record: RunRecord = {
                "key": list(run_key(spec)), "group": group.id, "index_in_group": [g, s],
                "plant": config.plant, "actor": config.actor, "n_choices": n_d, "rule": config.rule,
                "config_class": class_name(type(config)),
                "options": config.option_set, "seed": seed, "fingerprint": group.fingerprint,
                "code": group.code,
                "setting": {"a_l": config.a_l, "a_hid": config.a_hid, "bs": config.batch_size},
                "temperature": spec.temperature, "axes": spec.axis_values(),
                "axis_names": [name for name, _ in group.axes],  # their declared order (JSON keys are sorted)
                "config": config.to_dict(),
                "train_J": [num(v) for v in pick(ep["train_J"])],
                # every key the evaluations measured (C, V_pred, the config's own metrics), as
                # they came from the program (prl_jax.evaluation), then the rule's block means
                "eval": {"episodes": [int(e) for e in result.eval_episodes],
                         **{k: [num(v) for v in pick(a)] for k, a in ev.items() if k != "stopped"},
                         "J": [num(-c) for c in pick(ev["C"])], **blocks},
                "summary_metrics": summary_metrics,
                "final_cost": fc, "final_J": None if fc is None else -fc,
                "best_cost": num(result.best_cost[g, s]), "best_episode": int(result.best_episode[g, s]),
                "critic_bias": None if fc is None or vp is None else num(vp - fc),
                "switch_times": [list(sw) for sw in systems.switch_times(final["modes"], system.dt)],
                "selector": selector_report(final["choices"], final["modes"], n_d, system.n_regions),
                "stopped_at": int(result.stopped_at[g, s]) if result.stopped_at[g, s] >= 0 else None,
                "episodes_run": result.episodes_run,
                # a population member: whom it copied at each evaluation block (-1: nobody)
                # and its explored values after each block
                "population": None if result.population is None else
                {k: [num(v) if k != "source" else int(v) for v in pick(a)] for k, a in result.population.items()},
                "diverged": bool(result.diverged_at[g, s] >= 0),
                "diverged_at": int(result.diverged_at[g, s]) if result.diverged_at[g, s] >= 0 else None,
                "compile_s": result.compile_s, "run_s": result.run_s, "n_devices": result.n_devices,
                "trajectory": {k: np.round(v.astype(float), 7).tolist() if v.dtype.kind == "f"
                               else v.tolist() for k, v in final.items()},
            }
            runs.append(record)
    return {"id": group.id, "label": group.label(), "seeds": group.seeds,
            "configs": [c.to_dict() for c in group.configs], "runs": runs,
            "compile_s": result.compile_s, "run_s": result.run_s, "programs_from": result.programs_from}


def _chunks(n_blocks: int, target: int = 10) -> int:
    """How many chunks (calls of one compiled program, each followed by a progress line and
    a checkpoint) a group of ``n_blocks`` evaluation blocks runs in: the most up to
    ``target`` that divide it; where that is below ``target / 2`` (a prime count: one chunk,
    no progress or checkpoint until the end), the fewest above ``target``, up to
    ``3 x target``, that divide it."""
    below = max(d for d in range(1, min(n_blocks, target) + 1) if n_blocks % d == 0)
    above = [d for d in range(target + 1, min(n_blocks, 3 * target) + 1) if n_blocks % d == 0]
    return above[0] if 2 * below < target and above else below


def fmt_time(seconds: float) -> str:
    """h:mm:ss (or m:ss)."""
    seconds = int(round(seconds))
    h, m, s = seconds // 3600, seconds // 60 % 60, seconds % 60
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def estimate_bytes(group: Group, system, n_seeds: int | None = None) -> int:
    """Memory a group's program holds, roughly: per run its replay buffer, about ten
    copies of the network parameters (online, targets, Adam moments, averages), the
    per-episode records and the per-step arrays of an episode and of the evaluation
    rollouts (about eight (N, n_x + n_u + n_envs + 8) arrays: states, controls, rewards,
    metrics, the final and best trajectories), times 2 for XLA's temporaries.
    ``system`` with the config's dt applied; ``n_seeds`` overrides the group's count."""
    c = group.configs[0]
    n_seeds = len(group.seeds) if n_seeds is None else n_seeds
    obs = system.n_x + 1
    per_transition = (2 * obs + system.n_u + 2) * 4
    mlp = lambda n_in, width, layers, n_out: (n_in * width + width + (layers - 1) * (width * width + width)
                                               + width * n_out + n_out)
    n_choices = config_actor_info(c).n_choices
    n_d = n_choices if n_choices > 1 else 0  # a selector and n_d sub-policies
    actor = mlp(obs, c.a_hid, c.a_l, system.n_u) * max(n_d, 1) + (mlp(obs, c.a_hid, c.a_l, n_d) if n_d else 0)
    critic = mlp(obs + system.n_u, c.c_hid, c.c_l, 1)
    per_step = 8 * (system.n_x + system.n_u + c.n_envs + 8) * 4
    per_run = (c.buffer_size * per_transition + 10 * 4 * (actor + critic) + c.episodes * 40
               + system.n_steps * per_step)
    return 2 * len(group.configs) * n_seeds * per_run


class Progress:
    """One status line: the groups running and their episodes, sweep %, elapsed, ETA.
    Printed when something changed (a chunk finished), at most once a second."""

    def __init__(self, groups: list[Group], stream=None, enabled: bool = True):
        self.total = sum(g.work for g in groups)
        self.n_groups = len(groups)
        self.done_work, self.done_groups = 0, 0
        self.running: dict[str, tuple[Group, int]] = {}  # id -> (group, episodes done)
        # sys.stderr as it is now (a default argument would keep the one at import time)
        self.stream, self.enabled = sys.stderr if stream is None else stream, enabled
        self.t0 = time.perf_counter()
        self.last = ""
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def show(self, group: Group, episodes_done: int, episodes: int | None = None):
        self.running[group.id] = (group, episodes_done)
        if not self.enabled:
            return
        work = self.done_work + sum(g.work * done / g.configs[0].episodes for g, done in self.running.values())
        elapsed = time.perf_counter() - self.t0
        frac = work / max(self.total, 1)
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        now = " + ".join(f"{g.label()} ep {done}/{g.configs[0].episodes}" for g, done in self.running.values())
        line = (f"[{self.done_groups}/{self.n_groups} groups done] {now} | sweep {100 * frac:.0f}% | "
                f"elapsed {fmt_time(elapsed)} | ETA {fmt_time(eta) if np.isfinite(eta) else '?'}")
        if line.split(" | elapsed")[0] == self.last.split(" | elapsed")[0]:
            return
        self.last = line
        self.stream.write(("\r" + line.ljust(110)) if self.tty else line + "\n")
        self.stream.flush()

    def finish_group(self, group: Group):
        self.running.pop(group.id, None)
        self.done_work += group.work
        self.done_groups += 1
        if self.enabled and self.tty:
            self.stream.write("\n")

    def skip(self, group: Group):
        self.running.pop(group.id, None)
        self.total -= group.work
        self.n_groups -= 1


def device_slots(n_groups: int, devices) -> list[list]:
    """How the sweep lays its groups on the devices: with at least as many groups as
    devices, each group runs on a device of its own (all its runs batched on one core, no
    padding to the device count, and the next group compiles while the others train);
    with fewer, each group is sharded over all of them. A function of the whole sweep, so a
    resumed sweep lays out its groups as the first attempt did (bit-identical results)."""
    devices = list(devices)
    return [[d] for d in devices] if n_groups >= len(devices) else [devices]


def launch_order(groups: list[Group]) -> list[int]:
    """The order in which ``run_groups`` launches ``groups`` (their indices): largest
    first, ties in order."""
    return sorted(range(len(groups)), key=lambda i: -groups[i].work)


def job_slot(groups: list[Group], index: int, slots: list[list]) -> list:
    """The device slot of a job that trains only ``groups[index]`` (``--group``, a
    launcher's job): the one a fresh local sweep gives that group. ``run_groups`` fills
    the slots in order, then gives each next group to the first slot that frees; past the
    first round that is predicted, a group taking time in proportion to its work. XLA:CPU
    compiles a program for one device, so on one machine the job reuses what a local
    sweep compiled there; the numbers are the same on any of the slots."""
    if not 0 <= index < len(groups):
        raise ValueError(f"job_slot: group {index} of a sweep of {len(groups)} group(s)")
    load = [0] * len(slots)
    for i in launch_order(groups):
        k = min(range(len(slots)), key=lambda j: load[j])  # the least loaded; the first of a tie
        if i == index:
            return slots[k]
        load[k] += groups[i].work


def launch_group(group: Group, devices, checkpoint: Path | None = None, checkpoint_every: int = 1,
                 on_unusable_checkpoint: Callable[[str], None] | None = None) -> Launched:
    """Compile a group's programs and dispatch its training on ``devices``; with a
    ``checkpoint`` path its carry is kept there every ``checkpoint_every`` chunks, and a
    checkpoint already there is resumed (one it cannot use goes to
    ``on_unusable_checkpoint``, and the group starts afresh; without it, it fails)."""
    base = group.configs[0]
    return launch(base, seeds=group.seeds, grid=stack_hparams(group.configs),
                  chunks=_chunks(base.episodes // base.eval_every), devices=devices,
                  checkpoint=checkpoint, checkpoint_every=checkpoint_every,
                  on_unusable_checkpoint=on_unusable_checkpoint)


def run_groups(groups: list[Group], slots: list[list], progress: Progress,
               done: Callable, failed: Callable, poll_s: float = 0.05,
               claim: Callable[[Group], str] | None = None, heartbeat: Callable[[], None] | None = None,
               recheck_s: float = 1.0, checkpoint: Callable[[Group], Path | None] | None = None,
               checkpoint_every: int = 1, track: Callable | None = None, beat_s: float = 1.0,
               unusable_checkpoint: Callable[[Group, str], None] | None = None) -> None:
    """Train ``groups`` on the device ``slots``, one group per slot at a time, largest
    first: a free slot gets the next group, compiled and dispatched at once (JAX runs it
    asynchronously) while the other slots keep training. ``done(group, result)`` for
    every group that finishes, ``failed(group, error)`` for one that raises.

    ``claim(group)`` (a shared ``--out``, ``claims``): ``"mine"`` to train it, ``"held"``
    while another process trains it (asked again every ``recheck_s`` until it is
    ``"done"`` -- that process wrote it -- or ``"mine"`` -- that process died), ``"done"``
    to skip it. ``heartbeat()`` (it refreshes the claims held) is called every ``beat_s`` in
    a thread of its own, so that claims stay fresh while a group compiles or is written
    (minutes, for a large group on a loaded machine); what it raises is raised here (after
    the last group, whose work is written, it is printed).
    ``track`` (``prl_jax.trackers``) hears of every chunk of a group as it finishes:
    ``track(episodes_done, metrics, run=<the group's label>)``.
    ``checkpoint(group)``: the file that keeps the group's carry between chunks (or None);
    ``unusable_checkpoint(group, reason)`` hears of one that cannot be resumed (another
    version of the code or packages wrote it), and the group starts afresh."""
    queue = [groups[i] for i in launch_order(groups)]
    waiting: list[Group] = []
    active: dict[int, tuple[Group, Launched]] = {}
    reported: dict[str, int] = {}  # chunks of each group the tracker has heard of
    stop, beat_error = threading.Event(), []

    def beating():
        while not stop.wait(beat_s):
            try:
                heartbeat()
            except BaseException as e:  # raised in the loop below
                beat_error.append(e)
                return

    beat = threading.Thread(target=beating, daemon=True, name="claims heartbeat") if heartbeat is not None else None
    if beat is not None:
        heartbeat()
        beat.start()
    try:
        _loop(queue, waiting, active, reported, slots, progress, done, failed, poll_s, claim, recheck_s,
              checkpoint, checkpoint_every, track, beat_error, unusable_checkpoint)
    finally:
        stop.set()
        if beat is not None:
            beat.join()
    if beat_error:  # after the last group: its work is written, so it is said, not raised
        print(f"claims: the heartbeat failed after the last group ({said(beat_error[0])})", file=sys.stderr)


def _loop(queue, waiting, active, reported, slots, progress, done, failed, poll_s, claim, recheck_s,
          checkpoint, checkpoint_every, track, beat_error, unusable_checkpoint) -> None:
    """``run_groups``' loop: claim, launch, poll and finish groups until none is left."""
    last_check = time.perf_counter()
    while queue or active or waiting:
        if beat_error:
            raise beat_error[0]
        if waiting and time.perf_counter() - last_check >= recheck_s:
            last_check = time.perf_counter()
            for g in list(waiting):
                state = claim(g)
                if state != "held":
                    waiting.remove(g)
                    if state == "mine":
                        queue.insert(0, g)
        for i, slot in enumerate(slots):
            while i not in active and queue:
                g = queue.pop(0)
                state = "mine" if claim is None else claim(g)
                if state != "mine":
                    if state == "held":
                        waiting.append(g)
                    continue
                try:
                    job = launch_group(g, slot, None if checkpoint is None else checkpoint(g), checkpoint_every,
                                       on_unusable_checkpoint=None if unusable_checkpoint is None else
                                       functools.partial(unusable_checkpoint, g))
                    active[i] = (g, job)
                    progress.show(g, job.episodes_after(job.resumed_chunks))
                except KeyboardInterrupt:
                    raise
                except Exception as e:  # a broken group is reported; the others go on
                    if results.disk_full(e):
                        raise
                    failed(g, e)
                break
        finished = False
        for i, (g, job) in list(active.items()):
            n = job.chunks_done()
            progress.show(g, job.episodes_after(n))
            if track is not None:  # the chunks trained here (a resumed group's restored ones were reported)
                try:
                    for c in range(reported.get(g.id, job.resumed_chunks), n):
                        track(job.episodes_after(c + 1), job.chunk_metrics(c), run=g.label())
                except Exception as e:  # a live view is no reason to stop training
                    print(f"tracker: {type(e).__name__}: {e}; the sweep goes on without it", file=sys.stderr)
                    track = None
                reported[g.id] = n
            if (job.finished and n == len(job.parts)
                    and all(leaf.is_ready() for leaf in jax.tree.leaves(job.ends))):
                del active[i]
                finished = True
                try:
                    done(g, job.result())
                except KeyboardInterrupt:
                    raise
                except Exception as e:
                    if results.disk_full(e):  # no later group could be written either
                        raise
                    failed(g, e)
        if not finished:
            time.sleep(poll_s)


def refine_record(record: dict, trainer, actor_params) -> dict:
    """Add the model-based refinement (``prl_jax.refine``) of every run of a group record:
    ``run["refined"] = {cost, regions_visited, seconds}``. ``actor_params`` are stacked
    [grid, seed] as the group trained them; all runs are refined together."""
    from ..refine import refiner
    lead = np.shape(jax.tree.leaves(actor_params)[0])[:2]
    flat = jax.tree.map(lambda a: jnp.reshape(jnp.asarray(a), (-1,) + np.shape(a)[2:]), actor_params)
    t0 = time.perf_counter()
    out = refiner(trainer)(flat)
    seconds = time.perf_counter() - t0
    for r in record["runs"]:
        g, s = r["index_in_group"]
        i = g * lead[1] + s
        r["refined"] = {"cost": num(out.cost[i]), "regions_visited": sorted(set(out.schedules[i].tolist())),
                        "switch_times": [list(sw) for sw in systems.switch_times(out.schedules[i], trainer.system.dt)],
                        "seconds": seconds}
    return record


class BadReference(ValueError):
    """The reference optimum of a plant is unusable (not finite)."""


def reference_optima(specs: list[RunSpec], out_dir: Path, fingerprints: dict[str, str],
                     log=print) -> dict[str, dict | None]:
    """The discrete optimum (``prl_jax.optimal.solve``) of every plant of the sweep at
    the sweep's dt, cached in ``<out>/reference/<plant>_dt<dt>.json`` with the plant's
    fingerprint, the exact dt and a digest of the solver's code: a cache made for another
    version of the plant or of the solver, or another dt, is not used. An optimum solved
    before, for another ``--out``, is taken from prl_jax's cache directory
    (``_shared_reference``); any other is solved. A solve that fails leaves the plant
    without gaps; a non-finite C* raises ``BadReference``."""
    from .. import optimal
    solver = solver_digest()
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
        fingerprint = fingerprints.get(plant)
        if path.is_file():
            cached = _read_reference(path)
            stale = (f"the cached file {path.name} is unreadable" if cached is None else
                     _stale_reference(cached, fingerprint, system.dt, solver))
            if stale is None:
                out[plant] = cached
                continue
            log(f"reference optimum of {plant}: {stale}; not used")
        shared = _shared_reference(fingerprint, system.dt, solver)
        known = _read_reference(shared) if shared is not None and shared.is_file() else None
        if known is not None and _stale_reference(known, fingerprint, system.dt, solver) is None:
            out[plant] = known
            _keep_reference(path, known, plant, log)
            log(f"reference optimum of {plant} (dt = {system.dt:g}): C* = {known['cost']:.4f} "
                f"(solved by an earlier sweep, kept in {shared.parent})")
            continue
        t0 = time.perf_counter()
        try:
            solution = optimal.solve(system, params)
        except Exception as e:  # no optimum: the sweep still runs, without gaps
            log(f"reference optimum of {plant}: failed ({said(e)})")
            out[plant] = None
            continue
        if not np.isfinite(solution.cost):
            raise BadReference(f"the reference optimum of plant {plant!r} is not finite "
                                  f"(C* = {solution.cost}): its costs or dynamics produce NaN/inf")
        out[plant] = {**solution.to_dict(), "fingerprint": fingerprint, "solver": solver}
        _keep_reference(path, out[plant], plant, log)
        if shared is not None:
            try:
                results.atomic_write(shared, json.dumps(out[plant], indent=1, sort_keys=True), durable=False)
            except OSError:  # the machine's cache is a convenience: a later sweep solves it again
                pass
        log(f"reference optimum of {plant} (dt = {system.dt:g}): C* = {solution.cost:.4f} "
            f"({solution.method}, {time.perf_counter() - t0:.1f} s)")
    return out


def _stale_reference(cached: dict, fingerprint: str | None, dt: float, solver: str) -> str | None:
    """Why a cached optimum is not the one this plant, dt and solver would give (None: it
    is): another fingerprint, another exact dt (a file name rounds it to 6 digits), or
    another solver's digest."""
    if cached.get("fingerprint") != fingerprint:
        return "the cached one is for another version of the plant"
    if cached.get("dt") != float(dt):
        return f"the cached one is for dt = {cached.get('dt')}"
    if cached.get("solver") != solver:
        return "the cached one is from another version of prl_jax.optimal"
    return None


def _keep_reference(path: Path, reference: dict, plant: str, log) -> None:
    """Write a plant's optimum into the sweep's ``reference/``; a full disk stops the sweep
    (nothing can be written), another error leaves it uncached (said)."""
    try:
        results.atomic_write(path, json.dumps(reference, indent=1, sort_keys=True))
    except OSError as e:
        if results.disk_full(e):
            raise
        log(f"reference optimum of {plant}: not cached ({said(e)}); a rerun solves it again")


def _shared_reference(fingerprint: str | None, dt: float, solver: str) -> Path | None:
    """Where this machine keeps the optimum solved for a plant: ``cache_dir()/reference``,
    under a key of everything the solve's numbers follow -- the plant's fingerprint, the
    exact dt, the solver's code, prl_jax's sources and the packages' versions, XLA's flags,
    JAX's settings (``program_cache``) and the backend and device kind. None with the cache
    off or a plant without a fingerprint."""
    from ..compilation_cache import cache_dir
    from ..program_cache import settings
    root = cache_dir()
    if root is None or fingerprint is None:
        return None
    device = (jax.default_backend(), jax.devices()[0].device_kind)  # a cache shared by a CPU and a GPU host
    key = hashlib.sha256(repr((fingerprint, float(dt), solver, environment(), settings(), device)).encode()).hexdigest()
    return Path(root) / "reference" / f"{key[:32]}.json"


def solver_sources() -> list[Path]:
    """The files of ``prl_jax.optimal``'s modules and what they import (the built-in plants'
    modules left to their fingerprints). The package loads its modules lazily, so its
    ``__init__`` imports none of them: each is followed on its own (not ``__main__``, the
    command line)."""
    import pkgutil

    from .. import optimal
    from ..attributes import package_sources
    names = ["prl_jax.optimal"] + [f"prl_jax.optimal.{m.name}" for m in pkgutil.iter_modules(optimal.__path__)
                                   if m.name != "__main__"]
    return sorted({f for n in names for f in package_sources(n, exclude=systems.PLANT_MODULES)})


def solver_digest() -> str:
    """A digest of ``solver_sources``: a cached optimum names the solver that made it."""
    from ..attributes import digest_files
    return digest_files(solver_sources())


def _read_reference(path: Path) -> dict | None:
    """A cached optimum, or None if the file cannot be read, is torn, not JSON, or has no
    finite cost."""
    try:
        cached = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        return None
    cost = cached.get("cost") if isinstance(cached, dict) else None
    if isinstance(cost, bool) or not isinstance(cost, (int, float)) or not np.isfinite(cost):
        return None
    return cached


def assemble(out_dir: Path, groups: list[Group], specs: list[RunSpec], title: str,
             references: dict, figures: bool = True) -> list[RunRecord]:
    """Rebuild results.json, curves.csv, summary.md (and the figures) from the group
    files of this sweep's groups (never from a stale or foreign file in groups/)."""
    ids = {g.id for g in groups}
    finished = {k: v for k, v in results.read_groups(out_dir).items() if k in ids}
    order = [run_key(s) for s in specs]
    optima = {p: (None if ref is None else ref["cost"]) for p, ref in references.items()}
    runs = results.with_gaps(results.ordered_runs(finished, order), optima)
    results.write_results(out_dir, runs)
    results.write_curves(out_dir, runs)
    results.write_summary(out_dir, runs, title)
    if figures and runs:
        from ..plots import curves, trajectories
        curves.fig3(runs, out_dir / "fig3.png")
        for plant in dict.fromkeys(r["plant"] for r in runs):
            mine = [r for r in runs if r["plant"] == plant]
            system = systems.make(plant)[0]
            trajectories.plant_figure(mine, references.get(plant), out_dir / f"trajectories_{_safe(plant)}.png",
                                      dt=mine[0]["config"]["dt"] or system.dt,
                                      region_names=system.region_names, state_names=system.state_names)
    return runs


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


