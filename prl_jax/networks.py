"""Actors and critic (SPEC §3, paper Fig. 2).

Actor protocol (what the trainer needs from any actor module, so research variants can
be passed in): ``actor.apply(params, obs, key=None, temperature=1.0) -> (u, choice)``
with ``u`` in normalised units [-1, 1]^n_u (the trainer scales it to the plant's bounds)
and ``choice`` the integer index of the acting sub-policy (0 for a single policy).
``key=None`` means deterministic evaluation. ``obs`` may carry leading batch axes.

Critic protocol: ``critic.apply(params, obs, u) -> Q`` with ``u`` normalised, one scalar
per leading index.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """ReLU hidden layers and a linear output layer; parameters in JAX's default float
    (float32, or float64 under ``jax.enable_x64``)."""

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, param_dtype=dtype)(x))
        return nn.Dense(self.out, param_dtype=dtype)(x)


def gumbel_softmax_st(logits: jax.Array, key: jax.Array, temperature) -> jax.Array:
    """Hard straight-through Gumbel-softmax (SPEC §3).

    Forward: the exact one-hot of argmax((logits + g) / T); backward: the gradient of
    y_soft = softmax((logits + g) / T).
    """
    g = jax.random.gumbel(key, logits.shape, logits.dtype)
    y_soft = jax.nn.softmax((logits + g) / temperature, axis=-1)
    hard = jax.nn.one_hot(jnp.argmax(y_soft, axis=-1), logits.shape[-1], dtype=logits.dtype)
    # (y_soft - sg(y_soft)) is exactly 0 forward, so the output is exactly one-hot
    return hard + (y_soft - jax.lax.stop_gradient(y_soft))


class RLActor(nn.Module):
    """Plain DDPG actor: MLP with a_l hidden layers of a_hid units and a tanh head."""

    n_u: int
    a_l: int = 2
    a_hid: int = 64

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        u = jnp.tanh(MLP((self.a_hid,) * self.a_l, self.n_u)(obs))
        return u, jnp.zeros(obs.shape[:-1], jnp.int32)


class PiecewiseActor(nn.Module):
    """PRL actor (paper Fig. 2): n_d stacked sub-policies and a selector MLP.

    In training (``key`` given) the selector's logits go through the hard straight-through
    Gumbel-softmax with temperature T, and u = sum_k w_k mu_k(obs); in evaluation
    (``key=None``) the sub-policy argmax(logits) acts, with no noise.
    """

    n_u: int
    n_d: int
    a_l: int = 2
    a_hid: int = 64

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        hidden = (self.a_hid,) * self.a_l
        stacked = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=-2, axis_size=self.n_d)
        mus = jnp.tanh(stacked(hidden, self.n_u, name="policies")(obs))  # (..., n_d, n_u)
        logits = MLP(hidden, self.n_d, name="selector")(obs)             # (..., n_d)
        if key is None:
            w = jax.nn.one_hot(jnp.argmax(logits, axis=-1), self.n_d, dtype=mus.dtype)
        else:
            w = gumbel_softmax_st(logits, key, temperature)
        u = jnp.einsum("...k,...ku->...u", w, mus)
        return u, jnp.argmax(w, axis=-1).astype(jnp.int32)


class Critic(nn.Module):
    """Q(obs, u): MLP on concat(obs, u), c_l hidden ReLU layers, linear head (SPEC §3)."""

    c_l: int = 2
    c_hid: int = 64

    @nn.compact
    def __call__(self, obs, u):
        q = MLP((self.c_hid,) * self.c_l, 1)(jnp.concatenate([obs, u], axis=-1))
        return q[..., 0]
