"""Replay buffer as a pytree that lives in the training carry.

Fixed capacity, circular, over any pytree of per-transition arrays (a learning rule
says what it stores; the default is ``Transition``). The write position and the fill
level are *not* stored in the buffer: they are computed from the global transition
counter, which the trainer takes from the scan's iteration index. That counter is the
same for every seed, so under ``vmap`` the insert stays a scatter at an unbatched index,
written in place, instead of a per-seed scatter that copies the whole buffer every step.

Transitions are written in time order, ``n_envs`` per step, so the transition that
follows slot i in the same rollout sits ``n_envs`` slots later: ``sample_windows`` reads
runs of consecutive steps (for n-step targets) by index arithmetic alone.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Transition(NamedTuple):
    obs: jax.Array       # (..., obs_dim)
    action: jax.Array    # (..., n_u), normalised
    reward: jax.Array    # (...)
    next_obs: jax.Array  # (..., obs_dim)
    done: jax.Array      # (...) float: 1 on the terminal step (no bootstrap)


def init(capacity: int, example: Any) -> Any:
    """An empty buffer of ``capacity`` slots shaped like one ``example`` record."""
    return jax.tree.map(lambda a: jnp.zeros((capacity,) + jnp.shape(a), jnp.asarray(a).dtype), example)


def capacity(buffer) -> int:
    return jax.tree.leaves(buffer)[0].shape[0]


def add(buffer, count: jax.Array, batch) -> Any:
    """Write a batch of n records (leading axis n) at slots count, ..., count+n-1 mod
    capacity, where ``count`` is the number of records added before."""
    n = jax.tree.leaves(batch)[0].shape[0]
    slots = (count + jnp.arange(n)) % capacity(buffer)
    return jax.tree.map(lambda buf, new: buf.at[slots].set(new.astype(buf.dtype),
                                                           unique_indices=True), buffer, batch)


def size(buffer, count: jax.Array) -> jax.Array:
    """Number of filled slots after ``count`` records were added."""
    return jnp.minimum(count, capacity(buffer))


def sample(buffer, key: jax.Array, count: jax.Array, batch_size: int) -> Any:
    """``batch_size`` records drawn uniformly with replacement from the filled slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(size(buffer, count), 1))
    return jax.tree.map(lambda buf: buf[idx], buffer)


def sample_windows(buffer, key: jax.Array, count: jax.Array, batch_size: int, length: int,
                   stride: int = 1) -> tuple[Any, jax.Array]:
    """``batch_size`` windows of ``length`` consecutive steps of one rollout, the first
    drawn uniformly from the filled slots; step j of a window sits ``j * stride`` records
    after the first (``stride`` = records written per step, the trainer's ``n_envs``).

    Returns the records with a window axis, leaves (batch_size, length, ...), and
    ``written`` (batch_size, length): whether step j had been written yet (the newest
    windows run past the write head). Episode ends are the caller's business (``done``).
    """
    cap = capacity(buffer)
    slot = jax.random.randint(key, (batch_size,), 0, jnp.maximum(size(buffer, count), 1))
    # global index of the record now in ``slot``: the newest g < count with g = slot mod cap
    first = count - 1 - jnp.mod(count - 1 - slot, cap)
    steps = first[:, None] + stride * jnp.arange(length)[None, :]
    written = steps < count
    idx = jnp.mod(jnp.where(written, steps, first[:, None]), cap)
    return jax.tree.map(lambda buf: buf[idx], buffer), written
