"""Networks, buffer, DDPG update and the vectorised trainer."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL, lq_plant, stops_by_hand

from prl_jax import buffer as replay
from prl_jax import program_cache, systems
from prl_jax.config import Config, stack_hparams
from prl_jax.execution import evaluate, run
from prl_jax.metrics import best_label_agreement, selector_report
from prl_jax.networks import MLP, Critic, PiecewiseActor, RLActor, gumbel_softmax_st
from prl_jax.rules import RuleContext, make_rule
from prl_jax.rules.optim import polyak
from prl_jax.train import make_train

#: tests that train Config(actor="prl", **SMALL) on one or two seeds, and its eval_every=5
#: variant (the chunked, keep-best and checkpoint tests), run on one worker, which
#: compiles those programs once for all of them
SMALL_PRL = pytest.mark.xdist_group("small_prl")
#: tests that train Config(actor="rl", **SMALL) in float64 on the LQ plant, on a run axis
#: of 4: one worker, which compiles each device layout's programs once for all of them
LQ64 = pytest.mark.xdist_group("lq64")

# ---- Gumbel-softmax and actors ---------------------------------------------------------

@pytest.mark.parametrize("temperature", [0.01, 0.001, 1.0])
def test_gumbel_forward_is_exactly_one_hot_and_grad_is_soft_path(temperature):
    key = jax.random.PRNGKey(3)
    logits = jax.random.normal(jax.random.PRNGKey(0), (8, 4))
    w = gumbel_softmax_st(logits, key, temperature)
    assert set(np.unique(np.asarray(w)).tolist()) <= {0.0, 1.0}
    np.testing.assert_array_equal(np.asarray(w).sum(-1), np.ones(8))
    c = jax.random.normal(jax.random.PRNGKey(1), (8, 4))
    g_hard = jax.grad(lambda l: jnp.sum(gumbel_softmax_st(l, key, temperature) * c))(logits)
    g = jax.random.gumbel(key, logits.shape)
    g_soft = jax.grad(lambda l: jnp.sum(jax.nn.softmax((l + g) / temperature) * c))(logits)
    assert np.all(np.isfinite(np.asarray(g_hard)))
    np.testing.assert_allclose(g_hard, g_soft, rtol=1e-5, atol=1e-6)
    # the hard sample is the argmax of the perturbed logits
    np.testing.assert_array_equal(np.argmax(np.asarray(w), -1), np.argmax(np.asarray(logits + g), -1))


def test_prl_evaluation_uses_selector_argmax():
    actor = PiecewiseActor(n_u=1, n_d=3, a_l=2, a_hid=16)
    obs = jax.random.normal(jax.random.PRNGKey(0), (32, 2))
    params = actor.init(jax.random.PRNGKey(1), obs)
    u, choice = actor.apply(params, obs)
    logits = MLP((16, 16), 3).apply({"params": params["params"]["selector"]}, obs)
    mus = jnp.stack([jnp.tanh(MLP((16, 16), 1).apply({"params": params["params"][f"policy_{k}"]}, obs))
                     for k in range(3)], axis=1)
    want = np.argmax(np.asarray(logits), -1)
    np.testing.assert_array_equal(choice, want)
    np.testing.assert_allclose(u, np.asarray(mus)[np.arange(32), want], rtol=1e-6)


def test_prl_with_one_subpolicy_is_rl_actor():
    obs = jax.random.normal(jax.random.PRNGKey(0), (16, 3))
    prl = PiecewiseActor(n_u=1, n_d=1, a_l=2, a_hid=8)
    p = prl.init(jax.random.PRNGKey(1), obs)
    rl_params = {"params": {"MLP_0": p["params"]["policy_0"]}}
    u_rl, _ = RLActor(n_u=1, a_l=2, a_hid=8).apply(rl_params, obs)
    u_prl, choice = prl.apply(p, obs, jax.random.PRNGKey(2), 0.01)
    np.testing.assert_allclose(u_prl, u_rl, rtol=1e-6)
    np.testing.assert_array_equal(choice, 0)


# ---- replay buffer and update ----------------------------------------------------------

def _batch(values):
    v = jnp.asarray(values, jnp.float32)
    return replay.Transition(obs=v[:, None], action=v[:, None], reward=v, next_obs=v[:, None],
                             done=jnp.zeros_like(v))


def _empty(capacity):
    return replay.init(capacity, jax.tree.map(lambda a: a[0], _batch([0.0])))


def test_buffer_wraps_around():
    buf = _empty(5)
    buf = replay.add(buf, 0, _batch([1, 2, 3]))
    buf = replay.add(buf, 3, _batch([4, 5, 6, 7]))  # slots 3, 4, 0, 1
    np.testing.assert_array_equal(buf.reward, [6, 7, 3, 4, 5])
    assert int(replay.size(buf, 7)) == 5 and int(replay.size(buf, 3)) == 3


def test_buffer_samples_only_filled_slots():
    buf = replay.add(_empty(100), 0, _batch([10, 20, 30]))
    batch = replay.sample(buf, jax.random.PRNGKey(0), 3, 2000)
    assert set(np.unique(np.asarray(batch.reward)).tolist()) == {10.0, 20.0, 30.0}
    np.testing.assert_array_equal(batch.obs[:, 0], batch.reward)  # rows stay together


def test_polyak_formula():
    target = {"w": jnp.array([1.0, 2.0])}
    online = {"w": jnp.array([3.0, -2.0])}
    out = polyak(target, online, 0.25)
    np.testing.assert_allclose(out["w"], [0.25 * 3 + 0.75 * 1, 0.25 * -2 + 0.75 * 2])


def _rule_and_batch(actor="rl"):
    config = Config(batch_size=16)
    hp = config.hparams()
    actor = RLActor(n_u=1, a_hid=8) if actor == "rl" else PiecewiseActor(n_u=1, n_d=2, a_hid=8)
    ctx = RuleContext(config, actor, Critic(c_hid=8), obs_dim=2, n_u=1, n_updates=1000)
    rule = make_rule(ctx)

    @jax.jit  # one program: eagerly, each operation would compile on its own
    def state_and_batch():
        k = jax.random.split(jax.random.PRNGKey(1), 5)
        rec = replay.Transition(
            obs=jax.random.normal(k[0], (16, 2)), action=jax.random.uniform(k[1], (16, 1), minval=-1),
            reward=-jax.random.uniform(k[2], (16,)), next_obs=jax.random.normal(k[3], (16, 2)),
            done=jnp.ones(16))
        buf = replay.add(replay.init(16, jax.tree.map(lambda a: a[0], rec)), 0, rec)
        return rule.init(jax.random.PRNGKey(0), hp), rule.sample(buf, jax.random.PRNGKey(2), jnp.int32(16))

    return ctx, rule, *state_and_batch(), hp


def test_critic_target_does_not_bootstrap_on_terminal_steps():
    ctx, rule, state, batch, hp = _rule_and_batch()
    # with every step terminal, the critic loss is mean (Q - r)^2
    _, m = jax.jit(rule.update)(state, batch, jax.random.PRNGKey(3), hp)
    q = jax.jit(ctx.critic.apply)(state.critic, batch.obs, batch.action)
    np.testing.assert_allclose(m["critic_loss"], jnp.mean((q - batch.rewards[:, 0]) ** 2), rtol=1e-5)


def test_update_moves_targets_by_tau_and_is_traced_once():
    ctx, rule, state, batch, hp = _rule_and_batch("prl")

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, batch, key):
        return rule.update(state, batch, key, hp)

    new, _ = step(state, batch, jax.random.PRNGKey(0))
    new2, _ = step(new, batch, jax.random.PRNGKey(1))  # same shapes: no retrace
    want = jax.tree.map(lambda t, o: 0.995 * t + 0.005 * o, state.critic_target, new.critic)
    chex.assert_trees_all_close(new.critic_target, want, rtol=1e-6)
    chex.assert_trees_all_equal_shapes(new2, state)


# ---- the trainer ------------------------------------------------------------------------

@pytest.mark.slow
def test_vmapped_seeds_equal_separate_runs_and_same_seed_is_identical():
    """The whole trainer, RL actor: 5 seeds vmapped, and the same single-seed program
    called per seed (PRL's own parts, the acting step with its Gumbel noise and the update
    through the selector, are checked the same way below).

    Batched and unbatched matmuls round differently and training amplifies rounding
    (on fo, whose trajectories slide along x = 1, a last-bit difference flips a mode and
    float32 runs part after 1-6 episodes). So the invariant is checked in float64 on a
    smooth single-region plant, over 20 episodes, at the tolerance the arithmetic
    supports: the relative difference starts at 1e-16 and grows about 10x every two
    episodes, and how fast depends on the instruction set XLA:CPU compiles for (measured,
    max over 5 seeds, episode 10 / 20: 2.0e-9 / 1.2e-6 with AVX2, 8.0e-10 / 2.7e-7 with
    SSE4.2). A wrong vmap (a seed's key, buffer or parameters mixed up) shows as the seeds'
    own spread, 1e-1 relative."""
    with jax.enable_x64(True):
        config = Config(actor="rl", **{**SMALL, "a_l": 2, "c_l": 2})
        train = make_train(config, plant=lq_plant())
        hp = config.hparams()
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(5, dtype=jnp.uint32))
        _, vm = jax.jit(jax.vmap(train, (0, None)))(keys, hp)
        single = jax.jit(train)
        loop = [single(keys[i], hp)[1] for i in range(5)]
        again = single(keys[2], hp)[1]
        assert vm["episode"]["train_J"].dtype == jnp.float64
    chex.assert_shape(vm["episode"]["train_J"], (5, 20))
    for i in range(5):
        vm_J, loop_J = vm["episode"]["train_J"][i], loop[i]["episode"]["train_J"]
        np.testing.assert_allclose(vm_J[:10], loop_J[:10], rtol=1e-7)
        np.testing.assert_allclose(vm_J, loop_J, rtol=1e-4)
        np.testing.assert_allclose(vm["eval"]["C"][i, :2], loop[i]["eval"]["C"][:2], rtol=1e-7)
        np.testing.assert_allclose(vm["eval"]["C"][i], loop[i]["eval"]["C"], rtol=1e-4)
    assert len(set(np.round(np.asarray(vm["episode"]["train_J"][:, -1]), 6))) == 5  # seeds differ
    chex.assert_trees_all_equal(loop[2], again)


@pytest.mark.slow
def test_prl_acting_and_update_vmapped_equal_looped():
    """The PRL parts of a training step over 5 seeds (own parameters, own keys), vmapped
    and one seed at a time: the sub-policy each seed picks, its action, and one update
    (critic, actor through the straight-through selector, targets, optimiser states)."""
    ctx, rule, _, batch, hp = _rule_and_batch("prl")
    seeds = jax.random.split(jax.random.PRNGKey(7), 5)
    states = jax.jit(jax.vmap(lambda k: rule.init(k, hp)))(seeds)
    obs = jax.random.normal(jax.random.PRNGKey(8), (5, 2))
    act = lambda state, o, k: ctx.actor.apply(state.actor, o, k, 0.01)
    step = lambda state, k: rule.update(state, batch, k, hp)
    vm_act = jax.device_get(jax.jit(jax.vmap(act))(states, obs, seeds))
    vm_step = jax.device_get(jax.jit(jax.vmap(step))(states, seeds))
    states, obs, seeds = jax.device_get((states, obs, seeds))  # numpy: picking a seed compiles nothing
    one_act, one_step = jax.jit(act), jax.jit(step)
    for i in range(5):
        pick = lambda tree: jax.tree.map(lambda a: a[i], tree)
        u, choice = one_act(pick(states), obs[i], seeds[i])
        np.testing.assert_array_equal(vm_act[1][i], choice)
        np.testing.assert_allclose(vm_act[0][i], u, rtol=1e-6)
        chex.assert_trees_all_close(pick(vm_step), one_step(pick(states), seeds[i]), rtol=1e-5, atol=1e-7)
    assert len(set(np.asarray(vm_act[0][:, 0]).round(6).tolist())) == 5  # the seeds differ


@SMALL_PRL
def test_same_seed_twice_is_identical_in_float32():
    config = Config(actor="prl", **SMALL)
    a, b = run(config, seeds=[3]), run(config, seeds=[3])
    np.testing.assert_array_equal(a.train_J, b.train_J)
    np.testing.assert_array_equal(a.eval_C, b.eval_C)


@pytest.mark.slow
def test_short_fo_training_lowers_cost():
    """Learning is judged on 8 seeds of the tuned set, not on one trajectory's luck: the
    paper's DDPG at 150 episodes leaves some seeds worse than they started (one of 4 ended
    at 21.4 from 8.5 under AVX2), and which ones depends on the instruction set's rounding.
    Measured, 100 episodes: finals 6.91-7.96 (median 7.04) with AVX2, 7.01-7.26 (7.04)
    with SSE4.2, from initial policies at 7.1-150."""
    result = run(Config(plant="fo", actor="rl", episodes=100).with_options("tuned"), seeds=8)
    initial, final = result.eval_C[:, 0], result.final_cost
    assert np.median(final) < 0.7 * np.median(initial), (initial, final)
    assert np.median(final) < 8.0, final  # the optimum 6.60: a median gap below 21 %
    assert np.all(final < 9.0), final     # every seed far below u = 0's 25.5
    assert not result.diverged.any()


@pytest.mark.slow
@LQ64
def test_hyperparameter_grid_is_one_program_and_matches_single_runs():
    # float64 on the LQ plant: the program of test_sharded_run_equals_single_device_run
    with jax.enable_x64(True):
        base = Config(actor="rl", **SMALL)
        configs = [base, base.replace(sigma=0.2, actor_lr=3e-3)]
        grid = run(base, seeds=2, grid=stack_hparams(configs), plant=lq_plant())
        chex.assert_shape(grid.train_J, (2, 2, 20))
        for g, cfg in enumerate(configs):
            # a single run of seeds (0, 1, 0, 1) has the grid's shapes, so it is the same
            # compiled program, fed the config's own hyperparameters for every run
            single = run(cfg, seeds=[0, 1, 0, 1], plant=lq_plant())
            assert single.programs_from == "memory"
            np.testing.assert_array_equal(grid.train_J[g], single.train_J[:2])
            np.testing.assert_array_equal(grid.train_J[g], single.train_J[2:])
            np.testing.assert_array_equal(grid.eval_C[g], single.eval_C[:2])
    assert not np.allclose(grid.train_J[0], grid.train_J[1])


@pytest.mark.slow
def test_n_envs_parallel_rollouts_fill_the_buffer_with_n_envs_starts():
    # 4 rollouts per seed from perturbed x0: each episode stores 4 distinct t = 0 states
    config = Config(actor="rl", n_envs=4, x0_noise=0.3, **{**SMALL, "episodes": 10, "buffer_size": 5000})
    state, metrics = jax.jit(make_train(config))(jax.random.PRNGKey(0))
    obs = np.asarray(state.buffer.obs)
    assert np.all(obs[4000:] == 0) and np.all(obs[:4000, 0] != 0)  # 4 N transitions per episode
    starts = obs[:4000][obs[:4000, 1] == 0, 0]
    assert len(starts) == len(np.unique(starts)) == 10 * 4


@pytest.mark.slow
def test_divergence_is_detected_per_seed():
    # absurd learning rates blow the networks up within the first episodes
    result = run(Config(actor="rl", actor_lr=1e6, critic_lr=1e6, **SMALL), seeds=2)
    assert result.diverged.all()
    assert np.all((result.diverged_at >= 0) & (result.diverged_at < 20))


def test_a_broken_plant_is_refused_before_training():
    system, params = systems.make("fo")
    exploding = system.replace(name="exploding",
                               stage_costs=(lambda p, x, u: 1e38 * (10.0 + u @ u),) * 2)
    with pytest.raises(ValueError, match="plant 'exploding' failed its check: stage cost 0"):
        run(Config(actor="rl", **SMALL), seeds=2, plant=(exploding, params))


@SMALL_PRL
def test_evaluate_reports_trajectory_modes_and_choices():
    result = run(Config(actor="prl", **SMALL), seeds=1)
    seed0 = jax.tree.map(lambda a: a[0], result.actor_params)
    ev = evaluate(result.trainer, seed0)
    np.testing.assert_allclose(ev["cost"], result.final_cost[0], rtol=1e-5)
    chex.assert_shape(ev["states"], (101, 1))
    assert ev["switch_times"] == systems.switch_times(ev["modes"], 0.01)
    assert set(np.unique(ev["choices"]).tolist()) <= {0, 1}
    # the trajectory the trainer stored at the end is the one evaluate replays
    np.testing.assert_allclose(result.final["states"][0], ev["states"], rtol=1e-6)
    np.testing.assert_array_equal(result.final["choices"][0], ev["choices"])
    assert ev["regions_visited"] == sorted(set(ev["modes"].tolist()))


def test_best_label_agreement():
    modes = [0, 0, 1, 1, 1, 2]
    assert best_label_agreement([2, 2, 0, 0, 0, 1], modes, 3, 3) == 1.0
    assert best_label_agreement([0, 0, 0, 0, 0, 0], modes, 3, 3) == 0.5
    # two sub-policies, three regions: 1 -> region 0 (2 steps), 0 -> region 1 (3 steps)
    assert best_label_agreement([1, 1, 0, 0, 0, 0], modes, 2, 3) == pytest.approx(5 / 6)
    # one-to-one: choice 0 -> region 1 (2 steps) and choice 1 -> one step of 0 or 2
    assert best_label_agreement([1, 0, 0, 0, 1, 1], modes, 2, 3) == pytest.approx(3 / 6)


def test_selector_report_gives_no_agreement_for_one_region():
    one = selector_report([0, 0, 0], [1, 1, 1], 2, 2)
    assert one == {"regions_visited": [1], "subpolicies_used": [0], "agreement": None}
    two = selector_report([0, 0, 1, 1], [1, 1, 0, 0], 2, 2)
    assert two["regions_visited"] == [0, 1] and two["agreement"] == 1.0
    # one policy (RL) across two regions: "agreement" would be the time spent in one region
    assert selector_report([0, 0, 0, 0], [1, 1, 0, 0], 1, 2)["agreement"] is None


@pytest.mark.slow
@SMALL_PRL
def test_keep_best_is_the_lowest_evaluation_and_replays_its_cost():
    result = run(Config(actor="prl", **SMALL), seeds=2)
    for s in range(2):
        trained = result.eval_C[s, 1:]  # evaluations after training began
        assert result.best_cost[s] == pytest.approx(trained.min(), rel=1e-6)
        assert result.best_episode[s] == result.eval_episodes[1 + int(np.argmin(trained))]
        best = jax.tree.map(lambda a: a[s], result.best_actor_params)
        assert evaluate(result.trainer, best)["cost"] == pytest.approx(result.best_cost[s], rel=1e-5)
    # evaluating more often draws no randomness (the selector's argmax, no Gumbel noise)
    # and leaves training alone: the same training, the coarse evaluations among the fine
    # ones, kept-best over more policies (the program of the chunked test below)
    fine = run(Config(actor="prl", **{**SMALL, "eval_every": 5}), seeds=2)
    np.testing.assert_array_equal(fine.train_J, result.train_J)
    np.testing.assert_array_equal(fine.final_cost, result.final_cost)
    np.testing.assert_array_equal(fine.eval_C[:, ::2], result.eval_C)
    assert np.all(fine.best_cost <= result.best_cost)
    np.testing.assert_array_equal(fine.best_cost, fine.eval_C[:, 1:].min(axis=1))


@SMALL_PRL
def test_critic_prediction_is_recorded_at_every_evaluation():
    result = run(Config(actor="prl", **SMALL), seeds=1)
    chex.assert_shape(result.eval_metrics["V_pred"], (1, 3))
    critic = jax.tree.map(lambda a: a[0], result.critic_params)
    actor = jax.tree.map(lambda a: a[0], result.actor_params)
    tr = result.trainer
    obs0 = jnp.array([2.0, 0.0])
    want = -float(tr.q_value(critic, obs0, tr.policy(actor, obs0)[0]))
    assert float(result.eval_metrics["V_pred"][0, -1]) == pytest.approx(want, rel=1e-5)


@pytest.mark.parametrize("changes,field", [
    ({"temperature": 0.0}, "temperature"), ({"temperature": -1.0}, "temperature"),
    ({"n_d": 0}, "n_d"), ({"batch_size": 100, "buffer_size": 50}, "batch_size"),
    ({"plant": "hopper"}, "plant"), ({"actor_lr": 0.0}, "actor_lr"),
    ({"critic_lr": -1e-3}, "critic_lr"), ({"episodes": 25}, "episodes"),
    ({"n_envs": 64, "buffer_size": 32, "batch_size": 16}, "n_envs"),
])
def test_config_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=f"Config.{field}"):
        Config(**changes)


def test_unknown_actor_and_rule():
    with pytest.raises(ValueError, match="Config.actor: unknown actor 'ppo'"):
        make_train(Config(actor="ppo"))
    with pytest.raises(ValueError, match="Config.rule: unknown learning rule 'sarsa'"):
        make_train(Config(rule="sarsa"))
    with pytest.raises(ValueError, match="Config.policy_delay=2: rule 'ddpg' updates the actor"):
        make_train(Config(rule="ddpg", policy_delay=2))


@pytest.mark.slow
@LQ64
def test_sharded_run_equals_single_device_run():
    """4 seeds on 2 devices, and 3 (a padded run axis: the same programs), against the 4
    seeds on one device."""
    devices = jax.devices()
    assert len(devices) >= 2, "conftest asks for two host devices (PRL_JAX_HOST_DEVICES)"
    with jax.enable_x64(True):
        config = Config(actor="rl", **SMALL)
        single = run(config, seeds=4, plant=lq_plant(), devices=devices[:1])
        for n_seeds in (4, 3):
            sharded = run(config, seeds=n_seeds, plant=lq_plant())
            assert n_seeds == 4 or sharded.programs_from == "memory"  # the 4 seeds' programs
            chex.assert_shape(sharded.train_J, (n_seeds, 20))
            np.testing.assert_allclose(sharded.train_J, single.train_J[:n_seeds], rtol=1e-4)
            np.testing.assert_allclose(sharded.eval_C, single.eval_C[:n_seeds], rtol=1e-4)


@pytest.mark.slow
@SMALL_PRL
def test_chunked_run_equals_one_program():
    # four blocks of 5 episodes: one chunk each (the program of test_checkpoints' reference
    # run), against one chunk of all four (the keep-best test's finer evaluations)
    config = Config(actor="prl", **{**SMALL, "eval_every": 5})
    seen = []
    chunked = run(config, seeds=2, chunks=4, progress=lambda d, m: seen.append((d, m)))
    whole = run(config, seeds=2)
    assert [(d, m["episodes"]) for d, m in seen] == [(5, 20), (10, 20), (15, 20), (20, 20)]
    # what each chunk measured, per seed: its closing evaluation, its last block's means
    for c, (_, m) in enumerate(seen):
        np.testing.assert_array_equal(m["C"], whole.eval_C[:, c + 1])
        np.testing.assert_array_equal(m["V_pred"], whole.eval_metrics["V_pred"][:, c + 1])
        np.testing.assert_allclose(m["train_J"], whole.train_J[:, 5 * c:5 * c + 5].mean(axis=1), rtol=1e-6)
        np.testing.assert_allclose(m["critic_loss"], whole.episode_metrics["critic_loss"][:, 5 * c:5 * c + 5]
                                   .mean(axis=1), rtol=1e-6)
    np.testing.assert_array_equal(chunked.train_J, whole.train_J)
    np.testing.assert_array_equal(chunked.eval_C, whole.eval_C)
    with pytest.raises(ValueError, match="chunks=3 must divide the 4 evaluation blocks"):
        run(config, seeds=1, chunks=3)


def test_bad_seeds_and_counter_overflow():
    with pytest.raises(ValueError, match="seeds must be"):
        run(Config(actor="rl", **SMALL), seeds=[-1])
    with pytest.raises(ValueError, match="overflow the int32 buffer counter"):
        make_train(Config(actor="rl", episodes=100_000, n_envs=512))


@SMALL_PRL
def test_evaluate_choices_use_the_rollout_observations():
    result = run(Config(actor="prl", **SMALL), seeds=1)
    actor = jax.tree.map(lambda a: a[0], result.actor_params)
    ev = evaluate(result.trainer, actor)
    system = result.trainer.system
    for k in (0, 37, 99):  # the observation of step k is (x_k, k * dt) as env.observe builds it
        obs = systems.observe(system, systems.EnvState(x=jnp.asarray(ev["states"][k]), k=jnp.int32(k)))
        assert int(result.trainer.policy(actor, obs)[1]) == ev["choices"][k]
        np.testing.assert_allclose(result.trainer.policy(actor, obs)[0], ev["controls"][k], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_a_second_identical_run_reuses_its_compiled_programs(monkeypatch):
    config = Config(actor="prl", **SMALL)
    first = run(config, seeds=[5, 6])
    again = run(config, seeds=[5, 6])
    other_hp = run(config.replace(sigma=0.3, temperature=1.0), seeds=[5, 6])  # traced: same programs
    assert again.programs_from == other_hp.programs_from == "memory"
    np.testing.assert_array_equal(first.train_J, again.train_J)
    np.testing.assert_array_equal(first.eval_C, again.eval_C)
    assert not np.array_equal(first.train_J, other_hp.train_J)
    # one seed pads to the two devices' run axis of two: the same programs, and its run
    # is the first of the two-seed run's, bit for bit
    one = run(config, seeds=[5])
    assert one.programs_from == "memory"
    np.testing.assert_array_equal(one.train_J[0], first.train_J[0])
    np.testing.assert_array_equal(one.eval_C[0], first.eval_C[0])
    # static: new programs, asked of prl_jax.program_cache (to trace, or to load from disk)
    # and stopped there: compiling them would test nothing more
    class Asked(Exception):
        pass

    def asked(key, *args):
        raise Asked(key)
    monkeypatch.setattr(program_cache, "compile_cached", asked)
    assert run(config, seeds=[5, 6]).programs_from == "memory"  # what memory holds is not asked for
    with pytest.raises(Asked):
        run(config.replace(n_step=3), seeds=[5, 6])


@pytest.mark.slow
def test_programs_compiled_in_threads_equal_programs_compiled_one_by_one(monkeypatch):
    import prl_jax.execution as T
    config = Config(actor="rl", **SMALL)  # RL: its programs compile in about 2/3 of PRL's time
    threaded = run(config, seeds=[5, 6])  # COMPILE_THREADS = 3, as every run
    monkeypatch.setattr(T, "COMPILE_THREADS", 1)
    monkeypatch.setattr(T, "_PROGRAMS", type(T._PROGRAMS)())  # nothing compiled yet
    monkeypatch.setattr(T, "_TRAINERS", type(T._TRAINERS)())
    monkeypatch.setenv("PRL_JAX_CACHE", "off")  # nor from prl_jax's program cache
    saved = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # no programs from the disk either
    try:
        one_by_one = run(config, seeds=[5, 6])
    finally:
        jax.config.update("jax_enable_compilation_cache", saved)
    assert one_by_one.programs_from == "compiled" and one_by_one.compile_s > 0.5  # not from a cache
    np.testing.assert_array_equal(threaded.train_J, one_by_one.train_J)
    np.testing.assert_array_equal(threaded.eval_C, one_by_one.eval_C)
    chex.assert_trees_all_equal(threaded.actor_params, one_by_one.actor_params)


def test_cache_directory_choice(monkeypatch, tmp_path):
    from prl_jax.compilation_cache import cache_dir
    monkeypatch.setenv("PRL_JAX_CACHE", "off")
    assert cache_dir() is None
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path / "c"))
    assert cache_dir() == str(tmp_path / "c") and (tmp_path / "c").is_dir()
    monkeypatch.delenv("PRL_JAX_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == str(tmp_path / "xdg" / "prl_jax")


@pytest.mark.slow
@LQ64
def test_a_run_on_another_device_does_not_wait_for_a_busy_one():
    """The sweep trains groups side by side, one per device: launching (and finishing) a
    run on device 1 must not queue behind a long run that occupies device 0."""
    from prl_jax.execution import launch
    d = jax.devices()
    with jax.enable_x64(True):
        short, plant = Config(actor="rl", **SMALL), lq_plant()
        # compiled once per device (device 0's is the sharding test's single-device run):
        # the launches below only dispatch
        alone = {device: run(short, seeds=4, plant=plant, devices=[device]) for device in d[:2]}
        # device 0 kept busy by 25 runs queued one behind the other (the same program: a
        # long run of its own would compile one more), 25 times as long as the run on
        # device 1: long enough that a loaded machine cannot finish them first
        busy = [launch(short, seeds=4, plant=plant, devices=d[:1]) for _ in range(25)]
        quick = launch(short, seeds=4, plant=plant, devices=d[1:2]).result()
        assert busy[-1].chunks_done() < len(busy[-1].parts), "the run on device 1 waited for device 0"
        np.testing.assert_array_equal(quick.final_cost, alone[d[1]].final_cost)
        np.testing.assert_array_equal(busy[-1].result().final_cost, quick.final_cost)  # same program, same runs


def test_a_run_with_a_convergence_rule_goes_out_in_chunks_of_at_least_ten_episodes():
    from prl_jax.execution import converging_chunks
    assert converging_chunks(4000, 1) == 400   # 10 blocks of one episode a chunk
    assert converging_chunks(8, 10) == 8       # a block is already 10 episodes
    assert converging_chunks(30, 5) == 15      # 2 blocks of 5
    assert converging_chunks(20, 3) == 5       # 4 blocks of 3 (12 episodes): 4 is the first divisor >= 4
    assert converging_chunks(15, 1) == 1       # no divisor from 10 below 15 but 15 itself: one chunk
    assert converging_chunks(7, 1) == 1        # fewer episodes than 10: one chunk


@pytest.mark.slow
def test_convergence_rule_stops_learning_and_the_run():
    """patience = 20 episodes with a 50 % improvement tolerance: each seed stops where the
    rule computed by hand from its evaluations says; before its stop it is the run without
    the rule; after it the seed learns no more and returns its best evaluated policy (its
    evaluations and final cost are its best cost); and the run ends one evaluation block
    after its last seed stopped."""
    base = Config(actor="rl", **{**SMALL, "episodes": 80})
    rule = base.replace(patience=20.0, patience_tol=0.5)
    # chunks as the rule's; the plain run's program leaves out the stopped runs' choice (Trainer.blocks)
    r, plain = run(rule, seeds=3), run(base, seeds=3, chunks=8)
    per = base.eval_every
    want = [stops_by_hand(r.eval_C[s, 1:], 20.0, 0.5, per) for s in range(3)]
    np.testing.assert_array_equal(r.stopped_at, want)
    assert all(w > 0 for w in want), want  # the case tested: every seed stops
    assert r.episodes_run == min(80, max(want) + per) < 80
    chex.assert_shape(r.train_J, (3, r.episodes_run))
    np.testing.assert_array_equal(r.eval_episodes, np.arange(0, r.episodes_run + 1, per))
    for s, stop in enumerate(want):
        k = stop // per
        np.testing.assert_array_equal(r.eval_C[s, :k + 1], plain.eval_C[s, :k + 1])
        best = np.min(r.eval_C[s, 1:k + 1])
        np.testing.assert_allclose(r.eval_C[s, k + 1:], best, rtol=1e-6)  # its best policy, frozen
        np.testing.assert_allclose(r.final_cost[s], best, rtol=1e-6)
    assert (plain.stopped_at == -1).all() and plain.episodes_run == 80
    # the first evaluation is a new best (the best before it is +inf): no run stops at it,
    # even with a patience of one block and no tolerance (the same program: both traced)
    eager = run(base.replace(patience=float(per), patience_tol=0.0), seeds=3)
    np.testing.assert_array_equal(eager.stopped_at, [stops_by_hand(eager.eval_C[s, 1:], per, 0.0, per) for s in range(3)])
    assert (eager.stopped_at != per).all() and eager.programs_from == "memory"


@pytest.mark.slow
def test_run_s_is_the_runs_own_time():
    """A sweep asks for a group's result when its loop comes round, possibly after it
    ran other work: ``run_s`` ends when the run finished, not when it is read."""
    import time

    from prl_jax.execution import launch
    short = Config(actor="rl", **SMALL)
    run(short, seeds=2)  # compiled: the launch below only dispatches
    job = launch(short, seeds=2)
    jax.block_until_ready(job.ends)
    t_ready = time.perf_counter()
    while time.perf_counter() - t_ready < 1.5:   # other work: runs of a program compiled already
        run(short, seeds=2)
    result = job.result()                         # read 1.5 s after the run ended
    assert result.run_s <= t_ready - job.t_launch + 0.25
