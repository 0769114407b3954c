"""What the test suite compiles: a pytest plugin that records, per test, JAX's compile
events (tracing, lowering, XLA, persistent-cache hits and misses) and the config, shapes
and devices of every ``run``'s programs, and a report of them.

    PYTHONPATH=benchmarks pytest -p suite_census        # the suite as usual, recorded
    python benchmarks/suite_census.py                    # the report of that recording

Each xdist worker writes its own files under ``$PRL_JAX_CENSUS`` (default
``/tmp/prl_jax_census``, emptied by the report's ``--clear``). Tests that start processes
of their own are timed but their compiles are not seen. The recorded session starts cold:
unless ``PRL_JAX_CACHE`` is set, it gets an empty cache directory of its own instead of the
one the test sessions keep in pytest's cache (``tests/session_cache.py``).
"""

import argparse
import ast
import atexit
import collections
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import pytest

DIR = Path(os.environ.get("PRL_JAX_CENSUS", "/tmp/prl_jax_census"))
_current = {"test": None}
_events: list = []
_programs: list = []


def _record(event, duration, fun_name="", **_):
    if _current["test"] is not None:  # the thread, to pair a cache miss with its own compile
        _events.append((_current["test"], event, duration, threading.get_ident(), fun_name))


def pytest_configure(config):
    if "PRL_JAX_CACHE" not in os.environ:  # before the suite's conftest chooses its own; workers inherit it
        os.environ["PRL_JAX_CACHE"] = tempfile.mkdtemp(prefix="prl_jax_census_cache_")
        atexit.register(shutil.rmtree, os.environ["PRL_JAX_CACHE"], ignore_errors=True)
    import jax.monitoring
    jax.monitoring.register_event_duration_secs_listener(_record)
    jax.monitoring.register_event_listener(lambda event, **kw: _record(event, 0.0))


def pytest_sessionstart(session):
    _current["start"] = time.perf_counter()
    import jax

    import prl_jax.execution as execution
    from prl_jax.config import Config
    programs, default = execution._programs, Config().to_dict()

    def recorded(trainer, sharding, keys, hp, per_chunk, n_members, donate=True, *args, **kwargs):
        out = programs(trainer, sharding, keys, hp, per_chunk, n_members, donate, *args, **kwargs)
        config = trainer.config.to_dict()
        static = set(config) - set(type(trainer.config).traced_names())
        _programs.append(dict(
            test=_current["test"], source=out[-1], per_chunk=per_chunk, donate=donate,
            config=repr(sorted((k, v) for k, v in config.items() if k in static and v != default.get(k))),
            keys=str(keys.shape), devices=len(sharding.mesh.devices.flat),
            dtype=str(jax.tree.leaves(hp)[0].dtype)))
        return out

    execution._programs = recorded


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    t = time.perf_counter()
    yield
    _events.append((item.nodeid, "wall", time.perf_counter() - t, 0))
    _current["test"] = None


def pytest_sessionfinish(session):
    DIR.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    if worker == "main":  # the session's own wall time, from the process that started it
        _events.append(("(session)", "session_wall", time.perf_counter() - _current["start"], 0))
    (DIR / f"events_{worker}.jsonl").write_text("".join(json.dumps(e) + "\n" for e in _events))
    (DIR / f"programs_{worker}.jsonl").write_text("".join(json.dumps(p) + "\n" for p in _programs))


def compiles(lines):
    """(kind, function name, XLA seconds) of each of one process's compiles, by what the
    persistent cache did: ``miss`` (a program no process of the session had compiled: each
    program once, or twice if two workers compiled it at the same time), ``hit`` (loaded),
    ``small`` (below the cache's threshold, compiled by every process that asks). A
    compile is paired with the cache event logged before it on its own thread."""
    pending = {}
    for _, event, d, *rest in lines:
        t, fun = (rest + [0, ""])[:2]
        name = event.rsplit("/", 1)[-1]
        if name in ("compile_requests_use_cache", "cache_hits", "cache_misses"):
            pending[t] = {"cache_hits": "hit", "cache_misses": "miss"}.get(name, "small")
        elif name == "backend_compile_duration":
            yield pending.pop(t, "small"), fun, d


def compile_classes(lines) -> collections.Counter:
    """XLA seconds (and, under ``kind#``, counts) of one process's compiles by kind (``compiles``)."""
    out = collections.Counter()
    for kind, _, d in compiles(lines):
        out[kind] += d
        out[kind + "#"] += 1
    return out


