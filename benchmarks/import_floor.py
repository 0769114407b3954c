"""What importing costs every prl_jax process, layer by layer, in fresh interpreters:
numpy, ml_dtypes on top of numpy, jax, jax with its CPU backend started, the sweep's
CLI, and jaxlib's LAPACK set-up on top of it (it imports scipy.linalg). ml_dtypes is
jax's own dependency; 0.7.0 spends about 0.4 s of each import adding its ufunc loops
(numpy's ``PyUFunc_AddLoop`` searches the loops already added, once per new one), so
prl_jax requires ``ml_dtypes<0.7`` (pyproject.toml). ``--compare DIR`` times the same
layers again with DIR first on ``sys.path`` (a ``pip install --target DIR
ml_dtypes==0.7.0``), in the same run, interleaved.

    python benchmarks/import_floor.py
    pip install --no-deps --target /tmp/mld7 ml_dtypes==0.7.0
    python benchmarks/import_floor.py --compare /tmp/mld7
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np

LAYERS = {
    "numpy": "import numpy",
    "ml_dtypes (after numpy)": "import numpy, time; t = time.perf_counter(); import ml_dtypes; "
                               "print(time.perf_counter() - t)",
    "jax": "import jax",
    "jax + CPU backend": "import jax; jax.devices()",
    "prl_jax.sweep.cli": "import prl_jax.sweep.cli",
    # what jax.export's set-up of LAPACK adds to a process that lowers an exported program
    # (scipy.linalg, for the kernels' function pointers); prl_jax skips it for programs
    # that call no LAPACK kernel (program_cache._lapack_left_alone)
    "LAPACK set-up (after the CLI)": "import prl_jax.sweep.cli, time; from jax._src.lax import linalg; "
                                     "t = time.perf_counter(); linalg.initialize_lapack(); "
                                     "print(time.perf_counter() - t)",
}
_TIMED = ("import time; _t = time.perf_counter()\n{body}\n"
          "print(time.perf_counter() - _t)")


def _env(path: str | None) -> dict:
    """This process's environment, with ``path`` first on PYTHONPATH when given."""
    env = dict(os.environ)
    if path:
        env["PYTHONPATH"] = os.pathsep.join([path, *filter(None, [env.get("PYTHONPATH")])])
    return env


def seconds(code: str, path: str | None) -> float:
    """Seconds ``code`` takes in a fresh interpreter (its own figure, where it prints one)."""
    env = _env(path)
    body = code if "perf_counter" in code else _TIMED.format(body=code)
    done = subprocess.run([sys.executable, "-c", body], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{code!r} failed:\n{done.stderr[-2000:]}")
    return float(done.stdout.split()[-1])


def version(path: str | None) -> str:
    return subprocess.run([sys.executable, "-c", "import ml_dtypes; print(ml_dtypes.__version__)"], env=_env(path),
                          capture_output=True, text=True).stdout.strip()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--compare", default=None, help="a directory with another ml_dtypes, put first on sys.path")
    args = p.parse_args()
    paths = {f"ml_dtypes {version(None)} (installed)": None}
    if args.compare:
        paths[f"ml_dtypes {version(args.compare)} ({args.compare})"] = args.compare
    times = {label: {layer: [] for layer in LAYERS} for label in paths}
    for _ in range(args.repeat):  # interleaved, so a slower minute costs both columns alike
        for label, path in paths.items():
            for layer, code in LAYERS.items():
                times[label][layer].append(seconds(code, path))
    labels = list(paths)
    print(f"import time in a fresh interpreter (measured inside it), median of {args.repeat}")
    print(f"  {'layer':30s}" + "".join(f" {label[:34]:>36s}" for label in labels))
    for layer in LAYERS:
        print(f"  {layer:30s}" + "".join(f" {np.median(times[label][layer]):35.3f}s" for label in labels)
              + f"   (range {min(times[labels[0]][layer]):.3f}-{max(times[labels[0]][layer]):.3f} s)")


if __name__ == "__main__":
    main()
