"""n-step critic targets, exact for the stored rewards and cut at the episode end.

With gamma = 1, 100-200 steps per episode and slow target networks, one-step TD needs
most of a run to carry the cost back to t = 0; an n-step target carries it n steps per
update. For a window of consecutive transitions (r_j, done_j, s'_j), j = 0..n-1, of one
rollout, let m be the number of steps up to and including the first terminal step, the
window length, or the newest written step, whichever is first. Then

    y = sum_{j<m} gamma^j r_j + gamma^m (1 - done_{m-1}) Q'(s'_{m-1}, mu'(s'_{m-1})),

so n = 1 is the one-step target of the paper and n >= N the Monte-Carlo return of the
stored episode (no bootstrap past t_f). Off-policy: the rewards are those of the
behaviour policy that filled the buffer, uncorrected.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import buffer as replay


class NStepBatch(NamedTuple):
    obs: jax.Array        # (B, obs_dim) the first step's observation
    action: jax.Array     # (B, n_u) and action
    rewards: jax.Array    # (B, n) r_j of the window
    next_obs: jax.Array   # (B, obs_dim) s'_{m-1}, where the target bootstraps
    live: jax.Array       # (B, n) bool: step j is part of the target (j < m)
    done: jax.Array       # (B,) done_{m-1}: 1 if the window ends on the terminal step
    # (B, n, obs_dim) every step's observation s_j: for a target that scores the states
    # inside the window too (SAC's entropy bonus); unused by DDPG and TD3 (and then
    # dropped from their compiled programs)
    steps_obs: jax.Array | None = None


def window_mask(done: jax.Array, written: jax.Array) -> jax.Array:
    """(B, n) bool: step j counts (written, and no terminal step before it)."""
    done_before = (jnp.cumsum(done, axis=-1) - done) > 0
    return written & ~done_before


def sample(buffer, key: jax.Array, count: jax.Array, batch_size: int, n: int,
           stride: int) -> NStepBatch:
    """A batch of n-step windows from a buffer of ``buffer.Transition`` records."""
    w, written = replay.sample_windows(buffer, key, count, batch_size, n, stride)
    live = window_mask(w.done, written)
    last = jnp.sum(live, axis=-1) - 1                       # m - 1 >= 0: step 0 always counts
    at_last = lambda a: jnp.take_along_axis(a, last.reshape((-1,) + (1,) * (a.ndim - 1)), axis=1)[:, 0]
    return NStepBatch(obs=w.obs[:, 0], action=w.action[:, 0], rewards=w.reward, next_obs=at_last(w.next_obs),
                      live=live, done=at_last(w.done), steps_obs=w.obs)


def target(batch: NStepBatch, gamma, bootstrap: jax.Array) -> jax.Array:
    """y = sum_{j<m} gamma^j r_j + gamma^m (1 - done_{m-1}) bootstrap, per row.

    ``bootstrap``: (B,) the target critic's value at ``batch.next_obs``."""
    n = batch.rewards.shape[-1]
    powers = gamma ** jnp.arange(n, dtype=batch.rewards.dtype)
    ret = jnp.sum(jnp.where(batch.live, powers * batch.rewards, 0.0), axis=-1)
    m = jnp.sum(batch.live, axis=-1)
    return jax.lax.stop_gradient(ret + gamma ** m * (1.0 - batch.done) * bootstrap)