def by_function(rows_by_process: dict) -> dict:
    """Seconds (and, under ``name#``, counts) by JAX's function name, for XLA of the
    programs new to the session, all XLA, tracing and lowering. ``jit(call)`` is an
    exported program of ``prl_jax.program_cache`` (a run's start, chunk and finish),
    traced as ``flat`` and lowered as ``jit(flat)`` and ``jit(call)``."""
    out = {part: collections.Counter() for part in ("new programs' XLA", "XLA", "tracing", "lowering")}

    def add(part, fun, d):
        out[part][fun] += d
        out[part][fun + "#"] += 1

    for lines in rows_by_process.values():
        for kind, fun, d in compiles(lines):
            add("XLA", fun, d)
            if kind == "miss":
                add("new programs' XLA", fun, d)
        for _, event, d, *rest in lines:
            fun = (rest + [0, ""])[1]
            if event.endswith("jaxpr_trace_duration"):
                add("tracing", fun, d)
            elif event.endswith("jaxpr_to_mlir_module_duration"):
                add("lowering", fun, d)
    return out


def runs_programs(fn: dict) -> float:
    """Test seconds spent making the runs' exported programs: their tracing, lowering and XLA."""
    return fn["XLA"]["jit(call)"] + fn["tracing"]["flat"] + fn["lowering"]["jit(flat)"] + fn["lowering"]["jit(call)"]


def floor(rows_by_process: dict, total: collections.Counter, wall: float | None = None) -> dict:
    """Where the suite's time goes, in seconds of the session's workers (CPU seconds over the
    worker count; ``total``: the event sums over every test), and the session's wall time
    (recorded, else ``wall``). The XLA compile of the programs new to the session is a
    floor for the suite as it stands (its tests, their programs, this machine)."""
    n = len([k for k in rows_by_process if k != "main"]) or 1
    classes = sum((compile_classes(lines) for lines in rows_by_process.values()), collections.Counter())
    recorded = [d for lines in rows_by_process.values() for _, event, d, *_ in lines if event == "session_wall"]
    traced = total["jaxpr_trace_duration"] + total["jaxpr_to_mlir_module_duration"]
    parts = {"XLA, programs new to the session": classes["miss"], "XLA, the rest": classes["hit"] + classes["small"],
             "tracing and lowering": traced}
    parts["everything else"] = max(total["wall"] - sum(parts.values()), 0.0)
    return {"workers": n, "session_wall": recorded[0] if recorded else wall, "programs": classes["miss#"],
            "per_worker": {k: v / n for k, v in parts.items()}}


