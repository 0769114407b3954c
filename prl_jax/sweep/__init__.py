"""``python -m prl_jax.sweep``: multi-seed sweeps that reproduce the paper's Fig. 3.

This package's import is light (its names load on first use), so the command line can
answer Ctrl-C during the imports with one line. ``cli`` holds the command line and
``runner`` the execution: grouping into compiled programs, progress, records, outputs.
"""

_NAMES = {
    "cli": ("main", "build_parser", "sweep_from_args", "FIELD_FLAGS", "out_dir_problem"),
    "runner": ("Group", "group_runs", "shape_key", "run_key", "group_record", "launch_group",
               "run_groups", "device_slots", "launch_order", "job_slot", "refine_record",
               "reference_optima", "assemble", "Progress", "estimate_bytes"),
}


def __getattr__(name):
    import importlib
    for module, names in _NAMES.items():
        if name in names or name == module:
            mod = importlib.import_module(f"{__name__}.{module}")
            return mod if name == module else getattr(mod, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([n for names in _NAMES.values() for n in names] + list(_NAMES))
