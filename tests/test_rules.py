"""Learning rules: n-step targets, the saturation guard, load balancing, TD3, the seam."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from helpers import SMALL, lq_plant

from prl_jax import buffer as replay
from prl_jax.config import Config
from prl_jax.execution import run
from prl_jax.networks import Critic, PiecewiseActor, RLActor
from prl_jax.rules import LearningRule, RuleContext, make_rule, nstep
from prl_jax.rules.actor_loss import balance_penalty, dpg_loss
from prl_jax.train import make_trainer


def _episode_buffer(rewards, capacity=64, n_envs=1):
    """A buffer holding whole episodes of the given rewards, written as the trainer does
    (n_envs records per step); obs[0] = the step's index in its episode, obs[1] = env."""
    rewards = np.asarray(rewards, np.float32)          # (n_envs, episodes, N)
    e, n_ep, N = rewards.shape
    buf = replay.init(capacity, replay.Transition(jnp.zeros(2), jnp.zeros(1), jnp.zeros(()),
                                                  jnp.zeros(2), jnp.zeros(())))
    count = 0
    for ep in range(n_ep):
        for k in range(N):
            obs = jnp.array([[k, env] for env in range(e)], jnp.float32)
            nxt = jnp.array([[k + 1, env] for env in range(e)], jnp.float32)
            batch = replay.Transition(obs, jnp.zeros((e, 1)), jnp.asarray(rewards[:, ep, k]), nxt,
                                      jnp.full((e,), float(k == N - 1)))
            buf = replay.add(buf, count, batch)
            count += e
    return buf, count


def _targets(buf, count, n, stride=1, gamma=1.0, bootstrap=100.0, batch=256):
    b = nstep.sample(buf, jax.random.PRNGKey(0), count, batch, n, stride)
    y = nstep.target(b, gamma, jnp.full((batch,), bootstrap))
    return np.asarray(b.obs), np.asarray(b.next_obs), np.asarray(y)


def test_nstep_at_least_N_is_the_monte_carlo_return():
    r = np.array([[[-1.0, -2.0, -3.0, -4.0, -5.0]]])
    buf, count = _episode_buffer(r)
    for gamma in (1.0, 0.9):
        obs, nxt, y = _targets(buf, count, n=8, gamma=gamma)
        for k in range(5):
            rows = obs[:, 0] == k
            assert rows.any()
            want = sum(gamma ** j * r[0, 0, k + j] for j in range(5 - k))  # no bootstrap past t_f
            np.testing.assert_allclose(y[rows], want, rtol=1e-6)
            np.testing.assert_array_equal(nxt[rows, 0], 5)  # the window ends on the terminal step


def test_nstep_windows_stop_at_the_episode_end_and_bootstrap_inside():
    r = -np.arange(1, 13, dtype=float).reshape(1, 2, 6)   # two episodes of 6 steps
    buf, count = _episode_buffer(r)
    obs, nxt, y = _targets(buf, count, n=3, bootstrap=100.0)
    for k in range(6):
        rows = obs[:, 0] == k
        assert rows.any(), k
        m = min(3, 6 - k)
        boot = 100.0 if k + m < 6 else 0.0
        # the two episodes have different rewards: each row matches one of them exactly
        wants = [sum(r[0, ep, k + j] for j in range(m)) + boot for ep in range(2)]
        assert np.all(np.isclose(y[rows][:, None], np.array(wants)[None]).any(axis=1))
        np.testing.assert_array_equal(nxt[rows, 0], k + m)


def test_nstep_truncates_at_the_write_head():
    r = np.array([[[-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]]])
    buf, _ = _episode_buffer(r)
    # only the first 4 records count as written: a window from step 2 has steps 2, 3 only
    obs, nxt, y = _targets(buf, 4, n=4, bootstrap=10.0)
    rows = obs[:, 0] == 2
    assert rows.any()
    np.testing.assert_allclose(y[rows], -3 - 4 + 10.0)
    np.testing.assert_array_equal(nxt[rows, 0], 4)
    assert set(np.unique(obs[:, 0]).tolist()) <= {0, 1, 2, 3}