def figure(fl: dict, target: float, path: str, title: str) -> None:
    """One bar: the suite's time on its workers by part, beside its wall time and the target."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 3.2))
    left = 0.0
    colors = ["#b2182b", "#ef8a62", "#fddbc7", "#d1e5f0"]
    for (label, v), c in zip(fl["per_worker"].items(), colors):
        ax.barh(1, v, left=left, color=c, edgecolor="k", label=f"{label}: {v:.0f} s")
        left += v
    if fl["session_wall"]:
        ax.barh(0, fl["session_wall"], color="0.6", edgecolor="k", label=f"wall time: {fl['session_wall']:.0f} s")
    lo = fl["per_worker"]["XLA, programs new to the session"]
    ax.axvline(lo, color="#b2182b", ls=":", lw=1.5, label=f"floor: the new programs' XLA, {lo:.0f} s")
    ax.axvline(target, color="k", ls="--", lw=1.5, label=f"target: {target:.0f} s")
    ax.set_yticks([0, 1], ["session", f"test time / {fl['workers']} workers"])
    ax.set_xlabel("seconds")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def report(top: int, target: float = 360.0, figure_path: str | None = None, title: str = "",
           wall: float | None = None) -> None:
    """Totals, the floor, the tests that compile most, and the distinct program sets with their users."""
    by_process = {f.stem.split("_", 1)[1]: [json.loads(line) for line in f.read_text().splitlines()]
                  for f in sorted(DIR.glob("events_*.jsonl"))}
    rows = [r for lines in by_process.values() for r in lines if r[1] != "session_wall"]
    progs = [json.loads(line) for f in sorted(DIR.glob("programs_*.jsonl")) for line in f.read_text().splitlines()]
    if not rows:
        raise SystemExit(f"suite_census: nothing recorded under {DIR}; run pytest -p suite_census first")
    per = collections.defaultdict(collections.Counter)
    for test, event, d, *_ in rows:
        name = event.rsplit("/", 1)[-1]
        per[test][name] += d
        per[test][name + "#"] += 1
        if name == "backend_compile_duration" and d >= 0.2:
            per[test]["heavy#"] += 1
        elif name == "backend_compile_duration":
            per[test]["light"] += d
            per[test]["light#"] += 1
    total = sum(per.values(), collections.Counter())
    print(f"{len(per)} tests, {total['wall']:.0f} s of test time: tracing {total['jaxpr_trace_duration']:.0f} s, "
          f"lowering {total['jaxpr_to_mlir_module_duration']:.0f} s, XLA {total['backend_compile_duration']:.0f} s "
          f"({total['backend_compile_duration#']} compiles, {total['heavy#']} of them >= 0.2 s; persistent cache "
          f"{total['cache_hits#']} hits, {total['cache_misses#']} misses)")
    fl = floor(by_process, total, wall)
    wall_text = f"{fl['session_wall']:.0f} s" if fl["session_wall"] else "not recorded"
    print(f"\nper worker ({fl['workers']}): " + ", ".join(f"{k} {v:.0f} s" for k, v in fl["per_worker"].items())
          + f"; the session's wall time {wall_text}, the target {target:.0f} s")
    print(f"floor of the suite as it stands: the XLA compile of its {fl['programs']} programs new to the session's "
          f"persistent cache (each compiled once) alone, {fl['per_worker']['XLA, programs new to the session']:.0f} s "
          f"on {fl['workers']} workers")
    if figure_path:
        figure(fl, target, figure_path, title or "the test suite's time on its workers")
        print(f"figure: {figure_path}")
    fn = by_function(by_process)
    for part in ("new programs' XLA", "tracing"):
        c = fn[part]
        names = sorted((k for k in c if not k.endswith("#")), key=lambda k: -c[k])
        if names and names != [""]:
            print(f"{part} by function (seconds, count): " + ", ".join(
                f"{k or '?'} {c[k]:.0f} s ({c[k + '#']})" for k in names[:6]))
    print(f"\n{'wall':>6} {'trace':>6} {'lower':>6} {'XLA':>6} {'>=0.2s':>6}  test")
    for test, c in sorted(per.items(), key=lambda kv: -kv[1]["wall"])[:top]:
        print(f"{c['wall']:6.1f} {c['jaxpr_trace_duration']:6.1f} {c['jaxpr_to_mlir_module_duration']:6.1f} "
              f"{c['backend_compile_duration']:6.1f} {c['heavy#']:6d}  {test}")
    print(f"\ncompiles under 0.2 s: {total['light#']} in {total['light']:.0f} s of XLA; the tests with the most:")
    for test, c in sorted(per.items(), key=lambda kv: -kv[1]["light#"])[:min(top, 10)]:
        print(f"{c['light#']:6d} {c['light']:6.1f}  {test}")
    sets = collections.defaultdict(list)
    for p in progs:
        sets[(p["config"], p["keys"], p["per_chunk"], p["devices"], p["donate"], p["dtype"])].append(p)
    no_episodes = {(tuple(kv for kv in ast.literal_eval(k[0]) if kv[0] != "episodes"), *k[1:2], *k[3:]) for k in sets}
    print(f"\n{len(progs)} program requests of run, {len(sets)} distinct "
          f"({len(no_episodes)} if episodes and the chunk length made no program of their own)")
    made = runs_programs(fn)
    if sets and made:
        print(f"making the runs' programs (tracing, lowering, XLA): {made:.0f} s, {made / total['wall']:.0%} of the "
              f"test time; {made / len(sets):.0f} s per distinct set")
    for key, users in sorted(sets.items()):
        print(f"  {key[0]}  keys {key[1]}, {key[2]} block(s) a chunk, {key[3]} device(s), donate {key[4]}, {key[5]}")
        for p in users:
            print(f"      {p['source']:8s} {p['test']}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--top", type=int, default=40, help="tests listed by time")
    parser.add_argument("--clear", action="store_true", help="empty the recording directory instead")
    parser.add_argument("--target", type=float, default=360.0, help="the suite's target in seconds (issue 19: 6 min)")
    parser.add_argument("--figure", help="write the floor's figure to this PNG")
    parser.add_argument("--title", default="", help="the figure's title (name the machine and the date)")
    parser.add_argument("--wall", type=float, help="the session's wall time in seconds as pytest printed it, "
                        "for a recording made before the plugin kept it")
    args = parser.parse_args()
    if args.clear:
        for f in DIR.glob("*.jsonl"):
            f.unlink()
    else:
        report(args.top, args.target, args.figure, args.title, args.wall)
