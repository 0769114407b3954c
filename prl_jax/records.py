"""The record of one run in a sweep: its keys (``RunRecord``), and the policy it names.

The runner writes one ``RunRecord`` per (config, seed) into a group file; ``results``
adds the gaps and assembles ``results.json``, ``curves.csv`` and ``summary.md`` from
them; the figures and the experiments read them. ``load_policy`` rebuilds a record's
trainer and trained parameters from a sweep directory. Records are JSON: plain dicts
whose keys this type declares (``total=False``: a record written by an older version may
lack the newer keys, and readers use ``.get`` for those).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypedDict


class RunRecord(TypedDict, total=False):
    """One run of a sweep, as the runner writes it (``sweep.runner.group_record``)."""

    key: list                 # [config JSON, seed]: the run's identity in the sweep
    group: str                # the group id (groups/<id>.json, params/<id>.npz)
    index_in_group: list      # [grid index, seed index] in the group's stacked arrays
    plant: str
    actor: str
    n_choices: int            # sub-policies the actor picks among (1: one policy)
    rule: str
    config_class: str         # "module:Class" of the config
    options: str              # the option set the config is (Config.option_set)
    seed: int
    fingerprint: str          # the plant's, + a user actor's, rule's or metric's source digest
    code: str                 # prl_jax's version + a digest of the code the group ran
    setting: dict             # {a_l, a_hid, bs}
    temperature: float | None  # None for an actor that does not use one
    axes: dict                # the run's point on the sweep's grid, every declared axis
    axis_names: list          # the axes in their declared order
    config: dict              # Config.to_dict()
    train_J: list             # per episode, with exploration noise
    eval: dict                # episodes, C, J, V_pred, the config's own metrics, the rule's block means
    summary_metrics: list     # evaluation keys summary.md shows (prl_jax.evaluation)
    final_cost: float | None
    final_J: float | None
    best_cost: float | None
    best_episode: int
    critic_bias: float | None  # V_pred - C at the end
    switch_times: list
    selector: dict            # regions_visited, subpolicies_used, agreement
    stopped_at: int | None    # the convergence rule stopped learning here
    episodes_run: int
    population: dict | None
    diverged: bool
    diverged_at: int | None
    compile_s: float
    run_s: float
    n_devices: int
    trajectory: dict          # the final policy's states, controls, modes, choices (group files only)
    # added when results.json is assembled (results.with_gaps)
    gap: float | None
    best_gap: float | None
    optimal_cost: float | None
    refined: dict             # with --refine: cost, gap, regions_visited, switch_times, seconds


def load_policy(out_dir, run: RunRecord, kept_best: bool = False) -> tuple[Any, Any, Any]:
    """The trainer of a sweep's run (a record of its ``results.json``) and its trained
    (actor_params, critic_params): ``execution.evaluate(trainer, actor_params)`` replays
    ``run["final_cost"]``. With ``kept_best`` the actor is the one of the run's lowest
    deterministic evaluation, which replays ``run["best_cost"]`` (the critic stays the final one)."""
    import jax
    import numpy as np

    from . import systems
    from .execution import cached_trainer
    from .presets import config_class
    from .results import load_params
    out_dir = Path(out_dir)
    missing = [k for k in ("group", "index_in_group", "config") if k not in run]
    if missing:
        raise ValueError(f"load_policy: the run record has no {missing} (pass a run of "
                         f"{out_dir / 'results.json'})")
    if not out_dir.is_dir():
        raise ValueError(f"load_policy: {out_dir} is not a directory (a sweep's --out)")
    path = out_dir / "params" / f"{run['group']}.npz"
    if not path.is_file():
        raise ValueError(f"load_policy: {path} is missing: {out_dir} does not hold this run's trained "
                         f"parameters (another sweep's run, or params/ was not kept)")
    config = config_class(run.get("config_class")).from_dict(run["config"])
    trained_on = run.get("fingerprint", "").split("+")[0]
    if trained_on and trained_on != systems.fingerprint(*systems.make(config.plant)):
        raise ValueError(f"load_policy: plant {config.plant!r} changed since this run was trained "
                         f"(its fingerprint differs): replaying it would evaluate another plant")
    actor, critic = load_params(path, kept_best=kept_best)
    g, s = run["index_in_group"]
    shape = np.shape(jax.tree.leaves(actor)[0])[:2]
    if not (0 <= g < shape[0] and 0 <= s < shape[1]):
        raise ValueError(f"load_policy: index_in_group {[g, s]} is outside {path}'s {shape[0]} configs x "
                         f"{shape[1]} seeds (a record of another sweep?)")
    pick = lambda tree: jax.tree.map(lambda a: a[g, s], tree)
    return cached_trainer(config), pick(actor), pick(critic)
