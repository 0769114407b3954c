"""A trained critic as a value function for the HJB checks."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

from prl_jax import hjb
from prl_jax.config import Config
from prl_jax.execution import run


@pytest.mark.slow
@pytest.mark.xdist_group("small_prl")  # the program of test_train's SMALL PRL tests, compiled once
def test_value_from_trained_critic():
    result = run(Config(actor="prl", **SMALL), seeds=1)
    trainer = result.trainer
    actor = jax.tree.map(lambda a: a[0], result.actor_params)
    critic = jax.tree.map(lambda a: a[0], result.critic_params)
    policy = lambda obs: trainer.policy(actor, obs)[0]
    V = hjb.value_from_critic(partial(trainer.q_value, critic), policy)
    xs, ts = jnp.array([[2.0], [1.2], [0.7]]), jnp.array([0.0, 0.3, 0.6])
    for x, t in zip(xs, ts):
        obs = jnp.concatenate([x, t[None]])
        want = -float(trainer.q_value(critic, obs, policy(obs)))
        assert float(V(x, t)) == want
    # rewards are -L dt <= 0, so a critic trained on them gives a positive cost-to-go
    assert float(V(xs[0], ts[0])) > 0
    res = np.asarray(hjb.residual(V, trainer.system, trainer.params, xs, ts, policy=policy))
    assert res.shape == (3,) and np.all(np.isfinite(res))
