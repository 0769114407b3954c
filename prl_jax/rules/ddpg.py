"""DDPG (paper eq. 9), the paper's learning rule, with optional n-step targets -- built
from named pieces, so that a variant replaces one piece instead of copying the rule.

critic: regress Q(s, a) on the n-step target y of ``nstep`` (n = 1: y = r + gamma
        (1 - done) Q'(s', mu'(s')), the paper; terminal: y = r, no bootstrap past t_f);
actor:  ascend Q(s, mu(s)) on the just-updated critic (for PRL through the
        straight-through Gumbel-softmax), plus the optional guard/balance terms;
targets: Polyak averaging theta' <- tau theta + (1 - tau) theta'.
The target actor acts deterministically (argmax selector), as at evaluation.

The pieces (``Pieces``): how many critics, the critic's regression ``target``, the
``critic_loss``, the ``delay`` of the actor, the ``actor_loss`` and the exploration
(``explore``). ``build(ctx, pieces)`` makes the rule;
``make`` is ``build(ctx, pieces(ctx))``. TD3 is DDPG with twin critics, a smoothed
min-target and a delayed actor (``td3.py``); a Huber-loss DDPG replaces ``critic_loss``::

    def huber_ddpg(ctx):
        return build(ctx, pieces(ctx)._replace(
            critic_loss=lambda q, y: jnp.mean(optax.huber_loss(q, y, delta=1.0))))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from . import LearningRule, RuleContext, ignores, nstep
from .actor_loss import dpg_loss
from .optim import adam, polyak


class DPGState(NamedTuple):
    """The state of a DDPG-family rule; ``critic`` and ``critic_target`` hold one critic,
    or ``n_critics`` stacked on a leading axis."""

    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    step: jax.Array  # critic updates so far


class Pieces(NamedTuple):
    """What makes a rule of the DDPG family (``build``).

    n_critics: None (one critic) or k (k critics stacked, each fitted to the same target;
        the actor ascends the first).
    target: ``(q, s, batch, key, hp) -> (y, key)``: the critic's regression target from
        ``q(params, obs, u)`` (one critic: (B,); stacked: (k, B)) and the state, and the
        key the actor loss draws from.
    critic_loss: ``(q, y) -> scalar``: q (B,) or (k, B), y (B,).
    delay: critic updates per actor and target update (TD3's policy delay; 1 for DDPG).
    actor_loss: ``(actor, params, q_fn, obs, key, hp) -> (loss, metrics)``, minimised by the
        actor step against ``q_fn(obs, u)`` of the just-updated first critic
        (``actor_loss.dpg_loss``: -Q(s, mu(s)) plus the guard and balance terms).
    explore: how the rule acts while it learns (``LearningRule.explore``; None: the
        trainer's Gaussian AR(1) noise on the actor, ``exploration.gaussian``).
    """

    n_critics: int | None
    target: Callable
    critic_loss: Callable
    delay: int
    actor_loss: Callable = dpg_loss
    explore: Callable | None = None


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


def critic_values(ctx: RuleContext, n_critics: int | None) -> Callable:
    """``q(params, obs, u)``: Q of one critic (B,), or of stacked critics (k, B)."""
    if n_critics is None:
        return ctx.critic.apply
    return lambda params, obs, u: jax.vmap(lambda p: ctx.critic.apply(p, obs, u))(params)


def squared_error(q, y):
    """Mean over the batch of (Q - y)^2, summed over stacked critics."""
    return jnp.mean((q - y) ** 2) if q.ndim == 1 else jnp.mean(jnp.sum((q - y) ** 2, axis=0))


def pieces(ctx: RuleContext) -> Pieces:
    """DDPG's pieces: one critic, the n-step target through the target actor and critic,
    the squared error, no delay."""
    def target(q, s: DPGState, batch: nstep.NStepBatch, key, hp):
        next_u, _ = ctx.actor.apply(s.actor_target, batch.next_obs)
        return nstep.target(batch, hp["gamma"], q(s.critic_target, batch.next_obs, next_u)), key

    return Pieces(n_critics=None, target=target, critic_loss=squared_error, delay=1)


def build(ctx: RuleContext, p: Pieces) -> LearningRule:
    """The rule made of ``p``: one critic step on ``p.critic_loss`` towards ``p.target``,
    then (every ``p.delay`` steps) one actor step ascending the first critic and Polyak
    steps of both targets."""
    actor, n_updates = ctx.actor, ctx.n_updates
    actor_tx = lambda hp: adam(hp, "actor_lr", n_updates // p.delay)
    critic_tx = lambda hp: adam(hp, "critic_lr", n_updates)
    q = critic_values(ctx, p.n_critics)
    first = (lambda c: c) if p.n_critics is None else (lambda c: jax.tree.map(lambda a: a[0], c))

    def init(key, hp) -> DPGState:
        a, c = init_nets(ctx, key, p.n_critics)
        return DPGState(a, c, a, c, actor_tx(hp).init(a), critic_tx(hp).init(c), jnp.int32(0))

    def update(s: DPGState, batch: nstep.NStepBatch, key, hp):
        y, k_actor = p.target(q, s, batch, key, hp)

        def critic_loss(params):
            qv = q(params, batch.obs, batch.action)
            return p.critic_loss(qv, y), qv

        (c_loss, qv), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(s.critic)
        c_upd, critic_opt = critic_tx(hp).update(c_grad, s.critic_opt, s.critic)
        new_critic = optax.apply_updates(s.critic, c_upd)

        ascended = first(new_critic)
        q_fn = lambda o, u: ctx.critic.apply(ascended, o, u)
        (a_loss, terms), a_grad = jax.value_and_grad(
            lambda params: p.actor_loss(actor, params, q_fn, batch.obs, k_actor, hp), has_aux=True)(s.actor)
        a_upd, actor_opt = actor_tx(hp).update(a_grad, s.actor_opt, s.actor)
        new_actor = optax.apply_updates(s.actor, a_upd)

        state = DPGState(new_actor, new_critic, polyak(s.actor_target, new_actor, hp["tau"]),
                         polyak(s.critic_target, new_critic, hp["tau"]), actor_opt, critic_opt, s.step + 1)
        if p.delay > 1:  # the actor and the targets move every delay-th step; the critic always
            now = (s.step + 1) % p.delay == 0
            pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(now, a, b), new, old)
            state = state._replace(actor=pick(state.actor, s.actor), actor_opt=pick(actor_opt, s.actor_opt),
                                   actor_target=pick(state.actor_target, s.actor_target),
                                   critic_target=pick(state.critic_target, s.critic_target))
        return state, {"critic_loss": c_loss, "actor_loss": a_loss,
                       "q_mean": jnp.mean(qv if p.n_critics is None else qv[0]), "target_mean": jnp.mean(y),
                       **terms}

    return LearningRule(init=init, update=update, sample=sampler(ctx),
                        actor_params=lambda s: s.actor, critic_params=lambda s: first(s.critic), explore=p.explore)


@ignores("target_noise", "target_noise_clip", "alpha_init", "entropy_target", "log_std_init")
def make(ctx: RuleContext) -> LearningRule:
    if ctx.config.policy_delay != 1:
        raise ValueError(f"Config.policy_delay={ctx.config.policy_delay}: rule 'ddpg' updates the actor "
                         "at every critic update; a delayed actor is rule 'td3'")
    return build(ctx, pieces(ctx))
