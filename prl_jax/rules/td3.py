"""TD3 (Fujimoto et al. 2018): twin critics, target policy smoothing, delayed actor.

The critic target is the minimum of the two target critics at a smoothed target
action, mu'(s') + clip(N(0, target_noise^2), +-target_noise_clip) clipped to [-1, 1],
through the same n-step targets as ``ddpg``; the actor and the target networks are
updated every ``policy_delay`` critic updates, the actor against the first critic.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from . import LearningRule, RuleContext, ignores, nstep
from .actor_loss import dpg_loss
from .ddpg import init_nets, sampler
from .optim import adam, polyak


class TD3State(NamedTuple):
    actor: Any
    critics: Any          # two critics, parameters stacked on a leading axis
    actor_target: Any
    critics_target: Any
    actor_opt: Any
    critic_opt: Any
    step: jax.Array


def twin_update(twin, tx, critics, opt, batch: nstep.NStepBatch, y):
    """One Adam step of twin critics on sum_i mean (Q_i(s, a) - y)^2 (``twin(params, obs,
    u) -> (2, B)``): (loss, Q of both, new critics, new optimiser state)."""
    def loss(params):
        q = twin(params, batch.obs, batch.action)
        return jnp.mean(jnp.sum((q - y) ** 2, axis=0)), q

    (c_loss, q), grad = jax.value_and_grad(loss, has_aux=True)(critics)
    upd, opt = tx.update(grad, opt, critics)
    return c_loss, q, optax.apply_updates(critics, upd), opt


@ignores("alpha_init", "entropy_target", "log_std_init")
def make(ctx: RuleContext) -> LearningRule:
    actor, critic, delay = ctx.actor, ctx.critic, ctx.config.policy_delay
    actor_tx = lambda hp: adam(hp, "actor_lr", ctx.n_updates // delay)
    critic_tx = lambda hp: adam(hp, "critic_lr", ctx.n_updates)
    twin = lambda params, obs, u: jax.vmap(lambda p: critic.apply(p, obs, u))(params)  # (2, B)

    def init(key, hp) -> TD3State:
        a, cs = init_nets(ctx, key, n_critics=2)
        return TD3State(a, cs, a, cs, actor_tx(hp).init(a), critic_tx(hp).init(cs), jnp.int32(0))

    def update(s: TD3State, batch: nstep.NStepBatch, key, hp):
        k_noise, k_actor = jax.random.split(key)
        next_u, _ = actor.apply(s.actor_target, batch.next_obs)
        noise = jnp.clip(hp["target_noise"] * jax.random.normal(k_noise, next_u.shape, next_u.dtype),
                         -hp["target_noise_clip"], hp["target_noise_clip"])
        next_u = jnp.clip(next_u + noise, -1.0, 1.0)
        y = nstep.target(batch, hp["gamma"], jnp.min(twin(s.critics_target, batch.next_obs, next_u), 0))

        c_loss, q, critics, critic_opt = twin_update(twin, critic_tx(hp), s.critics, s.critic_opt, batch, y)

        first = jax.tree.map(lambda a: a[0], critics)
        q_fn = lambda o, u: critic.apply(first, o, u)
        (a_loss, terms), a_grad = jax.value_and_grad(
            lambda p: dpg_loss(actor, p, q_fn, batch.obs, k_actor, hp), has_aux=True)(s.actor)
        a_upd, actor_opt = actor_tx(hp).update(a_grad, s.actor_opt, s.actor)
        new_actor = optax.apply_updates(s.actor, a_upd)

        now = (s.step + 1) % delay == 0
        pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(now, a, b), new, old)
        state = TD3State(
            actor=pick(new_actor, s.actor), critics=critics,
            actor_target=pick(polyak(s.actor_target, new_actor, hp["tau"]), s.actor_target),
            critics_target=pick(polyak(s.critics_target, critics, hp["tau"]), s.critics_target),
            actor_opt=pick(actor_opt, s.actor_opt), critic_opt=critic_opt, step=s.step + 1)
        return state, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q[0]),
                       "target_mean": jnp.mean(y), **terms}

    return LearningRule(init=init, update=update, sample=sampler(ctx),
                        actor_params=lambda s: s.actor,
                        critic_params=lambda s: jax.tree.map(lambda a: a[0], s.critics))
