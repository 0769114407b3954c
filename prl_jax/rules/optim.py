"""Optimisers whose learning rates are traced hyperparameters, and Polyak averaging."""

from __future__ import annotations

import jax.numpy as jnp
import optax


def adam(hp: dict, lr_name: str, n_updates: int) -> optax.GradientTransformation:
    """Adam at ``hp[lr_name]`` (e.g. "actor_lr"), falling linearly to
    ``lr * (1 - hp[lr_name + "_decay"])`` over ``n_updates`` updates (decay 0: constant,
    the paper). The schedule is always there, so the optimiser state has one structure
    for every value of the grid."""
    lr, decay = hp[lr_name], hp[lr_name + "_decay"]
    return optax.adam(lambda count: lr * (1.0 - decay * jnp.minimum(count / max(n_updates, 1), 1.0)))


def polyak(target, online, tau):
    """theta' <- tau theta + (1 - tau) theta'."""
    return optax.incremental_update(online, target, tau)