def test_nstep_with_parallel_rollouts_follows_its_own_env():
    r = np.stack([-np.ones((1, 4)), -10 * np.ones((1, 4))])  # env 0 costs 1 per step, env 1 10
    buf, count = _episode_buffer(r, n_envs=2)
    obs, nxt, y = _targets(buf, count, n=10, stride=2)
    for env, per_step in ((0, 1.0), (1, 10.0)):
        for k in range(4):
            rows = (obs[:, 0] == k) & (obs[:, 1] == env)
            assert rows.any(), (env, k)
            np.testing.assert_allclose(y[rows], -per_step * (4 - k))
            np.testing.assert_array_equal(nxt[rows, 1], env)


def test_nstep_window_wraps_around_the_circular_buffer():
    r = -np.arange(1, 9, dtype=float).reshape(1, 2, 4)
    buf, count = _episode_buffer(r, capacity=6)  # 8 records into 6 slots
    obs, nxt, y = _targets(buf, count, n=4)
    # the newest episode (rewards -5..-8) is fully kept; its step-0 record sits in slot 4
    rows = (obs[:, 0] == 0)
    assert rows.any()
    np.testing.assert_allclose(y[rows], -5 - 6 - 7 - 8)


def _ddpg_parts(actor, n_step=1):
    config = Config(n_step=n_step, batch_size=16)
    ctx = RuleContext(config, actor, Critic(c_hid=8), obs_dim=2, n_u=1, n_updates=100)
    return config, make_rule(ctx), ctx


def test_one_step_target_is_the_paper_formula_and_a_piece_makes_a_huber_ddpg():
    from prl_jax.rules.ddpg import build, pieces
    config, rule, ctx = _ddpg_parts(RLActor(n_u=1, a_hid=8))
    hp = config.hparams()
    # a variant is one piece replaced: the Huber loss (delta 0.5) in place of the squared error
    huber = build(ctx, pieces(ctx)._replace(critic_loss=lambda q, y: jnp.mean(optax.huber_loss(q, y, delta=0.5))))
    # the actor's loss is a piece too: one that gives the actor no gradient leaves it where it is
    frozen = build(ctx, pieces(ctx)._replace(actor_loss=lambda actor, params, q_fn, obs, key, hp: (
        0.0 * sum(jnp.sum(a) for a in jax.tree.leaves(params)), {"extra": jnp.float32(7.0)})))
    from prl_jax.rules.actor_loss import dpg_loss
    assert pieces(ctx).actor_loss is dpg_loss and pieces(ctx).explore is None and rule.explore is None

    @jax.jit  # one program: eagerly, each of its ~200 operations would compile on its own
    def rule_and_reference():
        state = rule.init(jax.random.PRNGKey(0), hp)
        k = jax.random.split(jax.random.PRNGKey(1), 5)
        rec = replay.Transition(jax.random.normal(k[0], (40, 2)), jax.random.uniform(k[1], (40, 1), minval=-1),
                                -jax.random.uniform(k[2], (40,)), jax.random.normal(k[3], (40, 2)),
                                (jax.random.uniform(k[4], (40,)) < 0.3).astype(jnp.float32))
        buf = replay.add(replay.init(64, jax.tree.map(lambda a: a[0], rec)), 0, rec)
        batch = rule.sample(buf, jax.random.PRNGKey(2), jnp.int32(40))
        # the reference: plain uniform sampling with the same key, and the paper's target
        plain = replay.sample(buf, jax.random.PRNGKey(2), jnp.int32(40), 16)
        _, m = rule.update(state, batch, jax.random.PRNGKey(3), hp)
        _, m_huber = huber.update(state, batch, jax.random.PRNGKey(3), hp)
        s_frozen, m_frozen = frozen.update(state, batch, jax.random.PRNGKey(3), hp)
        nu, _ = ctx.actor.apply(state.actor_target, plain.next_obs)
        y = plain.reward + (1 - plain.done) * ctx.critic.apply(state.critic_target, plain.next_obs, nu)
        q = ctx.critic.apply(state.critic, plain.obs, plain.action)
        return batch.obs, plain.obs, m, m_huber, m_frozen, y, q, (s_frozen.actor, state.actor)

    obs, plain_obs, m, m_huber, m_frozen, y, q, (moved, before) = rule_and_reference()
    chex.assert_trees_all_equal(moved, before)
    assert m_frozen["extra"] == 7.0 and m_frozen["critic_loss"] == m["critic_loss"]  # the critic step as DDPG's
    np.testing.assert_array_equal(obs, plain_obs)  # the same rows as plain uniform sampling
    np.testing.assert_allclose(m["critic_loss"], jnp.mean((q - y) ** 2), rtol=1e-5)
    np.testing.assert_allclose(m["target_mean"], jnp.mean(y), rtol=1e-5)
    e = np.abs(np.asarray(q, np.float64) - np.asarray(y, np.float64))  # Huber, by hand
    assert e.max() > 0.5 > e.min()  # both branches of the loss are exercised
    want = np.where(e <= 0.5, 0.5 * e ** 2, 0.5 * (e - 0.25)).mean()
    np.testing.assert_allclose(m_huber["critic_loss"], want, rtol=1e-5)
    np.testing.assert_allclose(m_huber["target_mean"], m["target_mean"], rtol=1e-6)  # the same target


