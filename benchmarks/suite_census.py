"""What the test suite compiles: a pytest plugin that records, per test, JAX's compile
events (tracing, lowering, XLA, persistent-cache hits and misses) and the config, shapes
and devices of every ``run``'s programs, and a report of them.

    PYTHONPATH=benchmarks pytest -p suite_census        # the suite as usual, recorded
    python benchmarks/suite_census.py                    # the report of that recording

Each xdist worker writes its own files under ``$PRL_JAX_CENSUS`` (default
``/tmp/prl_jax_census``, emptied by the report's ``--clear``). Tests that start processes
of their own are timed but their compiles are not seen.
"""

import argparse
import ast
import collections
import json
import os
import time
from pathlib import Path

import pytest

DIR = Path(os.environ.get("PRL_JAX_CENSUS", "/tmp/prl_jax_census"))
_current = {"test": None}
_events: list = []
_programs: list = []


def _record(event, duration, **_):
    if _current["test"] is not None:
        _events.append((_current["test"], event, duration))


def pytest_configure(config):
    import jax.monitoring
    jax.monitoring.register_event_duration_secs_listener(_record)
    jax.monitoring.register_event_listener(lambda event, **kw: _record(event, 0.0))


def pytest_sessionstart(session):
    import jax

    import prl_jax.execution as execution
    from prl_jax.config import Config
    programs, default = execution._programs, Config().to_dict()

    def recorded(trainer, sharding, keys, hp, per_chunk, n_members, donate=True):
        out = programs(trainer, sharding, keys, hp, per_chunk, n_members, donate)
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
    _events.append((item.nodeid, "wall", time.perf_counter() - t))
    _current["test"] = None


def pytest_sessionfinish(session):
    DIR.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (DIR / f"events_{worker}.jsonl").write_text("".join(json.dumps(e) + "\n" for e in _events))
    (DIR / f"programs_{worker}.jsonl").write_text("".join(json.dumps(p) + "\n" for p in _programs))


def report(top: int) -> None:
    """Totals, the tests that compile most, and the distinct program sets with their users."""
    rows = [json.loads(line) for f in sorted(DIR.glob("events_*.jsonl")) for line in f.read_text().splitlines()]
    progs = [json.loads(line) for f in sorted(DIR.glob("programs_*.jsonl")) for line in f.read_text().splitlines()]
    if not rows:
        raise SystemExit(f"suite_census: nothing recorded under {DIR}; run pytest -p suite_census first")
    per = collections.defaultdict(collections.Counter)
    for test, event, d in rows:
        name = event.rsplit("/", 1)[-1]
        per[test][name] += d
        per[test][name + "#"] += 1
        if name == "backend_compile_duration" and d >= 0.2:
            per[test]["heavy#"] += 1
    total = sum(per.values(), collections.Counter())
    print(f"{len(per)} tests, {total['wall']:.0f} s of test time: tracing {total['jaxpr_trace_duration']:.0f} s, "
          f"lowering {total['jaxpr_to_mlir_module_duration']:.0f} s, XLA {total['backend_compile_duration']:.0f} s "
          f"({total['backend_compile_duration#']} compiles, {total['heavy#']} of them >= 0.2 s; persistent cache "
          f"{total['cache_hits#']} hits, {total['cache_misses#']} misses)")
    print(f"\n{'wall':>6} {'trace':>6} {'lower':>6} {'XLA':>6} {'>=0.2s':>6}  test")
    for test, c in sorted(per.items(), key=lambda kv: -kv[1]["wall"])[:top]:
        print(f"{c['wall']:6.1f} {c['jaxpr_trace_duration']:6.1f} {c['jaxpr_to_mlir_module_duration']:6.1f} "
              f"{c['backend_compile_duration']:6.1f} {c['heavy#']:6d}  {test}")
    sets = collections.defaultdict(list)
    for p in progs:
        sets[(p["config"], p["keys"], p["per_chunk"], p["devices"], p["donate"], p["dtype"])].append(p)
    no_episodes = {(tuple(kv for kv in ast.literal_eval(k[0]) if kv[0] != "episodes"), *k[1:2], *k[3:]) for k in sets}
    print(f"\n{len(progs)} program requests of run, {len(sets)} distinct "
          f"({len(no_episodes)} if episodes and the chunk length made no program of their own)")
    for key, users in sorted(sets.items()):
        print(f"  {key[0]}  keys {key[1]}, {key[2]} block(s) a chunk, {key[3]} device(s), donate {key[4]}, {key[5]}")
        for p in users:
            print(f"      {p['source']:8s} {p['test']}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--top", type=int, default=40, help="tests listed by time")
    parser.add_argument("--clear", action="store_true", help="empty the recording directory instead")
    args = parser.parse_args()
    if args.clear:
        for f in DIR.glob("*.jsonl"):
            f.unlink()
    else:
        report(args.top)
