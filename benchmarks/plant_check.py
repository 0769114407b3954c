"""What the plant checker (``systems.check``) costs in a fresh process: every function in
one program (what ``check`` does) against a program per function (what it falls back to
where the one program raises, and what it did before).

    python benchmarks/plant_check.py                     # fo, mr, spring, 3 rounds, ~1 min
    python benchmarks/plant_check.py --plants fo --rounds 5
    python benchmarks/plant_check.py --against DIR       # and the checker of another checkout

Each line is a fresh process (JAX's compilation cache off, so every program compiles), the
two ways in turn, round after round, so that the machine's drift spreads over both. Times
are the check alone, the process's imports and the plant's construction apart.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = r"""
import importlib, sys, time
from prl_jax import systems
check_module = importlib.import_module("prl_jax.systems.check")
if sys.argv[2] == "a program per function":
    check_module._all_outputs = lambda *a: None   # each function on its own, as where one raises
system, params = systems.make(sys.argv[1])
t = time.perf_counter()
report = systems.check(system, params)
print(f"{time.perf_counter() - t:.3f} {report.ok} {systems.__file__}")
"""

WAYS = ("one program", "a program per function")
HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # this checkout


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plants", default="fo,mr,spring")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--against", metavar="DIR", help="another checkout of prl_jax: its checker as it is, a third way")
    args = ap.parse_args(argv)
    env = {**os.environ, "PRL_JAX_CACHE": "off"}
    ways = WAYS + ((f"checkout {args.against}",) if args.against else ())
    times: dict = {}
    for r in range(args.rounds):
        for plant in args.plants.split(","):
            for way in ways:
                # run from the checkout it times: ``python -c`` puts the working directory first
                root = args.against if way not in WAYS else HERE
                out = subprocess.run([sys.executable, "-c", CHILD, plant, way], env={**env, "PYTHONPATH": root},
                                     cwd=root, capture_output=True, text=True)
                if out.returncode != 0:
                    last = (out.stderr.strip().splitlines() or [f"exit code {out.returncode}"])[-1]
                    sys.exit(f"{plant}, {way}: {last}")
                seconds, ok, source = out.stdout.split()
                times.setdefault((plant, way), []).append(float(seconds))
                print(f"round {r + 1}  {plant:8s} {way:34s} {float(seconds):6.2f} s  passed: {ok}  ({source})", flush=True)
    print("\nbest / median of each way, and its best as a multiple of one program's best")
    med = lambda t: t[len(t) // 2]
    for plant in args.plants.split(","):
        one = min(times[(plant, WAYS[0])])
        cells = [f"{w}: {min(times[(plant, w)]):.2f} / {med(sorted(times[(plant, w)])):.2f} s"
                 f" ({min(times[(plant, w)]) / one:.2f}x)" for w in ways]
        print(f"{plant:8s} " + "; ".join(cells))


if __name__ == "__main__":
    main()
