"""The deterministic policy gradient loss (paper eq. 9) and two optional terms.

* saturation guard: ``sat_guard * mean(relu(|z| - sat_bound)^2)`` on the pre-tanh
  outputs z the actor sows as ``"pre_tanh"``. A tanh actor driven to u = +-1 has
  d tanh/dz ~ 0, so the policy gradient can no longer bring it back (seen as a policy
  stuck at u = -10 on mr, C = 226); the hinge gives it a gradient that does.
* load balancing: ``selector_balance * (n_d * sum_k pbar_k^2 - 1)`` with pbar the
  batch mean of the selector's probabilities (sown as ``"selector_probs"``): zero when
  the sub-policies are used equally, so the selector does not collapse onto one.
Both read what the actor sows (``prl_jax.networks``); an actor that sows nothing gets 0.
"""

from __future__ import annotations

import flax.traverse_util as tu
import jax
import jax.numpy as jnp


def sown(intermediates, name: str) -> list[jax.Array]:
    """Every array sown under ``name`` anywhere in an ``"intermediates"`` collection."""
    flat = tu.flatten_dict(dict(intermediates.get("intermediates", {})))
    return [v for path, vals in flat.items() if name in path for v in vals]


def saturation_penalty(pre_tanh: list[jax.Array], bound) -> jax.Array:
    if not pre_tanh:
        return jnp.zeros(())
    return sum(jnp.mean(jax.nn.relu(jnp.abs(z) - bound) ** 2) for z in pre_tanh)


def balance_penalty(probs: list[jax.Array]) -> jax.Array:
    if not probs:
        return jnp.zeros(())
    total = 0.0
    for p in probs:
        pbar = jnp.mean(p.reshape(-1, p.shape[-1]), axis=0)
        total = total + p.shape[-1] * jnp.sum(pbar ** 2) - 1.0
    return total


def dpg_loss(actor, actor_params, q_fn, obs, key, hp) -> tuple[jax.Array, dict]:
    """-mean Q(s, mu(s)) plus the guard and balance terms; ``q_fn(obs, u) -> Q``."""
    (u, _), inter = actor.apply(actor_params, obs, key, hp["temperature"], mutable=["intermediates"])
    q = jnp.mean(q_fn(obs, u))
    sat = saturation_penalty(sown(inter, "pre_tanh"), hp["sat_bound"])
    bal = balance_penalty(sown(inter, "selector_probs"))
    loss = -q + hp["sat_guard"] * sat + hp["selector_balance"] * bal
    return loss, {"q_policy": q, "saturation": sat, "selector_balance": bal}
