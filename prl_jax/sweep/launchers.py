"""Sending a sweep's groups to a cluster engine: one job per group on a shared ``--out``.

``local`` (the default) trains in this process on its device slots. ``submitit`` (SLURM,
or submitit's local executor with ``--launcher-opt cluster=local``) and ``ray`` (a local
instance, or ``--launcher-opt address=...``) run each group as a job. A job is this same
command with ``--group N --launcher local``: it plans the sweep as the submitting process
did, finds ``sweep.json`` and the reference optimum that process wrote, claims its group
(``claims``), trains it and writes its record atomically -- so a rerun, a second
launcher or a local sweep on the same ``--out`` skips finished groups and never trains
one twice at the same time. The submitting process assembles the summary once the jobs
are done (``--assemble`` does it alone, from any process).

Both engines are optional extras (``pip install -e ".[launchers]"``).
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

from ..errors import said

LAUNCHERS = ("local", "submitit", "ray")


def job_argv(argv: list[str], out_dir: Path, index: int) -> list[str]:
    """The command line of the job that trains group ``index`` (later flags win)."""
    return [*argv, "--out", str(Path(out_dir).resolve()), "--launcher", "local", "--group", str(index),
            "--no-figures"]


def run_group_job(argv: list[str], cwd: str, env: dict[str, str]) -> int:
    """A job's body: the sweep command for one group, in the submitting process's working
    directory and ``sys.path`` entry (user modules) and with its device count. Returns
    the command's exit code."""
    os.chdir(cwd)
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    os.environ.update(env)
    from .cli import main
    try:
        return main(argv)
    except SystemExit as e:  # the command's own refusals (exit code 2)
        return e.code if isinstance(e.code, int) else 1


def _job_env() -> dict[str, str]:
    """What a job must see as this process does: the device count and the caches."""
    import jax
    env = {"PRL_JAX_HOST_DEVICES": str(len(jax.devices()))}
    for name in ("PRL_JAX_CACHE", "XLA_FLAGS"):
        if name in os.environ:
            env[name] = os.environ[name]
    return env


def require(name: str) -> None:
    """One line, before any work, when the engine of ``--launcher name`` is not installed."""
    if name == "local":
        return
    import importlib.util
    if importlib.util.find_spec(name) is None:
        raise ValueError(f"--launcher {name}: the {name} package is not installed "
                         f"(pip install -e \".[launchers]\")")


def launch(name: str, argv: list[str], indices: list[int], labels: list[str], out_dir: Path, opts: dict,
           log: Callable[[str], None]) -> dict[int, int]:
    """Run group ``indices`` as jobs of engine ``name``; wait for them; ``{index: exit code}``
    (a job that could not run at all counts as exit code 1, with one line saying why)."""
    args = [(job_argv(argv, out_dir, i), os.getcwd(), _job_env()) for i in indices]
    if name == "submitit":
        return _submitit(args, indices, labels, out_dir, dict(opts), log)
    if name == "ray":
        return _ray(args, indices, labels, dict(opts), log)
    raise ValueError(f"--launcher {name!r}: one of {', '.join(LAUNCHERS)}")


def _submitit(args, indices, labels, out_dir, opts, log) -> dict[int, int]:
    import submitit
    folder = Path(out_dir) / "launcher" / "submitit"
    executor = submitit.AutoExecutor(folder=folder, cluster=opts.pop("cluster", None))
    executor.update_parameters(**{"timeout_min": 24 * 60, "name": "prl_jax", **opts})
    jobs = [executor.submit(run_group_job, *a) for a in args]
    log(f"submitit ({executor.cluster}): {len(jobs)} job(s) submitted, logs in {folder}")
    codes = {}
    for i, label, job in zip(indices, labels, jobs):
        try:
            codes[i] = job.result()
        except Exception as e:  # a job that died (killed, pre-empted, out of time)
            log(f"group {label}: job {job.job_id} failed ({said(e)}); "
                f"its log is in {folder}")
            codes[i] = 1
        else:
            log(f"group {label}: job {job.job_id} ended with exit code {codes[i]}")
    return codes


def _ray(args, indices, labels, opts, log) -> dict[int, int]:
    import ray
    address = opts.pop("address", None)
    per_job = opts.pop("num_cpus", 1)
    started = not ray.is_initialized()
    if started:
        with warnings.catch_warnings():  # Ray starts its processes by fork + exec, which JAX warns of
            warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
            ray.init(address=address, include_dashboard=False, log_to_driver=False, **opts)
    try:
        remote = ray.remote(num_cpus=per_job, max_retries=0)(run_group_job)
        refs = [remote.remote(*a) for a in args]
        log(f"ray: {len(refs)} job(s) submitted")
        codes = {}
        for i, label, ref in zip(indices, labels, refs):
            try:
                codes[i] = ray.get(ref)
            except Exception as e:
                log(f"group {label}: ray job failed ({said(e)})")
                codes[i] = 1
            else:
                log(f"group {label}: ray job ended with exit code {codes[i]}")
        return codes
    finally:
        if started:
            ray.shutdown()
