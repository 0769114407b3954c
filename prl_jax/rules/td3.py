"""TD3 (Fujimoto et al. 2018): DDPG (``ddpg.build``) with three of its pieces replaced --
twin critics, target policy smoothing, a delayed actor.

The critic target is the minimum of the two target critics at a smoothed target
action, mu'(s') + clip(N(0, target_noise^2), +-target_noise_clip) clipped to [-1, 1],
through the same n-step targets as ``ddpg``; the actor and the target networks are
updated every ``policy_delay`` critic updates, the actor against the first critic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import LearningRule, RuleContext, ignores, nstep
from .ddpg import Pieces, build
from .ddpg import pieces as ddpg_pieces


def smoothed_min_target(ctx: RuleContext):
    """TD3's target: min over the twin target critics at the smoothed target action."""
    def target(q, s, batch: nstep.NStepBatch, key, hp):
        k_noise, k_actor = jax.random.split(key)
        next_u, _ = ctx.actor.apply(s.actor_target, batch.next_obs)
        noise = jnp.clip(hp["target_noise"] * jax.random.normal(k_noise, next_u.shape, next_u.dtype),
                         -hp["target_noise_clip"], hp["target_noise_clip"])
        next_u = jnp.clip(next_u + noise, -1.0, 1.0)
        return nstep.target(batch, hp["gamma"], jnp.min(q(s.critic_target, batch.next_obs, next_u), 0)), k_actor
    return target


def pieces(ctx: RuleContext) -> Pieces:
    """DDPG's pieces with twin critics, the smoothed min-target and ``policy_delay``."""
    return ddpg_pieces(ctx)._replace(n_critics=2, target=smoothed_min_target(ctx),
                                     delay=ctx.config.policy_delay)


@ignores("alpha_init", "entropy_target", "log_std_init")
def make(ctx: RuleContext) -> LearningRule:
    return build(ctx, pieces(ctx))
