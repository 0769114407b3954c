"""What Python's cyclic garbage collector costs a warm sweep and the test session, with
Python's default thresholds against ``prl_jax.gc_tuning``'s, interleaved (the order
alternates each repeat).

    python benchmarks/gc_cost.py                 # a warm sweep (fo RL, 5 seeds x 200 episodes), ~1.5 min
    python benchmarks/gc_cost.py --tests         # and the fast lane, ~13 min (--repeat 2: ~9)

The sweep: each line is a fresh ``python -m prl_jax.sweep`` process (prl_jax from this
checkout) on one warm cache (its programs from prl_jax's program cache, no reference
solve), with the collector as the command line sets it or left at Python's defaults; the
child times every collection (``gc.callbacks``) and reports the seconds and the count per
generation, and the wall time outside its run (``run_s`` from the group's record).

The tests (``--tests``): ``pytest -m 'not slow'`` as configured, against the same lane with
what the session changed put back (Python's thresholds, no freeze after collection, five
collections at the end of the session, the hypothesis and pytest-benchmark plugins where
they are installed). A plugin in each worker times its collections up to the end of its
session (pytest's collections at the very end, and JAX's atexit handler, come after it),
and the wall from the last test to the controller's exit; the CPU seconds and the largest
resident set of the process tree come from ``getrusage``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the seconds and the count of each generation's collections, in the process it runs in
_TIMER = """
import gc, time
spent, counts, t = [0.0] * 3, [0] * 3, [0.0]
def heard(phase, info):
    if phase == "start":
        t[0] = time.perf_counter()
    else:
        spent[info["generation"]] += time.perf_counter() - t[0]
        counts[info["generation"]] += 1
gc.callbacks.append(heard)
"""

# run in the child: time each collection, then run the sweep's command line
_SWEEP_CHILD = _TIMER + """
import json, os, runpy, sys
if sys.argv[1] == "default":  # Python's thresholds: the command line does not set them
    import prl_jax.gc_tuning
    prl_jax.gc_tuning.tune = lambda: None
real_exit = os._exit
def leave(code):  # the command line leaves with os._exit, after its atexit handlers
    print("GC " + json.dumps({"seconds": spent, "counts": counts, "threshold": gc.get_threshold()}), file=sys.stderr)
    sys.stderr.flush()
    real_exit(code)
os._exit = leave
sys.argv = ["prl_jax.sweep", *sys.argv[2:]]
runpy.run_module("prl_jax.sweep", run_name="__main__", alter_sys=True)
"""

# a pytest plugin, in the controller and each worker: collections and the session's end
_PLUGIN = _TIMER + '''
import json, os
import pytest
OUT = os.environ["GC_COST_OUT"]
last = [0.0]
DEFAULT = gc.get_threshold()  # imported before the conftest tunes the collector
if os.environ.get("GC_COST_MODE") == "before":
    @pytest.hookimpl(trylast=True)
    def pytest_configure(config):  # before the test modules import JAX
        gc.set_threshold(*DEFAULT)
    @pytest.hookimpl(trylast=True)
    def pytest_collection_finish(session):
        gc.unfreeze()
    def pytest_sessionfinish(session):  # after every configure hook, before pytest's own passes
        try:
            from _pytest.unraisableexception import gc_collect_iterations_key
            session.config.stash[gc_collect_iterations_key] = 5
        except ImportError:
            pass
def pytest_runtest_logreport(report):
    if report.when == "teardown":
        last[0] = time.time()
def pytest_unconfigure(config):
    import resource
    who = os.environ.get("PYTEST_XDIST_WORKER", "controller")
    with open(os.path.join(OUT, who + ".json"), "w") as f:
        json.dump({"seconds": spent, "counts": counts, "last_test": last[0], "end": time.time(),
                   "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}, f)
'''


def _in_turn(modes: tuple[str, ...], i: int) -> tuple[str, ...]:
    """The modes in the order of repeat ``i``: alternating, so that a drift of the machine
    falls on both."""
    return modes if i % 2 == 0 else modes[::-1]


def sweep_rows(repeat: int) -> dict[str, list[dict]]:
    argv = ["--plant", "fo", "--actor", "rl", "--seeds", "5", "--episodes", "200", "--no-reference",
            "--no-figures", "--quiet"]
    rows = {"default": [], "prl_jax": []}
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "PRL_JAX_CACHE": f"{d}/cache",
               "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        child = Path(d) / "gc_cost_child.py"
        child.write_text(_SWEEP_CHILD)
        for i in range(repeat + 1):  # the first call fills the cache and is not counted
            for mode in _in_turn(tuple(rows), i):
                out = Path(d) / f"out{i}{mode}"
                t0 = time.perf_counter()
                done = subprocess.run([sys.executable, str(child), mode, *argv, "--out", str(out)],
                                      env=env, capture_output=True, text=True, cwd=d)
                wall = time.perf_counter() - t0
                gc_lines = [line for line in done.stderr.splitlines() if line.startswith("GC ")]
                if done.returncode or not gc_lines:
                    raise SystemExit(f"the sweep failed or did not report its collections:\n{done.stderr[-2000:]}")
                (group,) = [json.loads(f.read_text()) for f in (out / "groups").glob("*.json")]
                if i:
                    rows[mode].append({**json.loads(gc_lines[-1][3:]), "rest": wall - group["run_s"]})
    return rows


def _children_cpu() -> float:
    """User and system seconds of the finished child processes, theirs included."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def lane_rows(repeat: int) -> dict[str, list[dict]]:
    rows = {"before": [], "now": []}
    installed = {ep.name for ep in importlib.metadata.entry_points(group="pytest11")}
    unblocked = [a for name in ("hypothesispytest", "benchmark") if name in installed for a in ("-p", name)]
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "gc_cost_plugin.py").write_text(_PLUGIN)
        for i in range(repeat):
            for mode in _in_turn(tuple(rows), i):
                out = Path(tempfile.mkdtemp(dir=d))
                env = {**os.environ, "GC_COST_OUT": str(out), "GC_COST_MODE": mode,
                       "PYTHONPATH": os.pathsep.join([d, str(ROOT), os.environ.get("PYTHONPATH", "")])}
                extra = unblocked if mode == "before" else []
                t0, cpu0 = time.time(), _children_cpu()
                done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "gc_cost_plugin",
                                       "-p", "no:cacheprovider", *extra], cwd=ROOT, env=env, capture_output=True,
                                      text=True)
                end, cpu = time.time(), _children_cpu() - cpu0
                if done.returncode:
                    raise SystemExit(f"the fast lane failed ({mode}):\n{done.stdout[-3000:]}")
                workers = [json.loads(p.read_text()) for p in out.glob("gw*.json")]
                rows[mode].append({"order": i, "wall": end - t0, "cpu": cpu, "gc": max(sum(w["seconds"]) for w in workers),
                                   "full": max(w["counts"][2] for w in workers),
                                   "peak": max(w["peak_kb"] for w in workers) / 1e6,
                                   "tail": end - max(w["last_test"] for w in workers)})
    return rows