def test_saturation_guard_brings_a_saturated_actor_back():
    """An actor started at u = -1 (pre-tanh -8) under a critic that wants u = 0.5, with plain
    gradient steps: without the guard tanh' ~ 5e-7 and it stays saturated; with it, it
    leaves saturation and the critic's gradient takes over. (Adam rescales even a 5e-7
    gradient to steps of about its learning rate, so whether the unguarded actor escapes
    then depends on rounding: it did when XLA compiled for SSE4.2.)"""
    actor = RLActor(n_u=1, a_l=1, a_hid=8)
    obs = jax.random.normal(jax.random.PRNGKey(0), (64, 2))
    params = actor.init(jax.random.PRNGKey(1), obs)
    params["params"]["MLP_0"]["Dense_1"]["bias"] = jnp.array([-8.0])
    params["params"]["MLP_0"]["Dense_1"]["kernel"] *= 0.0
    q_fn = lambda o, u: -jnp.sum((u - 0.5) ** 2, axis=-1)
    tx = optax.sgd(0.1)

    @jax.jit
    def step(p, opt, guard):
        hp = {**Config().hparams(), "sat_guard": guard}
        g = jax.grad(lambda p: dpg_loss(actor, p, q_fn, obs, None, hp)[0])(p)
        upd, opt = tx.update(g, opt)
        return optax.apply_updates(p, upd), opt

    def train(guard):
        p, opt = params, tx.init(params)
        for _ in range(300):
            p, opt = step(p, opt, jnp.asarray(guard))
        return np.asarray(actor.apply(p, obs)[0])

    stuck, recovered = train(0.0), train(1.0)
    assert np.all(stuck < -0.999)
    assert np.all(np.abs(recovered) < 0.995)           # out of saturation: |pre-tanh| < ~3
    assert abs(float(np.mean(recovered)) - 0.5) < 0.1  # and on its way to the critic's optimum


@pytest.mark.slow
def test_load_balancing_penalty():
    assert float(balance_penalty([jnp.full((10, 4), 0.25)])) == pytest.approx(0.0, abs=1e-7)
    collapsed = jnp.zeros((10, 4)).at[:, 0].set(1.0)
    assert float(balance_penalty([collapsed])) == pytest.approx(3.0)  # n_d - 1
    actor = PiecewiseActor(n_u=1, n_d=3, a_hid=8)
    obs = jax.random.normal(jax.random.PRNGKey(0), (32, 2))
    p = actor.init(jax.random.PRNGKey(1), obs)
    hp = {**Config().hparams(), "selector_balance": jnp.asarray(1.0)}
    loss, terms = dpg_loss(actor, p, lambda o, u: jnp.zeros(o.shape[:-1]), obs, jax.random.PRNGKey(2), hp)
    # the term is computed from the selector's probabilities on this batch
    _, inter = actor.apply(p, obs, mutable=["intermediates"])
    pbar = np.asarray(inter["intermediates"]["selector_probs"][0]).mean(0)
    np.testing.assert_allclose(terms["selector_balance"], 3 * np.sum(pbar ** 2) - 1, rtol=1e-5)
    np.testing.assert_allclose(loss, terms["selector_balance"], rtol=1e-5)  # Q = 0 here


