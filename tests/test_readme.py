"""The README's examples, executed exactly as written there."""

import numpy as np

from readme_blocks import readme_block


def test_user_plant_example():
    ns: dict = {}
    exec(readme_block("user plant"), ns)
    tank, params, traj = ns["tank"], ns["tank_params"], ns["traj"]
    assert ns["report"].ok, str(ns["report"])
    from prl_jax import systems
    assert systems.make("tank")[0] is tank

    # independent loop of the same plant with u = 1, in float32 like the library
    # (the trajectory slides along x = 0.5, so its modes depend on the rounding)
    f32 = np.float32
    x, cost, modes = f32(0.0), 0.0, []
    for _ in range(100):
        q = 0 if x > f32(0.5) else 1
        modes.append(q)
        cost += float(((x - f32(1.0)) ** 2 + f32(0.1)) * f32(0.01))
        x = x + ((f32(-3.0) * x + f32(1.0)) if q == 0 else f32(1.0)) * f32(0.01)
    cost += 10.0 * (float(x) - 1.0) ** 2
    np.testing.assert_allclose(float(traj.cost), cost, rtol=1e-4)
    np.testing.assert_array_equal(np.asarray(traj.modes), modes)
    assert set(modes) == {0, 1}  # it crosses the interface (and slides along it)


def test_custom_actor_example():
    ns: dict = {}
    exec(readme_block("custom actor"), ns)
    result = ns["result"]
    assert result.train_J.shape == (2, 20)
    assert np.isfinite(result.final_cost).all() and not result.diverged.any()
    # the gate sees x only: changing t must not change the gate
    actor, params = ns["SoftGatedActor"](), None
    import jax, jax.numpy as jnp
    params = jax.tree.map(lambda a: a[0], result.actor_params)
    obs = jnp.array([[1.5, 0.0], [1.5, 0.9]])
    _, choice = actor.apply(params, obs)
    assert int(choice[0]) == int(choice[1])


def test_optimal_example():
    ns: dict = {}
    exec(readme_block("optimal"), ns)
    sol, traj = ns["sol"], ns["traj"]
    assert sol.cost == float(traj.cost)
    assert abs(sol.cost - 6.600004) < 1e-4  # the table in the README
    assert sol.method == "dp" and sol.switch_times == [(0.32, 0, 1)]
    assert ns["cached"].cost == sol.cost


def test_hjb_example():
    ns: dict = {}
    exec(readme_block("hjb"), ns)
    jump, stats, on, R = ns["jump"], ns["stats"], ns["on"], np.asarray(ns["R"])
    np.testing.assert_allclose(np.asarray(on)[:, 0], 1.0, atol=1e-6)  # points on x = 1
    assert np.all(np.abs(np.asarray(jump.jump)) < 0.02)   # V continuous up to O(dt)
    assert np.all(np.asarray(jump.slope_jump) > 1)        # ... but with a kink
    assert stats["all"]["count"] == 100 and stats["all"]["max_abs"] < 0.01
    assert abs(R[0]) < 0.01
