"""The gymnax adapter, against gymnax's own interface (skipped without the extra)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.environments import environment  # noqa: E402
from gymnax.wrappers.purerl import LogWrapper  # noqa: E402

from prl_jax import systems  # noqa: E402
from prl_jax.gymnax_env import GymnaxPlant  # noqa: E402


def test_a_plant_is_a_gymnax_environment_with_spaces_and_auto_reset():
    system, params = systems.make("mr")
    env = GymnaxPlant(system, params)
    assert isinstance(env, environment.Environment) and env.num_actions == 1
    p = env.default_params
    assert p.max_steps_in_episode == system.n_steps == 200
    obs, state = env.reset(jax.random.PRNGKey(0), p)
    assert env.observation_space(p).contains(obs) and obs.shape == (3,)
    act = env.action_space(p)
    assert bool(act.contains(jnp.array([10.0]))) and not bool(act.contains(jnp.array([10.5])))

    controls = jax.random.uniform(jax.random.PRNGKey(1), (200, 1), minval=-10.0, maxval=10.0)

    def body(state, inp):
        k, u = inp
        obs, state, r, term, trunc, info = env.step(k, state, u, p)
        return state, (r, term, trunc, info["mode"], info["final_observation"], obs)

    keys = jax.random.split(jax.random.PRNGKey(2), 200)
    _, (r, term, trunc, modes, final, obs) = jax.lax.scan(body, state, (keys, controls))
    traj = systems.rollout(system, params, controls)
    np.testing.assert_allclose(-float(jnp.sum(r)), float(traj.cost), rtol=1e-5)   # rewards sum to -C
    np.testing.assert_array_equal(modes, traj.modes)
    assert np.asarray(term).tolist() == [False] * 199 + [True]                    # t_f ends the problem
    assert bool(trunc[-1]) and not bool(trunc[:-1].any())
    np.testing.assert_allclose(final[-1], np.append(traj.states[-1], 2.0), rtol=1e-5)  # x_N, t_f
    np.testing.assert_allclose(obs[-1], [-8.0, -6.0, 0.0])                         # auto-reset


def test_vmapped_under_gymnax_wrappers():
    env = LogWrapper(GymnaxPlant(*systems.make("fo")))
    p = env.default_params
    obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(0), 8), p)
    step = jax.vmap(env.step, (0, 0, 0, None))
    for k in range(100):
        obs, state, r, term, trunc, info = step(jax.random.split(jax.random.PRNGKey(k), 8), state,
                                                jnp.zeros((8, 1)), p)
    # u = 0 from x0 = 2 costs 25.4876: the logged episode return of every copy
    np.testing.assert_allclose(info["returned_episode_returns"], -25.4876, rtol=1e-4)
    assert bool(info["returned_episode"].all())
