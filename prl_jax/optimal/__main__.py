"""``python -m prl_jax.optimal PLANT [PLANT ...] [--dt DT] [--json PATH] [-v]``

Prints the discrete optimum C* (SPEC §1), its switching times, the method that won and
how many starts agreed, for registered plants or ``package.module:attribute`` paths.
``--dt`` finer than the plant's own step solves at the plant's step first and continues
from that solution (``solve_continuation``); a coarser or equal one is solved directly.
"""

from __future__ import annotations

import argparse
import json
import sys

from ..systems import make
from .solver import solve, solve_continuation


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m prl_jax.optimal", description=__doc__.split("\n\n")[1])
    ap.add_argument("plants", nargs="+", help="registered name (fo, ex1, mr, spring, ...) or module:attr")
    ap.add_argument("--dt", type=float, default=None, help="Euler step (default: the plant's)")
    ap.add_argument("--json", default=None, help="write the solutions (Solution.to_dict) here")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    out = {}
    for name in args.plants:
        try:
            system, params = make(name)
        except (ValueError, TypeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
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
            json.dump(out, fh)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
