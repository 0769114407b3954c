"""The package's layout: imports point one way (no circle, lazy imports included, but for
two by design), and names that moved keep their old import path."""

import ast
from pathlib import Path

import prl_jax

ROOT = Path(prl_jax.__file__).parent
#: circles that exist by design, through imports inside functions: the rules package
#: names its built-in rules (loaded when first asked for), and a launcher's job calls
#: the sweep's main
BY_DESIGN = {frozenset({"prl_jax.rules", "prl_jax.rules.ddpg"}), frozenset({"prl_jax.rules", "prl_jax.rules.td3"}),
             frozenset({"prl_jax.rules", "prl_jax.rules.sac"}), frozenset({"prl_jax.sweep.cli", "prl_jax.sweep.launchers"})}


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = ("prl_jax",) + path.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, modules, lazy: bool) -> set[str]:
    """The package modules ``name`` imports: at module level, or anywhere with ``lazy``
    (never under ``if TYPE_CHECKING``)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]

    def walk(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            yield child
            if lazy:
                yield from walk(child)

    out = set()
    for node in walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(node.level - 1):
                base = base.rsplit(".", 1)[0]
            module = (f"{base}.{node.module}" if node.module else base) if node.level else node.module
            out |= {f"{module}.{a.name}" if f"{module}.{a.name}" in modules else module for a in node.names}
    return {m for m in out if m in modules and m != name}


def _circles(lazy: bool) -> set[frozenset]:
    modules = _modules()
    graph = {m: _imports(m, p, modules, lazy) for m, p in modules.items()}
    found = set()

    def visit(start, node, path):
        for nxt in graph[node]:
            if nxt == start:
                found.add(frozenset(path))
            elif nxt not in path and len(path) < 6:
                visit(start, nxt, path + [nxt])

    for m in graph:
        visit(m, m, [m])
    return found


def test_module_level_imports_have_no_circle():
    assert _circles(lazy=False) == set()


def test_lazy_imports_close_no_circle_but_the_designed_ones():
    extra = {c for c in _circles(lazy=True) if not any(c <= d or d <= c for d in BY_DESIGN)
             and not all(m.startswith("prl_jax.rules") for m in c)}
    assert extra == set(), sorted(map(sorted, extra))
    # the two the platform issue named are gone
    assert not any({"prl_jax.config", "prl_jax.options"} <= c or {"prl_jax.systems.core", "prl_jax.systems.env"} <= c
                   for c in _circles(lazy=True))


def test_moved_names_keep_their_old_import_path():
    from prl_jax import compilation_cache, execution, records, train
    assert train.run is execution.run and train.RunResult is execution.RunResult
    assert train.load_policy is records.load_policy and train.cache_dir is compilation_cache.cache_dir
    assert "run" not in vars(train)  # the trainer module holds the pure program only


def test_importing_the_package_compiles_nothing():
    """No module of prl_jax computes with JAX when imported (a constant built with ``jnp`` at
    module level compiles small programs in every process that imports it: the solver's
    probe ray did, 0.24 s of every sweep's reference step). Compiles that a third-party
    package makes at its own import (gymnax does) are not prl_jax's; extras that are not
    installed and the command-line entry points are left out."""
    import os
    import subprocess
    import sys
    names = sorted(n for n in _modules() if not n.endswith("__main__"))
    probe = ("import importlib, os, sys, traceback\nimport jax\nimport prl_jax\n"
             "root, jax_root = os.path.dirname(prl_jax.__file__), os.path.dirname(jax.__file__)\nseen = []\n"
             "def heard(event, seconds, **kw):\n"
             "    if event.endswith('backend_compile_duration'):\n"
             "        code = [f.filename for f in traceback.extract_stack()[:-1]\n"
             "                if not f.filename.startswith(('<', jax_root))]\n"
             "        if code and code[-1].startswith(root):\n"
             "            seen.append(code[-1])\n"
             "jax.monitoring.register_event_duration_secs_listener(heard)\n"
             "for name in sys.argv[1:]:\n    try:\n        importlib.import_module(name)\n"
             "    except ModuleNotFoundError as e:  # an extra that is not installed, not prl_jax's own\n"
             "        if (e.name or '').startswith('prl_jax'):\n            raise\n"
             "print(gc.get_threshold() == python_set)\nprint(sorted(set(seen)))\n")
    # as Python sets the collector, before any import of the probe's
    probe = "import gc\npython_set = gc.get_threshold()\n" + probe
    done = subprocess.run([sys.executable, "-c", probe, *names], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("\n") == 2, done.stdout  # nothing printed while importing
    collector_left, compiled = done.stdout.splitlines()
    assert compiled == "[]", f"importing these compiled programs: {compiled}"
    assert collector_left == "True"  # and a user's garbage collector is left as Python set it


def test_the_sweeps_own_process_imports_its_command_line_without_a_full_garbage_collection():
    """``python -m prl_jax.sweep`` sets Python's collector before JAX's imports
    (``prl_jax.gc_tuning``): at Python's thresholds, importing the command line walks every
    object of the process twice (``benchmarks/gc_cost.py``). Counted when the command line
    is imported, before it runs (here it answers ``--help``)."""
    import os
    import subprocess
    import sys

    from prl_jax import gc_tuning
    probe = ("import gc, runpy, sys\nimport prl_jax.interrupt as interrupt\n"
             "python_set, real = gc.get_threshold(), interrupt.run_main\n"
             "def loaded(load):\n    main = load()\n"
             "    print('gc', *python_set, '|', *gc.get_threshold(), '|', gc.get_stats()[-1]['collections'],\n"
             "          file=sys.stderr)\n"
             "    return main\n"
             "interrupt.run_main = lambda load: real(lambda: loaded(load))\n"
             "sys.argv = ['prl_jax.sweep', '--help']\n"
             "runpy.run_module('prl_jax.sweep', run_name='__main__', alter_sys=True)\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert "--plant" in done.stdout  # the command line was imported and answered
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("gc ")]
    python_set, tuned, full = (tuple(map(int, part.split())) for part in line[3:].split("|"))
    assert tuned == (gc_tuning.YOUNG_THRESHOLD, *python_set[1:])
    if python_set[2]:  # an oldest generation collected by its own threshold (an incremental collector reads 0)
        assert full == (0,), line
