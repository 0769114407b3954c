"""One DDPG update as a pure function (paper eq. 9; SPEC §3).

critic: regress Q(s, a) on y = r + gamma (1 - done) Q'(s', mu'(s'))   (terminal: y = r)
actor:  ascend Q(s, mu(s))  (for PRL through the straight-through Gumbel-softmax)
targets: Polyak averaging theta' <- tau theta + (1 - tau) theta'.
The target actor acts deterministically (argmax selector), as at evaluation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from .buffer import Transition


class HParams(NamedTuple):
    """Hyperparameters that change no array shape: traced, so a grid of them is vmapped."""

    actor_lr: Any
    critic_lr: Any
    tau: Any
    sigma: Any
    temperature: Any
    gamma: Any


class Learner(NamedTuple):
    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any


class Nets(NamedTuple):
    """The modules and optimisers an update needs (static apart from traced lrs)."""

    actor: Any   # flax module following the actor protocol of networks.py
    critic: Any  # flax module following the critic protocol
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation


def make_nets(actor, critic, hp: HParams) -> Nets:
    """Adam for both networks with the (possibly traced) learning rates of ``hp``."""
    return Nets(actor, critic, optax.adam(hp.actor_lr), optax.adam(hp.critic_lr))


def init_learner(nets: Nets, key: jax.Array, obs_dim: int, n_u: int) -> Learner:
    ka, kc = jax.random.split(key)
    obs = jnp.zeros((1, obs_dim))
    actor = nets.actor.init(ka, obs)
    critic = nets.critic.init(kc, obs, jnp.zeros((1, n_u)))
    return Learner(actor, critic, actor, critic, nets.actor_tx.init(actor),
                   nets.critic_tx.init(critic))


def polyak(target, online, tau):
    """theta' <- tau theta + (1 - tau) theta'."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def update(nets: Nets, learner: Learner, batch: Transition, key: jax.Array,
           hp: HParams) -> tuple[Learner, dict]:
    """One critic step, one actor step (on the updated critic), then the target update."""
    next_u, _ = nets.actor.apply(learner.actor_target, batch.next_obs)
    next_q = nets.critic.apply(learner.critic_target, batch.next_obs, next_u)
    y = jax.lax.stop_gradient(batch.reward + hp.gamma * (1.0 - batch.done) * next_q)

    def critic_loss(params):
        q = nets.critic.apply(params, batch.obs, batch.action)
        return jnp.mean((q - y) ** 2)

    c_loss, c_grad = jax.value_and_grad(critic_loss)(learner.critic)
    c_upd, critic_opt = nets.critic_tx.update(c_grad, learner.critic_opt, learner.critic)
    critic = optax.apply_updates(learner.critic, c_upd)

    def actor_loss(params):
        u, _ = nets.actor.apply(params, batch.obs, key, hp.temperature)
        return -jnp.mean(nets.critic.apply(critic, batch.obs, u))

    a_loss, a_grad = jax.value_and_grad(actor_loss)(learner.actor)
    a_upd, actor_opt = nets.actor_tx.update(a_grad, learner.actor_opt, learner.actor)
    actor = optax.apply_updates(learner.actor, a_upd)

    learner = Learner(actor, critic, polyak(learner.actor_target, actor, hp.tau),
                      polyak(learner.critic_target, critic, hp.tau), actor_opt, critic_opt)
    return learner, {"critic_loss": c_loss, "actor_loss": a_loss}