def test_td3_target_is_the_min_of_twin_critics_at_a_smoothed_action():
    config = Config(rule="td3", batch_size=8, policy_delay=2)
    ctx = RuleContext(config, RLActor(n_u=1, a_hid=8), Critic(c_hid=8), 2, 1, 100)
    rule = make_rule(ctx)
    hp = {**config.hparams(), "target_noise": jnp.asarray(0.0)}
    b = nstep.NStepBatch(obs=jnp.ones((8, 2)), action=jnp.zeros((8, 1)), rewards=jnp.full((8, 1), -1.0),
                         next_obs=jnp.ones((8, 2)) * 0.5, live=jnp.ones((8, 1), bool), done=jnp.zeros(8))

    @jax.jit  # one program instead of ~170 operations compiled one by one
    def two_updates_and_reference():
        s = rule.init(jax.random.PRNGKey(0), hp)
        new, m = rule.update(s, b, jax.random.PRNGKey(1), hp)
        newer, _ = rule.update(new, b, jax.random.PRNGKey(2), hp)
        nu, _ = ctx.actor.apply(s.actor_target, b.next_obs)
        qs = [ctx.critic.apply(jax.tree.map(lambda a: a[i], s.critic_target), b.next_obs, nu) for i in range(2)]
        return s, new, newer, m, qs

    s, new, newer, m, qs = two_updates_and_reference()
    chex.assert_tree_shape_prefix(s.critic, (2,))  # twin critics, stacked
    np.testing.assert_allclose(m["target_mean"], jnp.mean(-1.0 + jnp.minimum(*qs)), rtol=1e-5)
    # the actor waits for policy_delay critic updates
    chex.assert_trees_all_equal(new.actor, s.actor)
    assert not np.allclose(jax.tree.leaves(newer.actor)[0], jax.tree.leaves(s.actor)[0])


def constant_rule(ctx: RuleContext) -> LearningRule:
    """A user rule in a few lines: never learns, counts its updates (the seam's contract)."""
    def init(key, hp):
        return {"actor": ctx.actor.init(key, jnp.zeros((1, ctx.obs_dim))),
                "critic": ctx.critic.init(key, jnp.zeros((1, ctx.obs_dim)), jnp.zeros((1, ctx.n_u))),
                "updates": jnp.zeros((), jnp.int32)}

    def update(state, batch, key, hp):
        return {**state, "updates": state["updates"] + 1}, {"batch_reward": jnp.mean(batch.reward)}

    return LearningRule(init=init, update=update,
                        sample=lambda buf, key, count: replay.sample(buf, key, count, ctx.config.batch_size),
                        actor_params=lambda s: s["actor"], critic_params=lambda s: s["critic"])


@pytest.mark.slow
def test_a_user_rule_by_module_path_plugs_in_without_touching_the_trainer():
    config = Config(actor="rl", rule="test_rules:constant_rule", **{**SMALL, "episodes": 10})
    result = run(config, seeds=1, plant=lq_plant())
    # the rule's own metric reaches the results; its actor never changed
    assert "batch_reward" in result.episode_metrics
    assert np.all(result.episode_metrics["batch_reward"] < 0)
    np.testing.assert_allclose(result.eval_C[0], result.eval_C[0, 0], rtol=1e-6)
    with pytest.raises(ValueError, match="rule 'test_rules:nothing_here'.*no attribute"):
        make_trainer(Config(rule="test_rules:nothing_here"))


