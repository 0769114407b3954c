"""Any prl_jax plant as a gymnax environment, for gymnax-based trainers (PureJaxRL,
rejax, ...): ``GymnaxPlant(system, params)``. Needs the optional extra
``pip install "prl_jax[gymnax]"`` (gymnax >= 1.1, whose ``step`` returns
``(obs, state, reward, terminated, truncated, info)`` and resets automatically).

It is the same environment as ``prl_jax.systems`` ``reset``/``step``: observation
(x, t), reward -L(x_k, u_k) dt (and -psi(x_N) on the last step), actions clipped to the
control box. The horizon t_f is a true end of the problem (time is in the
observation, the terminal cost is paid), so the last step is ``terminated`` -- a
trainer must not bootstrap past it -- and, with ``max_steps_in_episode`` = N, also
``truncated``. ``info`` carries the region (``mode``) of the state before the step.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

try:
    from gymnax.environments import environment, spaces
except ImportError as e:  # an optional extra
    raise ImportError("prl_jax.gymnax_env needs gymnax: pip install 'prl_jax[gymnax]'") from e

from . import systems
from .systems.core import HybridSystem, PlantParams


@struct.dataclass
class PlantEnvState(environment.EnvState):
    x: jax.Array  # (n_x,)


@struct.dataclass
class PlantEnvParams(environment.EnvParams):
    plant: PlantParams = None


class GymnaxPlant(environment.Environment):
    """gymnax ``Environment`` over a ``HybridSystem`` (``params`` become its
    ``default_params.plant``; pass other ``PlantEnvParams`` to ``reset``/``step``)."""

    def __init__(self, system: HybridSystem, params: PlantParams):
        super().__init__()
        self.system = system
        self._params = systems.validate_params(system, params)

    @property
    def default_params(self) -> PlantEnvParams:
        return PlantEnvParams(max_steps_in_episode=self.system.n_steps, plant=self._params)

    def _obs(self, state: PlantEnvState) -> jax.Array:
        return systems.observe(self.system, systems.EnvState(x=state.x, k=jnp.asarray(state.time, jnp.int32)))

    def observe(self, key, state: PlantEnvState, action, params: PlantEnvParams) -> jax.Array:
        return self._obs(state)

    def reset_env(self, key: jax.Array, params: PlantEnvParams):
        obs, s = self.system.reset(key, params.plant)
        state = PlantEnvState(time=s.k, x=s.x)
        return obs, state

    def step_env(self, key: jax.Array, state: PlantEnvState, action, params: PlantEnvParams):
        s = systems.EnvState(x=state.x, k=jnp.asarray(state.time, jnp.int32))
        obs, s, reward, done, info = self.system.step(key, s, action, params.plant)
        return obs, PlantEnvState(time=s.k, x=s.x), reward, done, info

    def is_terminated(self, state: PlantEnvState, params: PlantEnvParams) -> jax.Array:
        return state.time >= self.system.n_steps

    @property
    def name(self) -> str:
        return f"prl_jax-{self.system.name}"

    @property
    def num_actions(self) -> int:
        return self.system.n_u

    def observation_space(self, params: PlantEnvParams) -> Any:
        hi = jnp.full((self.system.obs_dim,), jnp.inf)
        return spaces.Box(-hi, hi, (self.system.obs_dim,), jnp.float32)

    def action_space(self, params: PlantEnvParams | None = None) -> Any:
        p = self._params if params is None else params.plant
        return spaces.Box(jnp.asarray(p.u_low), jnp.asarray(p.u_high), (self.system.n_u,), jnp.float32)

    def state_space(self, params: PlantEnvParams) -> Any:
        hi = jnp.full((self.system.n_x,), jnp.inf)
        return spaces.Dict({"time": spaces.Discrete(self.system.n_steps + 1),
                            "x": spaces.Box(-hi, hi, (self.system.n_x,), jnp.float32)})
