"""Open- and closed-loop rollouts of the discretised problem (forward Euler, the mode
decided before each step) with ``lax.scan``.

Cost C = sum_k L(x_k, u_k) dt + psi(x_N); controls are clipped to the bounds, so
C is the cost of the control actually applied.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .core import HybridSystem, PlantParams
from .env import EnvState, observe


@struct.dataclass
class Trajectory:
    states: jax.Array       # (N+1, n_x)
    controls: jax.Array     # (N, n_u), clipped
    modes: jax.Array        # (N,) region of x_k, from 0
    stage_costs: jax.Array  # (N,) L(x_k, u_k) dt
    cost: jax.Array         # scalar C

    @property
    def J(self) -> jax.Array:
        """Return J = -C (the sign of the paper's Fig. 3)."""
        return -self.cost


def _finish(system, params, xs, us, qs, costs):
    states = jnp.concatenate([params.x0[None], xs], axis=0)
    cost = jnp.sum(costs) + system.terminal(params, xs[-1])
    return Trajectory(states=states, controls=us, modes=qs, stage_costs=costs, cost=cost)


def _concrete(a) -> bool:
    return not isinstance(a, jax.core.Tracer)


def _check_finite(system, what: str, a) -> None:
    """Raise for non-finite concrete values (traced ones cannot be looked at)."""
    if _concrete(a) and not np.all(np.isfinite(np.asarray(a))):
        raise ValueError(f"plant {system.name!r}: {what} is not finite")


def rollout(system: HybridSystem, params: PlantParams, controls: jax.Array) -> Trajectory:
    """Apply a control sequence of shape (N, n_u) from x0. Non-finite x0 or controls
    (when concrete) raise a ValueError."""
    controls = jnp.asarray(controls)
    want = (system.n_steps, system.n_u)
    if controls.shape != want:
        raise ValueError(f"plant {system.name!r}: controls have shape {controls.shape}, "
                         f"expected (N, n_u) = {want}")
    _check_finite(system, "x0", params.x0)
    _check_finite(system, "the control sequence", controls)

    def body(x, u):
        u = system.clip(params, u)
        x_next, q, c = system.euler(params, x, u)
        return x_next, (x_next, u, q, c)

    _, (xs, us, qs, cs) = jax.lax.scan(body, params.x0, controls)
    return _finish(system, params, xs, us, qs, cs)


def rollout_policy(system: HybridSystem, params: PlantParams,
                   policy: Callable[[jax.Array], jax.Array]) -> Trajectory:
    """Closed loop from x0: u_k = policy(obs_k) with obs_k = (x_k, t_k)."""
    _check_finite(system, "x0", params.x0)
    out = jax.eval_shape(policy, observe(system, EnvState(x=params.x0, k=jnp.int32(0))))
    if int(np.prod(np.shape(out))) != system.n_u:
        raise ValueError(f"plant {system.name!r}: the policy returned shape {tuple(np.shape(out))}; expected "
                         f"({system.n_u},) actions (or a scalar when n_u = 1)")

    def body(x, k):
        obs = observe(system, EnvState(x=x, k=k))
        u = system.clip(params, jnp.reshape(policy(obs), (system.n_u,)))
        x_next, q, c = system.euler(params, x, u)
        return x_next, (x_next, u, q, c)

    ks = jnp.arange(system.n_steps, dtype=jnp.int32)
    _, (xs, us, qs, cs) = jax.lax.scan(body, params.x0, ks)
    return _finish(system, params, xs, us, qs, cs)


def switch_steps(modes) -> list[int]:
    """The steps k of a mode sequence whose region differs from step k - 1's."""
    m = np.asarray(modes)
    return [int(k) for k in np.nonzero(m[1:] != m[:-1])[0] + 1]


def switch_times(modes, dt: float) -> list[tuple[float, int, int]]:
    """Switches of a mode sequence as (t, from_region, to_region); t = k dt of the first
    step spent in the new region, rounded to 12 digits (0.82, not 0.8200000000000001)."""
    m = np.asarray(modes)
    return [(round(float(k * dt), 12), int(m[k - 1]), int(m[k])) for k in switch_steps(m)]