def test_sac_squashed_gaussian_log_prob_is_the_change_of_variables_density():
    from prl_jax.rules.sac import pre_tanh_mean, squashed_sample
    mean = jnp.array([[0.3, -1.2], [2.5, 0.0]])
    log_std = jnp.array([-1.0, 0.4])
    eps = jnp.array([[0.7, -1.1], [-2.0, 0.05]])
    a, logp = squashed_sample(mean, log_std, eps)
    # numpy float64: p(a) = prod_i N(atanh a_i; m_i, s_i) / (1 - a_i^2)
    m, s, e = (np.asarray(v, np.float64) for v in (mean, np.exp(log_std), eps))
    z = m + s * e
    want_a = np.tanh(z)
    want = np.sum(-0.5 * ((z - m) / s) ** 2 - np.log(s * np.sqrt(2 * np.pi)) - np.log(1 - want_a ** 2), -1)
    np.testing.assert_allclose(a, want_a, rtol=1e-6)
    np.testing.assert_allclose(logp, want, rtol=1e-5)
    # a saturated actor still has a finite mean
    assert np.all(np.isfinite(pre_tanh_mean(jnp.array([-1.0, 1.0]))))
    np.testing.assert_allclose(pre_tanh_mean(jnp.tanh(jnp.array([0.5, -2.0]))), [0.5, -2.0], rtol=1e-5)


def test_sac_update_soft_target_and_alpha_step_by_hand():
    from prl_jax.rules.sac import pre_tanh_mean, squashed_sample
    config = Config(rule="sac", batch_size=8)
    ctx = RuleContext(config, RLActor(n_u=1, a_hid=8), Critic(c_hid=8), 2, 1, 100)
    rule = make_rule(ctx)
    hp = config.hparams()
    k = jnp.arange(8.0)[:, None]
    obs0, obs1 = jnp.concatenate([k / 8, 1 - k / 8], 1), jnp.concatenate([k / 4, k / 8], 1)
    a0 = jnp.linspace(-0.5, 0.5, 8)[:, None]
    ended = jnp.arange(8) >= 6  # the last two windows end on their first step (a terminal one)
    b = nstep.NStepBatch(obs=obs0, action=a0, rewards=jnp.stack([jnp.full(8, -1.0), jnp.full(8, -0.5)], 1),
                         next_obs=jnp.where(ended[:, None], obs1, obs1 * 0.5), live=jnp.stack([k[:, 0] >= 0, ~ended], 1),
                         done=ended.astype(jnp.float32), steps_obs=jnp.stack([obs0, obs1], 1))
    key = jax.random.PRNGKey(1)

    @jax.jit
    def update_and_pieces():
        s = rule.init(jax.random.PRNGKey(0), hp)
        new, m = rule.update(s, b, key, hp)
        # the draws the update makes for the next states: keys split as in sac.update
        k_next, _, k_steps = jax.random.split(key, 3)
        k_act, k_eps = jax.random.split(k_next)
        u, _ = ctx.actor.apply(s.actor["net"], b.next_obs, k_act, hp["temperature"])
        eps = jax.random.normal(k_eps, u.shape, u.dtype)
        u1, _ = ctx.actor.apply(s.actor["net"], obs1)  # the RL actor draws nothing
        eps1 = jax.random.normal(jax.random.split(k_steps)[1], u1.shape, u1.dtype)
        return s, new, m, u, eps, u1, eps1

    s, new, m, u, eps, u1, eps1 = update_and_pieces()
    # the soft target, by hand in numpy:
    # y = r0 + r1 - alpha log pi(a~1|s1) + min_i Q'_i(s', a') - alpha log pi(a'|s'), with
    # a~1 a fresh draw of the current policy at s1 (not the stored action, an older policy's),
    # and y = r0 where the window ends on its first step (no bonus, no bootstrap)
    a_next, logp_next = squashed_sample(pre_tanh_mean(u), s.actor["log_std"], eps)
    q1, q2 = (np.asarray(ctx.critic.apply(jax.tree.map(lambda p: p[i], s.critics_target), b.next_obs, a_next))
              for i in range(2))
    alpha = float(config.alpha_init)
    std = float(np.exp(s.actor["log_std"][0]))
    e1 = np.asarray(eps1, np.float64)[:, 0]
    z1 = np.arctanh(np.asarray(u1, np.float64)[:, 0]) + std * e1
    logp1 = -0.5 * e1 ** 2 - np.log(std * np.sqrt(2 * np.pi)) - np.log(1 - np.tanh(z1) ** 2)
    y = np.where(np.asarray(ended), -1.0,
                 -1.5 - alpha * logp1 + np.minimum(q1, q2) - alpha * np.asarray(logp_next))
    np.testing.assert_allclose(m["target_mean"], y.mean(), rtol=1e-5)
    np.testing.assert_allclose(m["alpha"], alpha, rtol=1e-6)
    # log_alpha: Adam's first step is lr * sign(gap), gap = mean log pi + entropy_target * n_u
    # (entropy below the target: alpha grows)
    gap = -float(m["entropy"]) + config.entropy_target * 1
    step = float(new.log_alpha - s.log_alpha)
    np.testing.assert_allclose(step, config.critic_lr * np.sign(gap), rtol=1e-4)
    # the policy's std is learned with the actor; no target actor exists
    assert float(s.actor["log_std"][0]) == pytest.approx(config.log_std_init)
    assert float(new.actor["log_std"][0]) != float(s.actor["log_std"][0])
    assert not hasattr(new, "actor_target")