def sweep_table(repeat: int) -> None:
    print("a warm sweep, fo RL, 5 seeds x 200 episodes, a fresh process each:")
    print(f"  {'collector':<36}{'collecting':>11}{'full (gen 2)':>14}{'gen 0 / 1':>12}{'rest':>8}")
    for mode, rows in sweep_rows(repeat).items():
        med = lambda f: statistics.median(f(r) for r in rows)
        label = "Python's defaults" if mode == "default" else f"prl_jax.gc_tuning {tuple(rows[0]['threshold'])}"
        print(f"  {label:<36}{med(lambda r: sum(r['seconds'])):>10.2f}s{med(lambda r: r['seconds'][2]):>9.2f}s"
              f" x{med(lambda r: r['counts'][2]):<3.0f}{med(lambda r: r['counts'][0]):>7.0f} / "
              f"{med(lambda r: r['counts'][1]):<3.0f}{med(lambda r: r['rest']):>7.2f}s")


def tests_table(repeat: int) -> None:
    print("the fast lane (pytest -m 'not slow'), each way in turn; per worker, the busier one:")
    print(f"  {'session':<16}{'wall':>8}{'CPU':>8}{'collecting':>12}{'full':>6}{'last test to end':>18}"
          f"{'worker RSS':>12}   walls (1st, 2nd: which of the pair ran first)")
    for mode, rows in lane_rows(repeat).items():
        label = "as before" if mode == "before" else "as configured"
        walls = " / ".join(f"{r['wall']:.1f} ({'1st' if (r['order'] % 2 == 0) == (mode == 'before') else '2nd'})"
                           for r in rows)
        med = lambda k: statistics.median(r[k] for r in rows)
        print(f"  {label:<16}{med('wall'):>7.1f}s{med('cpu'):>7.1f}s{med('gc'):>11.2f}s{med('full'):>6.0f}"
              f"{med('tail'):>17.2f}s{max(r['peak'] for r in rows):>9.2f} GB   {walls}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="interleaved calls of each (default 3)")
    p.add_argument("--tests", action="store_true", help="also the fast lane, --repeat times each way")
    p.add_argument("--no-sweep", action="store_true", help="leave the sweep out (with --tests)")
    args = p.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cores; medians of {args.repeat} interleaved calls")
    if not args.no_sweep:
        sweep_table(args.repeat)
    if args.tests:
        tests_table(args.repeat)


if __name__ == "__main__":
    main()
