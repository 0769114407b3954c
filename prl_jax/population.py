"""Population-based training over the run axis (Jaderberg et al. 2017, "truncation").

The runs of one program (grid x seeds) are the members of a population, each with its
own traced hyperparameters. Every ``Config.population_every`` episodes, at an
evaluation, the members are ranked by their latest deterministic cost C from x0 -- the
model-free signal kept-best already uses, nothing of the optimum -- and

* *exploit*: each of the worst ``population_fraction`` copies the learner (parameters,
  target networks, optimiser states) and the parameter average of a member drawn
  uniformly from the best ``population_fraction``;
* *explore*: it multiplies each of ``population_fields`` by ``population_perturb`` or its
  inverse (a fair coin per field), clipped to the field's declared range.

A member keeps its own replay buffer, random key and kept-best record, so its best
policy is one it evaluated itself. The convergence rule (``Config.patience``) is the
population's: every member stops learning at once when the lowest kept-best cost of any
member has gone ``patience`` episodes without falling by ``patience_tol`` (``converge``),
so no stopped member is ever ranked or copied. Everything here is a pure function of
arrays with the population axis first; ``population_blocks`` puts them between the
trainer's blocks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .config import CONVERGENCE_FIELDS, Config, HParams, field_bounds


class Exploit(NamedTuple):
    """One population step's outcome: who copies whom, and the explored values."""

    source: jax.Array   # (P,) int32: the member whose learner each member now holds (itself if kept)
    hp: HParams          # the traced values after explore


def select(key: jax.Array, costs: jax.Array, n_members: int, fraction: float) -> jax.Array:
    """Truncation selection: the source member of each of ``costs``' first ``n_members``
    (the rest are padding, kept as they are). The ``floor(fraction * n)`` (at least 1)
    highest costs copy a member drawn from as many lowest; a non-finite cost ranks worst."""
    n_pad = costs.shape[0]
    k = max(1, math.floor(fraction * n_members + 1e-9))  # 0.29 * 100 is 28.999999999999996
    c = jnp.where(jnp.isfinite(costs[:n_members]), costs[:n_members], jnp.inf)
    order = jnp.argsort(c, stable=True)               # best first; ties by member index
    best, worst = order[:k], order[n_members - k:]
    donors = best[jax.random.randint(key, (k,), 0, k)]
    source = jnp.arange(n_pad, dtype=jnp.int32)
    return source.at[worst].set(donors.astype(jnp.int32))


def explore(key: jax.Array, hp: HParams, replaced: jax.Array, fields: tuple[str, ...],
            perturb: float, bounds: dict[str, tuple[float, float]]) -> HParams:
    """Each replaced member's ``fields`` times ``perturb`` or ``1 / perturb``, clipped to
    ``bounds``; every other value unchanged (bit for bit)."""
    out = dict(hp)
    for name, k in zip(fields, jax.random.split(key, len(fields))):
        v = hp[name]
        up = jax.random.bernoulli(k, 0.5, v.shape)
        lo, hi = bounds[name]
        moved = jnp.clip(v * jnp.where(up, perturb, 1.0 / perturb).astype(v.dtype), lo, hi)
        out[name] = jnp.where(replaced, moved, v)
    return out


def exploit_explore(key: jax.Array, costs: jax.Array, hp: HParams, n_members: int, fraction: float,
                    fields: tuple[str, ...], perturb: float, bounds: dict) -> Exploit:
    """One population step on the ranking ``costs``: ``select``, then ``explore`` the
    copiers. The copiers take their donor's values before perturbing them (PBT copies
    hyperparameters with the weights)."""
    k_sel, k_exp = jax.random.split(key)
    source = select(k_sel, costs, n_members, fraction)
    inherited = jax.tree.map(lambda v: v[source], hp)
    replaced = source != jnp.arange(source.shape[0])
    return Exploit(source, explore(k_exp, inherited, replaced, fields, perturb, bounds))


def copy_members(state, source: jax.Array):
    """``state`` (a ``RunnerState`` with the population axis first) in which every member
    holds its source's learner and parameter average; buffer, key, divergence and
    kept-best records stay the member's own."""
    take = lambda tree: jax.tree.map(lambda a: a[source], tree)
    return state._replace(learner=take(state.learner), average=take(state.average))


def unshared_rule(values: Mapping[str, Iterable[float]]) -> tuple[str, list[float]] | None:
    """The first of ``CONVERGENCE_FIELDS`` whose members' ``values`` differ, with its
    distinct values in order; None when the members share one convergence rule (a
    population has one, ``converge``)."""
    for name in CONVERGENCE_FIELDS:
        distinct = sorted({float(v) for v in values[name]})
        if len(distinct) > 1:
            return name, distinct
    return None


def best_of(best_cost: jax.Array, n_members: int) -> jax.Array:
    """The population's best cost: the lowest kept-best cost of the first ``n_members``
    (the rest are padding); +inf until one evaluated finite (a kept-best cost is +inf or
    finite: only finite evaluations enter it)."""
    return jnp.min(best_cost[:n_members])


