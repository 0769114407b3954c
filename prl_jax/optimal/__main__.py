"""``python -m prl_jax.optimal PLANT [PLANT ...] [--dt DT] [--json PATH] [-v]``

Prints the discrete optimum C* (forward Euler, u held over each step, u in the box), its
switching times, the method that won and how many starts agreed, for registered plants
or ``package.module:attribute`` paths. ``--dt`` finer than the plant's own step solves at
the plant's step first and continues from that solution (``solve_continuation``); a
coarser or equal one is solved directly. Every argument is checked before the first
solve (exit code 2 and one line); Ctrl-C ends with exit code 130.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from ..errors import first_line


def _describe(sol, region_names) -> str:
    names = lambda q: region_names[q] if q < len(region_names) else f"R{q + 1}"
    lines = [f"plant {sol.plant}: dt = {sol.dt:g}, C* = {sol.cost:.6f}  (J* = {sol.J:.6f}; "
             f"float64 replay {sol.cost64:.6f})",
             f"  method: {sol.method}; {sol.n_agree} of {sol.n_starts} starts agree; "
             f"margin {sol.margin:.1e}; {sol.seconds:.1f} s"]
    if sol.switch_times:
        lines.append("  switches (t: from -> to):")
        lines += [f"    {t:.4f}: {names(a)} -> {names(b)}" for t, a, b in sol.switch_times]
    else:
        lines.append(f"  no switch (stays in {names(int(sol.modes[0]))})")
    return "\n".join(lines)


def _dt(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _json_problem(path: Path) -> str | None:
    """Why ``--json`` cannot be written (None if it can): checked before the first solve."""
    if path.is_dir():
        return f"--json {path}: is a directory"
    if not path.parent.exists():
        return f"--json {path}: the directory {path.parent} does not exist"
    if not path.parent.is_dir():
        return f"--json {path}: {path.parent} is not a directory"
    if not os.access(path.parent, os.W_OK):
        return f"--json {path}: {path.parent} is not writable"
    return None


class _Parser(argparse.ArgumentParser):
    """Errors as one line and exit code 2 (``--help`` shows the usage)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv=None) -> int:
    ap = _Parser(prog="python -m prl_jax.optimal", description=__doc__.split("\n\n")[1])
    ap.add_argument("plants", nargs="+", help="registered name (fo, ex1, mr, spring, ...) or module:attr")
    ap.add_argument("--dt", type=_dt, default=None, help="Euler step (default: the plant's)")
    ap.add_argument("--json", default=None, help="write the solutions (Solution.to_dict) here")
    ap.add_argument("--seed", type=_seed, default=0)
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    if args.json and (problem := _json_problem(Path(args.json))):
        ap.error(problem)
    from ..compilation_cache import cache_dir
    from ..systems import make, require_ok
    from .solver import check_size, solve, solve_continuation

    plants = {}
    for name in args.plants:  # every plant and dt is checked before the first solve
        try:
            system, params = make(name)
            if args.dt is not None:
                check_size(system.replace(dt=args.dt))  # validates: t_f must be a multiple of dt
            require_ok(system, params, cache_dir())  # a broken plant: one line, before any solve
        except (ValueError, TypeError) as e:
            ap.error(first_line(e))
        plants[name] = (system, params)
    out = {}
    for name, (system, params) in plants.items():
        if args.dt is None or abs(args.dt - system.dt) < 1e-12:
            sol = solve(system, params, seed=args.seed, verbose=args.verbose)
        elif args.dt < system.dt:
            sol = solve_continuation(system, params, (system.dt, args.dt), seed=args.seed,
                                     verbose=args.verbose)[-1]
        else:
            sol = solve(system.replace(dt=args.dt), params, seed=args.seed, verbose=args.verbose)
        print(_describe(sol, system.region_names), flush=True)
        out[name] = sol.to_dict()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, allow_nan=False)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    from .. import gc_tuning
    from ..interrupt import run_main
    gc_tuning.tune()  # before JAX's imports: this process is the solver's own
    run_main(lambda: main)
