"""SAC (Haarnoja et al. 2018, with automatic entropy tuning) over any deterministic actor.

The policy is a tanh-squashed Gaussian around the actor's own action: with
m(s) = atanh(mu(s)) (the actor's pre-tanh output; for PRL the acting sub-policy's),

    a = tanh(m(s) + std * e),  e ~ N(0, I),  std = exp(log_std)  (one learned value per
    action dimension, state-independent),

so the deterministic policy that is evaluated and returned is the mean action mu(s), and
every actor (RL, PRL, yours) is a SAC actor unchanged. With alpha = exp(log_alpha):

critic:  twin critics regress on the soft n-step target
             y = sum_{j<m} gamma^j (r_j - alpha [j >= 1] log pi(a~_j|s_j))
                 + gamma^m (1 - done) (min_i Q'_i(s', a') - alpha log pi(a'|s')),
         the n-step unrolling of the one-step soft backup: every state of the window after
         the first carries its entropy bonus, estimated like the bootstrap's from one
         action a~_j drawn from the current policy there, and a' is drawn from the current
         policy at s' = s_m (``nstep``'s window, cut at the episode end);
actor:   minimise E[alpha log pi(a|s) - min_i Q_i(s, a)] (reparameterised a), plus the
         saturation guard and selector balance of ``actor_loss``;
alpha:   minimise -log_alpha (log pi(a|s) + entropy_target * n_u), so the policy's entropy
         is held near the target;
targets: Polyak averaging of the critics (SAC keeps no target actor).

It explores by sampling its policy (``explore``): sigma, sigma_decay, noise_correlation,
target_noise and target_noise_clip are not read. Learning rates: the actor's and log_std's
``actor_lr``, the critics' and log_alpha's ``critic_lr``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from . import LearningRule, RuleContext, ignores, nstep
from .actor_loss import balance_penalty, saturation_penalty, sown
from .ddpg import init_nets, sampler, squared_error
from .optim import adam, polyak

#: |mu| is clipped below 1 before atanh, so a saturated actor has a finite mean
_EDGE = 1.0 - 1e-6


def twin_update(twin, tx, critics, opt, batch: nstep.NStepBatch, y):
    """One Adam step of twin critics on sum_i mean (Q_i(s, a) - y)^2 (``twin(params, obs,
    u) -> (2, B)``): (loss, Q of both, new critics, new optimiser state)."""
    def loss(params):
        q = twin(params, batch.obs, batch.action)
        return squared_error(q, y), q

    (c_loss, q), grad = jax.value_and_grad(loss, has_aux=True)(critics)
    upd, opt = tx.update(grad, opt, critics)
    return c_loss, q, optax.apply_updates(critics, upd), opt


class SACState(NamedTuple):
    actor: Any            # {"net": actor parameters, "log_std": (n_u,)}
    critics: Any          # two critics, parameters stacked on a leading axis
    critics_target: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any


def pre_tanh_mean(u: jax.Array) -> jax.Array:
    """m = atanh(u): the Gaussian's mean from the actor's action u in (-1, 1)."""
    return jnp.arctanh(jnp.clip(u, -_EDGE, _EDGE))


def _log_prob(z: jax.Array, eps: jax.Array, log_std: jax.Array) -> jax.Array:
    """sum_i [log N(e_i) - log std_i - log(1 - tanh(z_i)^2)], the squash's log-Jacobian in
    the stable form 2 (log 2 - z - softplus(-2 z))."""
    log_n = -0.5 * eps ** 2 - 0.5 * math.log(2 * math.pi) - log_std
    log_jac = 2.0 * (math.log(2.0) - z - jax.nn.softplus(-2.0 * z))
    return jnp.sum(log_n - log_jac, axis=-1)


def squashed_sample(mean: jax.Array, log_std: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array]:
    """a = tanh(mean + std e) and log pi(a)."""
    z = mean + jnp.exp(log_std) * eps
    return jnp.tanh(z), _log_prob(z, eps, log_std)


@ignores("sigma", "sigma_decay", "noise_correlation", "target_noise", "target_noise_clip")
def make(ctx: RuleContext) -> LearningRule:
    if ctx.config.policy_delay != 1:
        raise ValueError(f"Config.policy_delay={ctx.config.policy_delay}: rule 'sac' updates the actor at "
                         "every critic update; a delayed actor is rule 'td3'")
    actor, critic, n_u = ctx.actor, ctx.critic, ctx.n_u
    actor_tx = lambda hp: adam(hp, "actor_lr", ctx.n_updates)
    critic_tx = lambda hp: adam(hp, "critic_lr", ctx.n_updates)
    alpha_tx = lambda hp: adam(hp, "critic_lr", ctx.n_updates)
    twin = lambda params, obs, u: jax.vmap(lambda p: critic.apply(p, obs, u))(params)  # (2, B)

    def policy_sample(actor_params, obs, key, hp, mutable=False):
        """(a, log pi(a|s)) drawn from the squashed Gaussian, and the actor's sown values."""
        k_act, k_eps = jax.random.split(key)
        out = actor.apply(actor_params["net"], obs, k_act, hp["temperature"],
                          mutable=["intermediates"] if mutable else False)
        (u, _), inter = out if mutable else (out, {})
        eps = jax.random.normal(k_eps, u.shape, u.dtype)
        a, logp = squashed_sample(pre_tanh_mean(u), actor_params["log_std"], eps)
        return a, logp, inter

    def init(key, hp) -> SACState:
        net, cs = init_nets(ctx, key, n_critics=2)
        dtype = jax.tree.leaves(net)[0].dtype
        a = {"net": net, "log_std": jnp.full((n_u,), hp["log_std_init"], dtype)}
        log_alpha = jnp.log(jnp.asarray(hp["alpha_init"], dtype))
        return SACState(a, cs, cs, log_alpha, actor_tx(hp).init(a), critic_tx(hp).init(cs),
                        alpha_tx(hp).init(log_alpha))

    def step_log_probs(actor_params, batch: nstep.NStepBatch, key, hp):
        """(B, n - 1): log pi(a|s_j) of an action a drawn from the current policy at each of
        the window's states s_j, j >= 1 -- a one-sample estimate of minus its entropy
        there, as the bootstrap's at s'. Not the stored action's log pi: that action came
        from an older policy, and its surprisal under the current one is no entropy (an
        action far from today's mean would read as a large bonus)."""
        obs = batch.steps_obs[:, 1:]
        _, logp, _ = policy_sample(actor_params, obs.reshape((-1,) + obs.shape[2:]), key, hp)
        return logp.reshape(obs.shape[:2])

    def update(s: SACState, batch: nstep.NStepBatch, key, hp):
        k_next, k_now, k_steps = jax.random.split(key, 3)
        alpha = jnp.exp(s.log_alpha)
        next_a, next_logp, _ = policy_sample(s.actor, batch.next_obs, k_next, hp)
        soft = jnp.min(twin(s.critics_target, batch.next_obs, next_a), 0) - alpha * next_logp
        rewards = batch.rewards
        if rewards.shape[-1] > 1:  # the entropy bonus of the steps inside the window
            bonus = -alpha * step_log_probs(s.actor, batch, k_steps, hp)
            rewards = rewards + jnp.pad(bonus, ((0, 0), (1, 0)))
        y = nstep.target(batch._replace(rewards=rewards), hp["gamma"], soft)

        c_loss, q, critics, critic_opt = twin_update(twin, critic_tx(hp), s.critics, s.critic_opt, batch, y)

        def actor_loss(params):
            a, logp, inter = policy_sample(params, batch.obs, k_now, hp, mutable=True)
            q_pi = jnp.mean(jnp.min(twin(critics, batch.obs, a), 0))
            sat = saturation_penalty(sown(inter, "pre_tanh"), hp["sat_bound"])
            bal = balance_penalty(sown(inter, "selector_probs"))
            loss = jnp.mean(alpha * logp) - q_pi + hp["sat_guard"] * sat + hp["selector_balance"] * bal
            return loss, (logp, {"q_policy": q_pi, "saturation": sat, "selector_balance": bal})

        (a_loss, (logp, terms)), a_grad = jax.value_and_grad(actor_loss, has_aux=True)(s.actor)
        a_upd, actor_opt = actor_tx(hp).update(a_grad, s.actor_opt, s.actor)
        new_actor = optax.apply_updates(s.actor, a_upd)

        gap = jax.lax.stop_gradient(jnp.mean(logp) + hp["entropy_target"] * n_u)
        alpha_grad = -gap  # d/dlog_alpha of -log_alpha * gap
        al_upd, alpha_opt = alpha_tx(hp).update(alpha_grad, s.alpha_opt, s.log_alpha)
        log_alpha = optax.apply_updates(s.log_alpha, al_upd)

        state = SACState(new_actor, critics, polyak(s.critics_target, critics, hp["tau"]), log_alpha,
                         actor_opt, critic_opt, alpha_opt)
        return state, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q[0]),
                       "target_mean": jnp.mean(y), "alpha": alpha, "entropy": -jnp.mean(logp), **terms}

    def explore(state: SACState, obs, noise, k, keys, hp, progress):
        k_act, k_eps = keys
        u, _ = actor.apply(state.actor["net"], obs, k_act, hp["temperature"])
        eps = jax.random.normal(k_eps, u.shape, u.dtype)
        a, _ = squashed_sample(pre_tanh_mean(u), state.actor["log_std"], eps)
        return a, noise

    return LearningRule(init=init, update=update, sample=sampler(ctx),
                        actor_params=lambda s: s.actor["net"],
                        critic_params=lambda s: jax.tree.map(lambda a: a[0], s.critics),
                        explore=explore)