@pytest.mark.slow
def test_sac_explores_by_sampling_its_policy_and_evaluates_its_mean():
    config = Config(actor="rl", rule="sac", **{**SMALL, "episodes": 10})
    trainer = make_trainer(config, plant=lq_plant())
    state, _ = trainer.start(jax.random.PRNGKey(0), config.hparams())
    learner = state.learner
    obs = jnp.zeros((4096, trainer.system.obs_dim))
    a, noise = trainer.rule.explore(learner, obs, jnp.zeros((4096, 1)), 0,
                                    (jax.random.PRNGKey(1), jax.random.PRNGKey(2)), config.hparams(), 0.0)
    mu, _ = trainer.actor.apply(trainer.rule.actor_params(learner), obs)
    z = np.arctanh(np.asarray(a))
    # the samples are N(atanh mu, exp(log_std)^2) before the squash, and no AR(1) carry is used
    np.testing.assert_allclose(z.mean(), np.arctanh(np.asarray(mu)).mean(), atol=4 * np.exp(config.log_std_init) / 64)
    np.testing.assert_allclose(z.std(), np.exp(config.log_std_init), rtol=0.05)
    np.testing.assert_array_equal(noise, 0.0)
    with pytest.raises(ValueError, match="rule 'sac' updates the actor at every critic update"):
        make_trainer(config.replace(policy_delay=2), plant=lq_plant())


@pytest.mark.slow
@pytest.mark.parametrize("rule", ["td3", "sac"])
def test_twin_critic_rules_return_each_runs_own_critic(rule):
    # critic_params picks the first of a stacked pair: applied per run, not to the batch
    # (TD3's programs are test_program_cache's fresh-process test's: 3 seeds pad to its 4)
    config = Config(actor="rl", rule=rule, **{**SMALL, "episodes": 10})
    r = run(config, seeds=3)
    chex.assert_tree_shape_prefix(r.critic_params, (3,))
    obs0 = jnp.array([2.0, 0.0])  # fo's x0 = 2 at t = 0
    for s in range(3):
        pick = lambda tree: jax.tree.map(lambda a: a[s], tree)
        u0 = r.trainer.policy(pick(r.actor_params), obs0)[0]
        v = -r.trainer.q_value(pick(r.critic_params), obs0, u0)
        np.testing.assert_allclose(v, r.eval_metrics["V_pred"][s, -1], rtol=1e-4)
