"""DDPG (paper eq. 9), the paper's learning rule, with optional n-step targets.

critic: regress Q(s, a) on the n-step target y of ``nstep`` (n = 1: y = r + gamma
        (1 - done) Q'(s', mu'(s')), the paper; terminal: y = r, no bootstrap past t_f);
actor:  ascend Q(s, mu(s)) on the just-updated critic (for PRL through the
        straight-through Gumbel-softmax), plus the optional guard/balance terms;
targets: Polyak averaging theta' <- tau theta + (1 - tau) theta'.
The target actor acts deterministically (argmax selector), as at evaluation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from . import LearningRule, RuleContext, ignores, nstep
from .actor_loss import dpg_loss
from .optim import adam, polyak


class DDPGState(NamedTuple):
    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any


def init_nets(ctx: RuleContext, key: jax.Array, n_critics: int | None = None):
    """Actor and critic parameters (``n_critics`` stacked critics when given)."""
    ka, kc = jax.random.split(key)
    obs, u = jnp.zeros((1, ctx.obs_dim)), jnp.zeros((1, ctx.n_u))
    actor = ctx.actor.init(ka, obs)
    if n_critics is None:
        return actor, ctx.critic.init(kc, obs, u)
    return actor, jax.vmap(lambda k: ctx.critic.init(k, obs, u))(jax.random.split(kc, n_critics))


def sampler(ctx: RuleContext):
    c = ctx.config
    return lambda buf, key, count: nstep.sample(buf, key, count, c.batch_size, c.n_step, c.n_envs)


@ignores("target_noise", "target_noise_clip", "alpha_init", "entropy_target", "log_std_init")
def make(ctx: RuleContext) -> LearningRule:
    if ctx.config.policy_delay != 1:
        raise ValueError(f"Config.policy_delay={ctx.config.policy_delay}: rule 'ddpg' updates the actor "
                         "at every critic update; a delayed actor is rule 'td3'")
    actor, critic, n_updates = ctx.actor, ctx.critic, ctx.n_updates
    actor_tx = lambda hp: adam(hp, "actor_lr", n_updates)
    critic_tx = lambda hp: adam(hp, "critic_lr", n_updates)

    def init(key, hp) -> DDPGState:
        a, c = init_nets(ctx, key)
        return DDPGState(a, c, a, c, actor_tx(hp).init(a), critic_tx(hp).init(c))

    def update(s: DDPGState, batch: nstep.NStepBatch, key, hp):
        next_u, _ = actor.apply(s.actor_target, batch.next_obs)
        y = nstep.target(batch, hp["gamma"], critic.apply(s.critic_target, batch.next_obs, next_u))

        def critic_loss(params):
            q = critic.apply(params, batch.obs, batch.action)
            return jnp.mean((q - y) ** 2), q

        (c_loss, q), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(s.critic)
        c_upd, critic_opt = critic_tx(hp).update(c_grad, s.critic_opt, s.critic)
        new_critic = optax.apply_updates(s.critic, c_upd)

        q_fn = lambda o, u: critic.apply(new_critic, o, u)
        (a_loss, terms), a_grad = jax.value_and_grad(
            lambda p: dpg_loss(actor, p, q_fn, batch.obs, key, hp), has_aux=True)(s.actor)
        a_upd, actor_opt = actor_tx(hp).update(a_grad, s.actor_opt, s.actor)
        new_actor = optax.apply_updates(s.actor, a_upd)

        state = DDPGState(new_actor, new_critic, polyak(s.actor_target, new_actor, hp["tau"]),
                          polyak(s.critic_target, new_critic, hp["tau"]), actor_opt, critic_opt)
        return state, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q),
                       "target_mean": jnp.mean(y), **terms}

    return LearningRule(init=init, update=update, sample=sampler(ctx),
                        actor_params=lambda s: s.actor, critic_params=lambda s: s.critic)
