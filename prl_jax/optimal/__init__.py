"""Optimal open-loop control of the discrete switched problem: ``solve``.

The names load on first use, so ``python -m prl_jax.optimal`` can answer Ctrl-C during
the imports with one line.
"""

_NAMES = {
    "dp": ("ValueGrid", "greedy_rollout", "solve_grid"),
    "schedule": ("forced_rollout", "polish", "probe_planes"),
    "solution": ("Solution",),
    "solver": ("solve", "solve_continuation"),
}
__all__ = [n for names in _NAMES.values() for n in names]


def __getattr__(name):
    import importlib
    for module, names in _NAMES.items():
        if name in names:
            return getattr(importlib.import_module(f"{__name__}.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
