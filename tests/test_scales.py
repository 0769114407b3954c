"""Scales derived from the plant (prl_jax.scales) and the scale-free options that use them."""

import jax
import numpy as np
import pytest
from helpers import SMALL, lq_plant

from prl_jax import systems
from prl_jax.config import Config
from prl_jax.execution import run
from prl_jax.scales import plant_scales, probe_controls
from prl_jax.train import make_trainer


def test_scales_of_a_plant_that_never_moves_are_hand_computed():
    # dx/dt = 0 and L = (u - 1)^2 + 1 on [0, 2]: the constant probe u = 1 (the box's
    # middle) costs exactly t_f = 1, no state moves, so the spread is the floor
    system = systems.HybridSystem(
        name="still", n_x=2, n_u=1, t_f=1.0, dt=0.01, guards=(),
        vector_fields=(lambda p, x, u: 0.0 * x,),
        stage_costs=lambda p, x, u: (u[0] - 1.0) ** 2 + 1.0)
    params = systems.make_params(x0=[3.0, -1.0], u_low=0.0, u_high=2.0)
    sc = plant_scales(system, params)
    np.testing.assert_allclose(sc.cost_scale, 1.0, rtol=1e-5)
    np.testing.assert_array_equal(sc.x_center, [3.0, -1.0])
    np.testing.assert_allclose(sc.x_scale, [4e-3, 4e-3], rtol=1e-6)  # 1e-3 (1 + |x0|_inf)
    assert probe_controls(system, params).shape == (30, 100, 1)


def test_scales_follow_the_plants_units():
    # the same plant in other units: state z = 10 x, cost 100 C
    base, scaled = lq_plant(a=-1.0, x0=1.0), lq_plant(a=-1.0, b=10.0, q=1.0, r=100.0, x0=10.0)
    s0, s1 = plant_scales(*base), plant_scales(*scaled)
    np.testing.assert_allclose(s1.x_center, 10 * s0.x_center, rtol=1e-5)
    np.testing.assert_allclose(s1.x_scale, 10 * s0.x_scale, rtol=1e-5)
    np.testing.assert_allclose(s1.cost_scale, 100 * s0.cost_scale, rtol=1e-5)


def test_scaled_trainer_sees_scaled_observations_and_reports_plant_units():
    config = Config(actor="rl", scaled_obs=True, scaled_reward=True, **SMALL)
    trainer = make_trainer(config)
    sc = plant_scales(trainer.system, trainer.params)
    obs = np.array([[1.5, 0.3]], np.float32)
    critic = trainer.rule.init(jax.random.PRNGKey(0), config.hparams()).critic
    u = np.array([[0.7]], np.float32)
    # Q in cost units: the critic's output on the scaled observation, times the cost scale
    scaled_obs = np.array([[(1.5 - sc.x_center[0]) / sc.x_scale[0], 0.3]], np.float32)
    unit_u = 2 * (u - trainer.params.u_low) / (trainer.params.u_high - trainer.params.u_low) - 1
    want = trainer.critic.apply(critic, scaled_obs, unit_u) * sc.cost_scale
    np.testing.assert_allclose(trainer.q_value(critic, obs, u), want, rtol=1e-5)


@pytest.mark.slow
def test_scale_free_training_is_the_same_in_any_units():
    """With the observation, rewards and x0 perturbation in the plant's own scales, the
    same plant in other units (state x10, cost x100) trains the same networks: every
    deterministic cost is 100x, up to rounding (float64, 10 episodes; see the vmapped test
    for how rounding grows). Without the options the same networks already act differently
    before training (their first evaluations, from the start program alone: a run of its
    own per plant would compile two programs more for each)."""
    with jax.enable_x64(True):
        base, other = lq_plant(a=-1.0, x0=1.0), lq_plant(a=-1.0, b=10.0, r=100.0, x0=10.0)
        config = Config(actor="rl", scaled_obs=True, scaled_reward=True, scaled_x0_noise=True, x0_noise=0.2,
                        **{**SMALL, "episodes": 10, "eval_every": 5})
        a, b = run(config, seeds=2, plant=base), run(config, seeds=2, plant=other)
        np.testing.assert_allclose(b.eval_C, 100 * a.eval_C, rtol=1e-6)
        np.testing.assert_allclose(b.train_J, 100 * a.train_J, rtol=1e-6)
        plain = config.replace(scaled_obs=False, scaled_reward=False, scaled_x0_noise=False)
        keys = jax.vmap(jax.random.PRNGKey)(np.arange(2, dtype=np.uint32))
        first_C = lambda plant: jax.jit(jax.vmap(make_trainer(plain, plant=plant).start, (0, None)))(
            keys, plain.hparams())[1]["C"]
        # with the options the two start evaluations agree to 1e-9; without them, not to 1e-2
        np.testing.assert_allclose(100 * a.eval_C[:, 0], b.eval_C[:, 0], rtol=1e-9)
        assert not np.allclose(first_C(other), 100 * first_C(base), rtol=1e-2)
