"""How a rule acts while it learns: ``explore(state, obs, noise, k, keys, hp, progress)``.

The trainer calls a rule's ``explore`` at every environment step with the rule's state,
the networks' observations (n_envs, obs_dim), the exploration carry ``noise``
(n_envs, n_u), the step index ``k`` within the episode, two keys (``keys``: the actor's
Gumbel key and the noise key), the traced values and the run's ``progress`` (0 at the
first episode, 1 at the last). It returns the actions in normalised units [-1, 1] and the
new carry. A rule that sets no ``explore`` gets ``gaussian``: the paper's noise around a
deterministic actor. A stochastic rule (``sac``) samples its own policy instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def gaussian(actor, actor_params):
    """a = clip(mu(s) + sigma e, -1, 1) with AR(1) noise e' = rho e + sqrt(1 - rho^2) xi of
    unit stationary variance, started stationary (``noise_correlation`` = 0: the white
    noise of the paper, bit for bit); sigma falls linearly by ``sigma_decay`` over the run.
    ``actor_params(state)``: the parameters that act."""

    def explore(state, obs, noise, k, keys, hp, progress):
        k_act, k_noise = keys
        u, _ = actor.apply(actor_params(state), obs, k_act, hp["temperature"])
        sigma = hp["sigma"] * (1.0 - hp["sigma_decay"] * progress)
        rho = hp["noise_correlation"]
        xi = jax.random.normal(k_noise, u.shape, u.dtype)
        noise = jnp.where(k > 0, rho * noise + jnp.sqrt(1.0 - rho ** 2) * xi, xi)
        return jnp.clip(u + sigma * noise, -1.0, 1.0), noise

    return explore
