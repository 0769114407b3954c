"""Any prl_jax plant as a gymnax environment, for gymnax-based trainers (PureJaxRL,
rejax, ...): ``GymnaxPlant(system, params)``. Needs the optional extra
``pip install "prl_jax[gymnax]"``, gymnax 0.0.9 or >= 1.0 -- whose ``step`` APIs differ:
gymnax >= 1.0 returns ``(obs, state, reward, terminated, truncated, info)``, 0.0.9 (which
rejax 0.1.3 expects) ``(obs, state, reward, done, info)``. ``GymnaxPlant(..., step_api=6)``
or ``step_api=5`` gives the one or the other on either version (default: the installed
gymnax's own); both reset automatically, and ``info`` holds ``terminated``,
``truncated`` and ``final_observation`` (the observation before the reset) on both.

It is the same environment as ``prl_jax.systems`` ``reset``/``step``: observation
(x, t), reward -L(x_k, u_k) dt (and -psi(x_N) on the last step), actions clipped to the
control box. The horizon t_f is a true end of the problem (time is in the
observation, the terminal cost is paid), so the last step is ``terminated`` -- a
trainer must not bootstrap past it -- and, with ``max_steps_in_episode`` = N, also
``truncated``. ``info`` carries the region (``mode``) of the state before the step.
"""

from __future__ import annotations

from functools import partial
from importlib.metadata import PackageNotFoundError, version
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


def native_step_api() -> int:
    """How many values the installed gymnax's ``Environment.step`` returns: 6 from 1.0 on
    (terminated and truncated apart), 5 before."""
    try:
        major = int(version("gymnax").split(".")[0])
    except (PackageNotFoundError, ValueError):
        major = 1
    return 6 if major >= 1 else 5


@struct.dataclass
class PlantEnvState(environment.EnvState):
    x: jax.Array  # (n_x,)


@struct.dataclass
class PlantEnvParams(environment.EnvParams):
    plant: PlantParams = None


class GymnaxPlant(environment.Environment):
    """gymnax ``Environment`` over a ``HybridSystem`` (``params`` become its
    ``default_params.plant``; pass other ``PlantEnvParams`` to ``reset``/``step``).
    ``step_api``: 6 or 5 values from ``step`` (see the module docstring), default the
    installed gymnax's."""

    def __init__(self, system: HybridSystem, params: PlantParams, step_api: int | None = None):
        super().__init__()
        if step_api not in (None, 5, 6):
            raise ValueError(f"GymnaxPlant: step_api must be 5 (gymnax 0.0.9: done), 6 (gymnax >= 1.0: "
                             f"terminated, truncated) or None (the installed gymnax's), got {step_api!r}")
        self.system = system
        self._params = systems.validate_params(system, params)
        self.step_api = native_step_api() if step_api is None else step_api

    @partial(jax.jit, static_argnames=("self",))
    def step(self, key, state, action, params=None):
        """One step with auto-reset, as gymnax >= 1.0 does it (the same key split, so the
        same numbers), returned in ``self.step_api``'s form on either gymnax."""
        params = self.default_params if params is None else params
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = state_st.time >= params.max_steps_in_episode
        done = jnp.logical_or(terminated, truncated)
        obs_re, state_re = self.reset_env(key_reset, params)
        state = jax.tree.map(lambda a, b: jax.lax.select(done, a, b), state_re, state_st)
        obs = jax.lax.select(done, obs_re, obs_st)
        info = {**info, "terminated": terminated, "truncated": truncated, "final_observation": obs_st}
        if self.step_api == 6:
            return obs, state, reward, terminated, truncated, info
        return obs, state, reward, done, info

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
