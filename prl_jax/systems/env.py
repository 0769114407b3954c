"""gymnax-style environment over a ``HybridSystem``: ``reset`` and ``step`` are pure.

The observation is (x, t) -- time is part of it because the finite-horizon optimal
policy is time-varying (paper §III-B, footnote 5). Rewards are in cost units scaled by dt:
r_k = -L(x_k, u_k) dt, and the last step (k = N-1) also carries -psi(x_N) and is
``done``. ``step`` does not auto-reset: every episode has exactly N steps, so the
trainer resets on its own schedule.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from flax import struct

if TYPE_CHECKING:  # core imports this module (HybridSystem.reset/step); this one only calls a system's methods
    from .core import HybridSystem, PlantParams


@struct.dataclass
class EnvState:
    x: jax.Array  # (n_x,)
    k: jax.Array  # int32 step counter; t = k * dt


def observe(system: HybridSystem, state: EnvState) -> jax.Array:
    """Observation (x, t), shape (n_x + 1,)."""
    t = (state.k * system.dt).astype(state.x.dtype)
    return jnp.concatenate([state.x, t[None]])


def observations(system: HybridSystem, states: jax.Array) -> jax.Array:
    """The observations (x_k, t_k) at the steps k = 0..N-1 of a trajectory's states
    (N + 1, n_x): what a policy saw along it, shape (N, n_x + 1)."""
    ks = jnp.arange(system.n_steps, dtype=jnp.int32)
    return jax.vmap(lambda x, k: observe(system, EnvState(x=x, k=k)))(states[: system.n_steps], ks)


def reset(system: HybridSystem, key: jax.Array, params: PlantParams):
    """Start at x0 (plus N(0, x0_noise^2) per coordinate when x0_noise > 0)."""
    noise = jax.random.normal(key, params.x0.shape, params.x0.dtype) * params.x0_noise
    state = EnvState(x=params.x0 + noise, k=jnp.zeros((), jnp.int32))
    return observe(system, state), state


def step(system: HybridSystem, key: jax.Array, state: EnvState, action: jax.Array,
         params: PlantParams):
    """One Euler step. Returns (obs, state, reward, done, info).

    The action is clipped to [u_low, u_high]; ``info`` holds the region index ``mode``
    of the state before the step, the clipped control ``u`` and the stage ``cost``.
    """
    del key  # the plants are deterministic; kept for the gymnax signature
    action = jnp.reshape(action, (system.n_u,))
    u = system.clip(params, action)
    x_next, q, cost = system.euler(params, state.x, u)
    k_next = state.k + 1
    done = k_next >= system.n_steps
    terminal = jnp.where(done, system.terminal(params, x_next), 0.0)
    reward = -(cost + terminal)
    new_state = EnvState(x=x_next, k=k_next)
    info = {"mode": q, "u": u, "cost": cost}
    return observe(system, new_state), new_state, reward, done, info
