"""The gymnax adapter, against gymnax's own interface (skipped without the extra): on
gymnax 0.0.9 and >= 1.0 alike, and under rejax when it is installed."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prl_jax import systems

# gymnax is imported by the tests that run, not at collection: its import (every bundled
# environment, with seaborn, scipy.stats and matplotlib) takes seconds, which every xdist
# worker would pay; the group keeps the tests that pay it on one worker
pytestmark = [pytest.mark.skipif(importlib.util.find_spec("gymnax") is None, reason="gymnax is not installed"),
              pytest.mark.xdist_group("gymnax")]


def _gymnax():
    from gymnax.environments import environment
    from gymnax.wrappers.purerl import LogWrapper

    from prl_jax.gymnax_env import GymnaxPlant, native_step_api
    return environment, LogWrapper, GymnaxPlant, native_step_api


def test_a_plant_is_a_gymnax_environment_with_spaces_and_auto_reset():
    environment, _, GymnaxPlant, _ = _gymnax()
    system, params = systems.make("mr")
    env = GymnaxPlant(system, params, step_api=6)  # the same on either gymnax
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


@pytest.mark.slow
def test_vmapped_under_gymnax_wrappers():
    _, LogWrapper, GymnaxPlant, native_step_api = _gymnax()
    env = LogWrapper(GymnaxPlant(*systems.make("fo")))
    p = env.default_params
    obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(0), 8), p)
    step = jax.vmap(env.step, (0, 0, 0, None))
    for k in range(100):  # the installed gymnax's own step form, through its own wrapper
        out = step(jax.random.split(jax.random.PRNGKey(k), 8), state, jnp.zeros((8, 1)), p)
        state, info = out[1], out[-1]
    assert len(out) == native_step_api()
    # u = 0 from x0 = 2 costs 25.4876: the logged episode return of every copy
    np.testing.assert_allclose(info["returned_episode_returns"], -25.4876, rtol=1e-4)
    assert bool(info["returned_episode"].all())


def test_the_five_value_step_is_the_six_value_step_with_done_merged():
    GymnaxPlant = _gymnax()[2]
    system, params = systems.make("fo")
    five, six = GymnaxPlant(system, params, step_api=5), GymnaxPlant(system, params, step_api=6)
    p = five.default_params
    _, s5 = five.reset(jax.random.PRNGKey(0), p)
    s6 = s5
    for k in range(system.n_steps):
        key, u = jax.random.PRNGKey(k), jnp.array([np.sin(k)])
        obs5, s5, r5, done, info5 = five.step(key, s5, u, p)
        obs6, s6, r6, term, trunc, info6 = six.step(key, s6, u, p)
        np.testing.assert_array_equal(obs5, obs6)
        assert float(r5) == float(r6) and bool(done) == bool(term | trunc) == (k == system.n_steps - 1)
        assert sorted(info5) == sorted(info6) and bool(info5["terminated"]) == bool(term)
    assert int(s5.time) == 0  # reset after the last step
    with pytest.raises(ValueError, match="step_api must be 5"):
        GymnaxPlant(system, params, step_api=4)


def test_rejax_trains_on_a_plant_through_the_adapter():
    """A few rejax TD3 steps on fo (rejax 0.1.3 reads gymnax 0.0.9's five-value step):
    every evaluation episode runs the plant's N steps to t_f, from fo's fixed x0, so the
    deterministic policy's returns are one number per evaluation."""
    rejax = pytest.importorskip("rejax")
    GymnaxPlant = _gymnax()[2]
    env = GymnaxPlant(*systems.make("fo"), step_api=5)
    algo = rejax.TD3.create(env=env, env_params=env.default_params, total_timesteps=1000, eval_freq=500,
                            gamma=1.0)
    _, (lengths, returns) = jax.jit(rejax.TD3.train)(algo, jax.random.PRNGKey(0))
    assert np.all(np.asarray(lengths) == 100) and np.all(np.isfinite(returns))
    np.testing.assert_allclose(returns, np.broadcast_to(np.asarray(returns)[:, :1], returns.shape), rtol=1e-6)
