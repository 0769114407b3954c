"""Replay buffer as a pytree that lives in the training carry.

Fixed capacity, circular. The write position and the fill level are *not* stored in the
buffer: they are computed from the global step counter, which the trainer takes from the
scan's iteration index. That counter is the same for every seed, so under ``vmap`` the
insert stays a ``dynamic_update_slice``/scatter at an unbatched index, written in place,
instead of a per-seed scatter that copies the whole buffer every step.
Sampling draws indices uniformly with replacement from the filled slots: O(batch).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Transition(NamedTuple):
    obs: jax.Array       # (..., obs_dim)
    action: jax.Array    # (..., n_u), normalised
    reward: jax.Array    # (...)
    next_obs: jax.Array  # (..., obs_dim)
    done: jax.Array      # (...) float: 1 on the terminal step (no bootstrap)


def init(capacity: int, obs_dim: int, n_u: int, dtype=jnp.float32) -> Transition:
    """An empty buffer of ``capacity`` transitions."""
    z = lambda *shape: jnp.zeros((capacity, *shape), dtype)
    return Transition(obs=z(obs_dim), action=z(n_u), reward=z(), next_obs=z(obs_dim), done=z())


def capacity(buffer: Transition) -> int:
    return buffer.reward.shape[0]


def add(buffer: Transition, count: jax.Array, batch: Transition) -> Transition:
    """Write a batch of n transitions (leading axis n) at slots count, ..., count+n-1 mod
    capacity, where ``count`` is the number of transitions added before."""
    n = batch.reward.shape[0]
    slots = (count + jnp.arange(n)) % capacity(buffer)
    return jax.tree.map(lambda buf, new: buf.at[slots].set(new.astype(buf.dtype),
                                                           unique_indices=True), buffer, batch)


def size(buffer: Transition, count: jax.Array) -> jax.Array:
    """Number of filled slots after ``count`` transitions were added."""
    return jnp.minimum(count, capacity(buffer))


def sample(buffer: Transition, key: jax.Array, count: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly with replacement from the filled slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(size(buffer, count), 1))
    return jax.tree.map(lambda buf: buf[idx], buffer)
