"""What Python's cyclic garbage collector costs a warm sweep and the test session, with
Python's default thresholds against ``prl_jax.collector``'s, interleaved.

    python benchmarks/gc_cost.py                 # a warm sweep (fo RL, 5 seeds x 200 episodes), ~2 min
    python benchmarks/gc_cost.py --tests         # and the fast lane, ~8 min

The sweep: each line is a fresh ``python -m prl_jax.sweep`` process on one warm cache (its
programs from prl_jax's program cache), with the collector as the command line sets it or
left at Python's defaults; the child times every collection (``gc.callbacks``) and reports
the seconds and the count per generation, and the wall time outside its run.

The tests (``--tests``): ``pytest -m 'not slow'`` as configured, against the same lane with
what the session changed put back (Python's thresholds, no freeze after collection, five
collections at the end of the session, the hypothesis and pytest-benchmark plugins where
they are installed). A plugin in each worker times its collections and the end of the
session: the seconds from the last test to the controller's end.
"""

from __future__ import annotations

import argparse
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

# run in the child: time each collection, then run the sweep's command line
_SWEEP_CHILD = """
import gc, json, os, runpy, sys, time
spent, counts, t = [0.0] * 3, [0] * 3, [0.0]
def heard(phase, info):
    if phase == "start":
        t[0] = time.perf_counter()
    else:
        spent[info["generation"]] += time.perf_counter() - t[0]
        counts[info["generation"]] += 1
gc.callbacks.append(heard)
if sys.argv[1] == "default":  # Python's thresholds: the command line does not set them
    import prl_jax.collector
    prl_jax.collector.tune = lambda: None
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
_PLUGIN = '''
import gc, json, os, time
import pytest
OUT = os.environ["GC_COST_OUT"]
spent, counts, t = [0.0] * 3, [0] * 3, [0.0]
def heard(phase, info):
    if phase == "start":
        t[0] = time.perf_counter()
    else:
        spent[info["generation"]] += time.perf_counter() - t[0]
        counts[info["generation"]] += 1
gc.callbacks.append(heard)
last = [0.0]
if os.environ.get("GC_COST_MODE") == "before":
    @pytest.hookimpl(trylast=True)
    def pytest_configure(config):
        gc.set_threshold(700, 10, 10)
        from _pytest.unraisableexception import gc_collect_iterations_key
        config.stash[gc_collect_iterations_key] = 5
    @pytest.hookimpl(trylast=True)
    def pytest_collection_finish(session):
        gc.unfreeze()
def pytest_runtest_logreport(report):
    if report.when == "teardown":
        last[0] = time.time()
def pytest_unconfigure(config):
    who = os.environ.get("PYTEST_XDIST_WORKER", "controller")
    with open(os.path.join(OUT, who + ".json"), "w") as f:
        json.dump({"seconds": spent, "counts": counts, "last_test": last[0], "end": time.time()}, f)
'''


def sweep_rows(repeat: int) -> dict[str, list[dict]]:
    env = {**os.environ, "PRL_JAX_CACHE": tempfile.mkdtemp(prefix="gc_cost_cache_")}
    argv = ["--plant", "fo", "--actor", "rl", "--seeds", "5", "--episodes", "200", "--no-figures"]
    rows = {"default": [], "prl_jax": []}
    with tempfile.TemporaryDirectory() as d:
        child = Path(d) / "gc_cost_child.py"
        child.write_text(_SWEEP_CHILD)
        for i in range(repeat + 1):  # the first call fills the cache and is not counted
            for mode in rows:
                t0 = time.perf_counter()
                done = subprocess.run([sys.executable, str(child), mode, *argv, "--out", f"{d}/out{i}{mode}"],
                                      env=env, capture_output=True, text=True, cwd=d)
                wall = time.perf_counter() - t0
                if done.returncode:
                    raise SystemExit(f"the sweep failed:\n{done.stderr[-2000:]}")
                gc_line = next(l for l in done.stderr.splitlines() if l.startswith("GC "))
                run_s = float(done.stderr.split(", run ")[-1].split(" s")[0])
                if i:
                    rows[mode].append({**json.loads(gc_line[3:]), "rest": wall - run_s})
    return rows


def _children_cpu() -> float:
    """User and system seconds of the finished child processes, theirs included."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def test_rows(repeat: int) -> dict[str, list[dict]]:
    rows = {"before": [], "now": []}
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "gc_cost_plugin.py").write_text(_PLUGIN)
        for _ in range(repeat):
            for mode in rows:
                out = Path(tempfile.mkdtemp(dir=d))
                env = {**os.environ, "GC_COST_OUT": str(out), "GC_COST_MODE": mode,
                       "PYTHONPATH": os.pathsep.join([d, os.environ.get("PYTHONPATH", "")])}
                extra = ["-p", "hypothesispytest", "-p", "benchmark"] if mode == "before" else []
                t0, cpu0 = time.time(), _children_cpu()
                done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "gc_cost_plugin",
                                       "-p", "no:cacheprovider", *extra], cwd=ROOT, env=env, capture_output=True,
                                      text=True)
                end, cpu = time.time(), _children_cpu() - cpu0
                if done.returncode:
                    raise SystemExit(f"the fast lane failed ({mode}):\n{done.stdout[-3000:]}")
                workers = [json.loads(p.read_text()) for p in out.glob("gw*.json")]
                rows[mode].append({"wall": end - t0, "cpu": cpu, "gc": max(sum(w["seconds"]) for w in workers),
                                   "full": max(w["counts"][2] for w in workers),
                                   "tail": end - max(w["last_test"] for w in workers)})
    return rows


def sweep_table(repeat: int) -> None:
    print("a warm sweep, fo RL, 5 seeds x 200 episodes, a fresh process each:")
    print(f"  {'collector':<36}{'collecting':>11}{'full (gen 2)':>14}{'gen 0 / 1':>12}{'rest':>8}")
    for mode, rows in sweep_rows(repeat).items():
        med = lambda f: statistics.median(f(r) for r in rows)
        label = "Python's defaults" if mode == "default" else f"prl_jax.collector {tuple(rows[0]['threshold'])}"
        print(f"  {label:<36}{med(lambda r: sum(r['seconds'])):>10.2f}s{med(lambda r: r['seconds'][2]):>9.2f}s"
              f" x{med(lambda r: r['counts'][2]):<3.0f}{med(lambda r: r['counts'][0]):>7.0f} / "
              f"{med(lambda r: r['counts'][1]):<3.0f}{med(lambda r: r['rest']):>7.2f}s")


def tests_table(repeat: int) -> None:
    print("the fast lane (pytest -m 'not slow'), each way in turn; per worker, the busier one:")
    print(f"  {'session':<36}{'wall':>8}{'CPU':>8}{'collecting':>12}{'full':>6}{'last test to end':>18}")
    for mode, rows in test_rows(repeat).items():
        label = "as before" if mode == "before" else "as configured"
        walls = " / ".join(f"{r['wall']:.1f}" for r in rows)  # in the order they ran
        med = lambda k: statistics.median(r[k] for r in rows)
        print(f"  {label:<36}{med('wall'):>7.1f}s{med('cpu'):>7.1f}s{med('gc'):>11.2f}s{med('full'):>6.0f}"
              f"{med('tail'):>17.2f}s   (walls {walls})")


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