def converge(state, best_before: jax.Array, since_before: jax.Array, patience: jax.Array, tol: jax.Array,
             episode: jax.Array, per_block: int, n_members: int):
    """The convergence rule over a whole population after a block that ended at ``episode``,
    from the population's record before it (its best cost and the episodes since that
    last fell): the count restarts when the population's best cost fell below
    ``best_before`` by a fraction ``tol`` (the first finite one always counts) and
    otherwise grows by ``per_block``; every member holds it as ``since_best`` (replacing
    the member's own count). Once it reaches ``patience`` (> 0) every member that has not
    stopped stops there (``stopped_at = episode``)."""
    from .train import patience_count
    since = patience_count(best_of(state.best_cost, n_members), best_before, since_before, tol, per_block)
    stop = (patience > 0) & (since >= patience)
    stopped_at = jnp.where((state.stopped_at < 0) & stop, episode, state.stopped_at).astype(state.stopped_at.dtype)
    return state._replace(since_best=jnp.full_like(state.since_best, since), stopped_at=stopped_at)


def settings(config: Config) -> dict[str, Any]:
    """The population step's static settings from ``config``."""
    fields = tuple(f.strip() for f in config.population_fields.split(",") if f.strip())
    return {"fraction": config.population_fraction, "perturb": config.population_perturb,
            "fields": fields, "bounds": {f: field_bounds(type(config), f) for f in fields}}


def population_blocks(trainer, n_members: int, stops: bool = True):
    """``(states, hp, first_block, n_blocks, key) -> (states, hp, (metrics, evals, steps))``
    over a whole population: each block trains every member (``vmap`` of the trainer's
    block), then at every ``population_every`` episodes but the last a population step
    runs. ``steps`` holds per member and block the ``source`` it copied (-1: none, or no
    step) and the value of every explored field after the block. The members' own
    convergence rule is off; ``converge`` applies the population's with member 0's
    ``patience`` (``run`` refuses members that differ), and no step runs once it stopped
    them. ``stops=False``: the population's ``patience`` is 0 (``Trainer.blocks``)."""
    config = trainer.config
    s = settings(config)
    every_blocks = config.population_every // config.eval_every
    per_block = config.eval_every
    one_block = jax.vmap(lambda st, h, b: trainer.blocks(st, h, b, 1, stops), (0, 0, None))

    def step(carry, b):
        states, hp, key = carry
        before = best_of(states.best_cost, n_members), states.since_best[0]
        states, (metrics, ev) = one_block(states, {**hp, "patience": jnp.zeros_like(hp["patience"])}, b)
        states = converge(states, *before, hp["patience"][0], hp["patience_tol"][0], (b + 1) * per_block,
                          per_block, n_members)
        stopped = states.stopped_at >= 0
        ev = {**ev, "stopped": stopped[:, None]}
        due = ((b + 1) % every_blocks == 0) & (b + 1 < trainer.n_blocks) & ~jnp.any(stopped)
        ex = exploit_explore(jax.random.fold_in(key, b), ev["C"][:, 0], hp, n_members,
                             s["fraction"], s["fields"], s["perturb"], s["bounds"])
        states = jax.lax.cond(due, lambda st: copy_members(st, ex.source), lambda st: st, states)
        hp = jax.tree.map(lambda new, old: jnp.where(due, new, old), ex.hp, hp)
        moved = due & (ex.source != jnp.arange(ex.source.shape[0]))
        steps = {"source": jnp.where(moved, ex.source, -1), **{f: hp[f] for f in s["fields"]}}
        return (states, hp, key), (metrics, ev, steps)

    def blocks(states, hp, first_block, n_blocks: int, key):
        (states, hp, _), outs = jax.lax.scan(step, (states, hp, key), first_block + jnp.arange(n_blocks))
        # (n_blocks, P, 1, ...) -> (P, n_blocks, ...), the layout of the trainer's blocks
        first = lambda a: jnp.moveaxis(a[:, :, 0], 0, 1)
        metrics, ev, steps = outs
        return states, hp, (jax.tree.map(first, metrics), jax.tree.map(first, ev),
                            jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), steps))

    return blocks


def make_train(config: Config, n_members: int, **modules):
    """``train(keys, hp, key) -> (states, hp, outputs)``, pure and jit-able: a whole
    population of ``n_members`` (``keys``: (P, 2), ``hp``: traced values stacked to (P,)),
    the PureJaxRL form of what ``run`` does for a config with ``population_every`` > 0.
    ``outputs``: the initial evaluation and ``population_blocks``' (metrics, evals, steps).
    ``modules``: ``actor``, ``critic``, ``plant``, ``rule`` as for ``make_trainer``."""
    from .train import make_trainer
    if not config.population_every:
        raise ValueError("population.make_train: Config.population_every must be > 0")
    trainer = make_trainer(config, **modules)
    blocks = population_blocks(trainer, n_members)

    def train(keys, hp: HParams, key):
        states, eval0 = jax.vmap(trainer.start)(keys, hp)
        states, hp, outs = blocks(states, hp, 0, trainer.n_blocks, key)
        return states, hp, {"eval0": eval0, "blocks": outs}

    train.trainer = trainer
    return train
