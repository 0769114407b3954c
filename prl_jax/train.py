"""PureJaxRL-style trainer: ``make_train(config)`` returns a pure ``train(key, hp)``.

This module is the pure program only; running it (caches, devices, chunks, ``run``,
``RunResult``) is ``prl_jax.execution``'s.

One run is one program: ``lax.scan`` over blocks of ``eval_every`` episodes, each a scan
over episodes, each a scan over the N environment steps (act with exploration noise,
store, one update of the learning rule once the buffer holds a batch), and a
deterministic evaluation after every block. ``jax.jit(jax.vmap(train, (0, None)))`` trains
all seeds at once; the traced hyperparameters (``Config.hparams()``) are arguments, so a
grid of them x seeds is one program too.

The trainer owns the loop; what is learned and how is the learning rule's
(``prl_jax.rules``). The replay buffer lives in the carry; its write position comes from
the scan indices (see buffer.py), so it is shared by all seeds and never copied.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import buffer as replay
from . import evaluation, systems
from .compilation_cache import cache_dir
from .config import Config, HParams
from .networks import Critic, make_actor
from .rules import LearningRule, RuleContext, exploration, make_rule

__all__ = ["make_trainer", "make_train", "Trainer", "RunnerState", "env_steps", "load_plant", "check_policy"]

#: what moved out of this module, and where to: still importable from here, so that
#: ``from prl_jax.train import Config, run`` (the older spelling) keeps working
_MOVED = {**dict.fromkeys(("run", "launch", "Launched", "RunResult", "cached_trainer", "evaluate", "check_seeds",
                           "check_grid", "run_sharding"), "execution"),
          "load_policy": "records", "cache_dir": "compilation_cache", "use_compilation_cache": "compilation_cache",
          "stack_hparams": "config", "best_label_agreement": "metrics", "selector_report": "metrics"}


def __getattr__(name: str):
    if name in _MOVED:
        import importlib
        return getattr(importlib.import_module(f".{_MOVED[name]}", __package__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_plant(config: Config, plant=None):
    """(system, params) for the config, with its dt override applied."""
    system, params = plant if plant is not None else systems.make(config.plant)
    if config.dt is not None and config.dt != system.dt:
        system = system.replace(dt=config.dt)
    return system, params


def env_steps(config: Config, system=None) -> int:
    """Environment transitions of one run: episodes x N x n_envs."""
    system = load_plant(config)[0] if system is None else system
    return config.episodes * system.n_steps * config.n_envs


class RunnerState(NamedTuple):
    learner: Any            # the learning rule's state
    average: Any            # moving average of the actor's parameters (policy_average > 0)
    buffer: Any
    key: jax.Array
    diverged_at: jax.Array  # first episode with a non-finite metric or parameter, -1 if none
    best_cost: jax.Array    # lowest deterministic cost seen at an evaluation after training began
    best_episode: jax.Array
    best_actor: Any         # the actor parameters that had it
    since_best: jax.Array   # episodes since the best deterministic cost last fell by patience_tol
    stopped_at: jax.Array   # episode at which learning stopped (Config.patience), -1 if it has not


class Trainer(NamedTuple):
    """The pieces of ``train``, for callers that run it in chunks (e.g. the sweep)."""

    start: Callable     # (key, hp) -> (RunnerState, evaluation metrics of the initial policy)
    blocks: Callable    # (state, hp, first_block, n_blocks, stops=True) -> (state, block metrics)
    finish: Callable    # (state, hp) -> {"final", "best": trajectory dicts, "actor": evaluated params,
    #                     "critic": the rule's critic params}
    evaluated: Callable  # (state, hp) -> the actor parameters that are evaluated and returned
    evaluate: Callable  # (actor_params) -> Trajectory of the deterministic policy
    trajectory: Callable  # (actor_params) -> dict: cost, states, controls, modes, choices
    policy: Callable    # (actor_params, obs) -> (u in plant units, choice)
    q_value: Callable   # (critic_params, obs, u in plant units) -> Q
    rule: LearningRule
    n_blocks: int
    system: Any
    params: Any
    actor: Any
    critic: Any
    config: Config


def _tree_finite(tree) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else jnp.bool_(True)


def make_trainer(config: Config, *, actor=None, critic=None, plant=None, rule=None) -> Trainer:
    """Build the pure pieces of a run. ``actor``/``critic`` replace the modules the config
    names (they must follow the protocols of ``prl_jax.networks``); ``plant`` replaces
    ``config.plant`` by a ``(system, params)`` pair; ``rule`` replaces ``config.rule`` by a
    factory ``RuleContext -> LearningRule``."""
    system, params = load_plant(config, plant)
    systems.require_ok(system, params, cache_dir())
    if env_steps(config, system) >= 2 ** 31:
        raise ValueError(f"Config: episodes x steps x n_envs = {config.episodes} x {system.n_steps}"
                         f" x {config.n_envs} transitions overflow the int32 buffer counter")
    actor = make_actor(config, system) if actor is None else actor
    critic = Critic(c_l=config.c_l, c_hid=config.c_hid) if critic is None else critic
    n_steps, n_envs, bs = system.n_steps, config.n_envs, config.batch_size
    obs_dim, n_u = system.obs_dim, system.n_u
    per_block, episodes = config.eval_every, config.episodes
    n_updates = max(env_steps(config, system) // n_envs - -(-bs // n_envs) + 1, 1)
    ctx = RuleContext(config, actor, critic, obs_dim, n_u, n_updates)
    learning = make_rule(ctx) if rule is None else rule(ctx)
    explore = learning.explore or exploration.gaussian(actor, learning.actor_params)
    lo, hi = params.u_low, params.u_high
    t_scale = 1.0 / system.t_f if config.normalize_time else 1.0
    # the first observation, built where it is used (traced: as eager operations here it
    # would compile small programs of its own in every fresh process)
    obs0 = lambda: systems.observe(system, systems.EnvState(x=jnp.asarray(params.x0), k=jnp.int32(0)))
    scales = None
    if config.scaled_obs or config.scaled_reward or config.scaled_x0_noise:
        from .scales import plant_scales
        scales = plant_scales(system, params)
    x_center, x_scale = (scales.x_center, scales.x_scale) if config.scaled_obs else (0.0, 1.0)
    cost_scale = scales.cost_scale if config.scaled_reward else 1.0
    noise_unit = scales.x_scale if config.scaled_x0_noise else 1.0

    def net_obs(obs):
        """What the networks see: (x, t), or the plant's scaled state and t / t_f."""
        x = (obs[..., :-1] - x_center) / x_scale
        return jnp.concatenate([x, obs[..., -1:] * t_scale], axis=-1)

    def to_plant(u):
        return lo + (u + 1.0) * 0.5 * (hi - lo)

    def to_unit(u):
        return 2.0 * (u - lo) / (hi - lo) - 1.0

    def policy(actor_params, obs):
        u, choice = actor.apply(actor_params, net_obs(obs))
        return to_plant(u), choice

    def q_value(critic_params, obs, u):
        """Q in the plant's cost units (the critic learns Q / cost_scale when scaled_reward)."""
        return critic.apply(critic_params, net_obs(obs), to_unit(u)) * cost_scale

    def evaluate(actor_params):
        return systems.rollout_policy(system, params, lambda o: policy(actor_params, o)[0])

    def evaluated(state: RunnerState, hp):
        """The policy that is evaluated and returned: the online actor, or its moving
        average when ``policy_average`` > 0 (Polyak-Ruppert averaging of the iterates);
        once the convergence rule has stopped a run, the best one it evaluated (keep-best:
        it stopped because nothing later beat it)."""
        online = learning.actor_params(state.learner)
        current = jax.tree.map(lambda a, o: jnp.where(hp["policy_average"] > 0, a, o), state.average, online)
        return jax.tree.map(lambda b, c: jnp.where(state.stopped_at >= 0, b, c), state.best_actor, current)

    user_metrics = evaluation.resolve(config)

    def eval_metrics(state: RunnerState, hp):
        """Deterministic cost C of the evaluated policy, the critic's V(x0, 0) for it, and
        the config's own metrics (``prl_jax.evaluation``)."""
        a = evaluated(state, hp)
        o0 = obs0()
        u0 = policy(a, o0)[0]
        critic_params = learning.critic_params(state.learner)
        traj = evaluate(a)
        out = {"C": traj.cost, "V_pred": -q_value(critic_params, o0, u0)}
        if user_metrics:
            view = evaluation.EvalView(a, critic_params, traj, lambda o: policy(a, o)[0],
                                       lambda o, u: q_value(critic_params, o, u), system, params, config, hp)
            out.update(evaluation.compute(user_metrics, view))
        return out

    def trajectory(actor_params):
        traj = evaluate(actor_params)
        obs = systems.observations(system, traj.states)
        return {"cost": traj.cost, "states": traj.states, "controls": traj.controls,
                "modes": traj.modes, "choices": policy(actor_params, obs)[1]}

    def start(key, hp: HParams):
        k_net, key = jax.random.split(key)
        learner = learning.init(k_net, hp)
        record = learning.record(jnp.zeros(obs_dim, params.x0.dtype), jnp.zeros(n_u, params.x0.dtype),
                                 jnp.zeros((), params.x0.dtype), jnp.zeros(obs_dim, params.x0.dtype),
                                 jnp.zeros((), params.x0.dtype))
        buf = replay.init(config.buffer_size, record)
        a = learning.actor_params(learner)
        state = RunnerState(learner, a, buf, key, jnp.int32(-1), jnp.asarray(jnp.inf, params.x0.dtype),
                            jnp.int32(-1), a, jnp.zeros((), params.x0.dtype), jnp.int32(-1))
        return state, eval_metrics(state, hp)

    def episode(hp, carry: RunnerState, ep, stops: bool):
        learner, average, buf, key = carry.learner, carry.average, carry.buffer, carry.key
        key, k_reset = jax.random.split(key)
        progress = ep / max(episodes - 1, 1)  # 0 at the first episode, 1 at the last
        x0_noise = jnp.where(hp["x0_noise"] > 0, hp["x0_noise"] * noise_unit, params.x0_noise)
        plant_params = params.replace(x0_noise=x0_noise * (1.0 - hp["x0_noise_decay"] * progress))
        learning_on = carry.stopped_at < 0  # Config.patience: a stopped run acts but learns no more
        obs, env_state = jax.vmap(system.reset, (0, None))(jax.random.split(k_reset, n_envs), plant_params)

        def env_step(c, k):
            learner, average, buf, env_state, obs, noise, key = c
            key, k_act, k_noise, k_upd, k_sample = jax.random.split(key, 5)
            a, noise = explore(learner, net_obs(obs), noise, k, (k_act, k_noise), hp, progress)
            next_obs, env_state, r, done, _ = jax.vmap(system.step, (None, 0, 0, None))(
                None, env_state, to_plant(a), params)
            count = (ep * n_steps + k) * n_envs  # transitions stored before this step
            buf = replay.add(buf, count, jax.vmap(learning.record)(
                net_obs(obs), a, r / cost_scale, net_obs(next_obs), done.astype(r.dtype)))

            def learn(learner):
                batch = learning.sample(buf, k_sample, count + n_envs)
                return learning.update(learner, batch, k_upd, hp)

            shapes = jax.eval_shape(learn, learner)[1]

            def wait(learner):
                return learner, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

            # the buffer's warm-up is the same for every run, so under the vmap over runs the cond
            # stays one; a per-run condition would make it a select between both branches' whole
            # learner states every step (Trainer.blocks)
            warm = count + n_envs >= bs
            learned, m = jax.lax.cond(warm, learn, wait, learner)
            if stops:  # Config.patience: a stopped run keeps its learner; an exact choice, so a run
                # with the rule is the run without it, bit for bit, until it stops
                keep = lambda new, old: jnp.where(learning_on, new, old)
                learned = jax.tree.map(keep, learned, learner)
                m = jax.tree.map(lambda v: keep(v, jnp.zeros_like(v)), m)
            learner, ready = learned, warm & learning_on
            rate = jnp.where(ready, hp["policy_average"], 0.0)
            average = optax.incremental_update(learning.actor_params(learner), average, rate)
            return (learner, average, buf, env_state, next_obs, noise, key), (r, m, ready)

        (learner, average, buf, _, _, _, key), (rewards, m, ready) = jax.lax.scan(
            env_step, (learner, average, buf, env_state, obs, jnp.zeros((n_envs, n_u), params.x0.dtype), key),
            jnp.arange(n_steps))
        n_ready = jnp.maximum(jnp.sum(ready), 1)
        metrics = {name: jnp.sum(v) / n_ready for name, v in m.items()}  # mean over the updates
        finite = _tree_finite((metrics, learner))
        diverged_at = jnp.where((carry.diverged_at < 0) & ~finite, ep, carry.diverged_at).astype(jnp.int32)
        if "train_J" in metrics:  # found while compiling
            raise ValueError(f"rule {config.rule!r}: its metric 'train_J' is the trainer's own (the training "
                             f"return of each episode); rename it")
        metrics = {"train_J": jnp.mean(jnp.sum(rewards, axis=0)), **metrics}
        return carry._replace(learner=learner, average=average, buffer=buf, key=key,
                              diverged_at=diverged_at), metrics

    def block(hp, state: RunnerState, b, stops: bool):
        state, metrics = jax.lax.scan(lambda c, ep: episode(hp, c, ep, stops), state,
                                      b * per_block + jnp.arange(per_block))
        ev = eval_metrics(state, hp)
        clash = sorted(set(ev) & set(metrics))
        if clash:  # one name per key in the records' evaluations (found while compiling)
            own = sorted(set(clash) & {"C", "V_pred", "train_J"})
            if own:
                whose = f"rule {config.rule!r}" if set(own) & {"C", "V_pred"} else \
                    f"metrics {', '.join(n for n, _ in user_metrics)}"
                raise ValueError(f"{whose}: key(s) {own} are the trainer's own (C and V_pred at every "
                                 f"evaluation, train_J every episode); rename them")
            raise ValueError(f"metrics {', '.join(n for n, _ in user_metrics)}: key(s) {clash} are also "
                             f"metrics of rule {config.rule!r}; rename them")
        better = jnp.isfinite(ev["C"]) & (ev["C"] < state.best_cost)
        # the convergence rule: past `patience` episodes without a gain the run stops learning
        since_best = patience_count(ev["C"], state.best_cost, state.since_best, hp["patience_tol"], per_block)
        stop = (state.stopped_at < 0) & (hp["patience"] > 0) & (since_best >= hp["patience"])
        stopped_at = jnp.where(stop, (b + 1) * per_block, state.stopped_at).astype(jnp.int32)
        pick = lambda new, old: jax.tree.map(lambda a, o: jnp.where(better, a, o), new, old)
        best_episode = jnp.where(better, (b + 1) * per_block, state.best_episode).astype(jnp.int32)
        state = state._replace(best_cost=jnp.where(better, ev["C"], state.best_cost), best_episode=best_episode,
                               best_actor=pick(evaluated(state, hp), state.best_actor),
                               since_best=since_best.astype(state.since_best.dtype), stopped_at=stopped_at)
        return state, (metrics, {**ev, "stopped": stopped_at >= 0})

    def blocks(state: RunnerState, hp: HParams, first_block, n_blocks: int, stops: bool = True):
        """``n_blocks`` evaluation blocks from ``first_block``. ``stops=False`` (static) promises
        that no run's learning is stopped (``Config.patience`` 0 for every run, and no
        population's rule), so the program leaves out the choice, per run and every step,
        between the updated and the frozen learner: a select over the learner's whole state
        (``execution.run`` passes it where every patience is 0; a block of a one-layer Fig. 3
        group runs 0.90-0.96x as long, ``benchmarks/learn_cond.py``). Either way the same
        numbers until a run stops."""
        return jax.lax.scan(lambda c, b: block(hp, c, b, stops), state, first_block + jnp.arange(n_blocks))

    def finish(state: RunnerState, hp: HParams):
        actor_params = evaluated(state, hp)
        # the critic as the rule hands it out (td3 and sac pick one of a stacked pair): in
        # the program, where picking it after the run would compile eager operations
        return {"final": trajectory(actor_params), "best": trajectory(state.best_actor),
                "actor": actor_params, "critic": learning.critic_params(state.learner)}

    return Trainer(start, blocks, finish, evaluated, evaluate, trajectory, policy, q_value, learning,
                   episodes // per_block, system, params, actor, critic, config)


def patience_count(cost, best, since, tol, per_block: int):
    """The convergence rule's count (``Config.patience``) after an evaluation block of
    ``per_block`` episodes that evaluated ``cost``, from the ``best`` cost before it: 0 when
    ``cost`` is finite and below ``best`` by a fraction ``tol`` of it (the first finite cost
    always counts: it falls from +inf), else ``since + per_block``."""
    gained = jnp.isfinite(cost) & (cost < best) & (~jnp.isfinite(best) | (cost < best - tol * jnp.abs(best)))
    return jnp.where(gained, 0.0, since + per_block)


def join_blocks(parts: list, eval0, xp=jnp) -> tuple[dict, dict]:
    """Block outputs ((n_runs, n_blocks, per_block) episode metrics, (n_runs, n_blocks)
    evaluations) of one or more chunks -> episode metrics (n_runs, episodes) and
    evaluations (n_runs, n_evals) with the initial evaluation first. ``xp=numpy`` joins
    host arrays (a finished run's outputs: as eager JAX operations each join would compile
    a small program in every fresh process)."""
    ep = {k: xp.concatenate([p[0][k] for p in parts], axis=1) for k in parts[0][0]}
    ep = {k: v.reshape(v.shape[:1] + (-1,)) for k, v in ep.items()}
    ev = {k: xp.concatenate([eval0[k][:, None]] + [p[1][k] for p in parts], axis=1) for k in eval0}
    return ep, ev


def make_train(config: Config, *, actor=None, critic=None, plant=None, rule=None):
    """``train(key, hp=None) -> (RunnerState, metrics)``, pure and jit-/vmap-able.

    metrics: ``episode`` (each rule metric and ``train_J``, shape (episodes,)), ``eval``
    (``C`` and ``V_pred`` at episodes 0, eval_every, ..., episodes), ``final`` and ``best``
    (trajectory, modes, choices and cost of the final and the best-evaluated policy),
    ``diverged_at``, ``best_episode``.
    """
    trainer = make_trainer(config, actor=actor, critic=critic, plant=plant, rule=rule)

    def train(key, hp: HParams | None = None):
        hp = config.hparams() if hp is None else hp
        state, eval0 = trainer.start(key, hp)
        state, out = trainer.blocks(state, hp, 0, trainer.n_blocks)
        add_axis = lambda t: jax.tree.map(lambda a: a[None], t)
        ep, ev = join_blocks([add_axis(out)], add_axis(eval0))
        metrics = {"episode": jax.tree.map(lambda a: a[0], ep), "eval": jax.tree.map(lambda a: a[0], ev),
                   **{k: v for k, v in trainer.finish(state, hp).items() if k not in ("actor", "critic")},
                   "diverged_at": state.diverged_at, "stopped_at": state.stopped_at,
                   "best_episode": state.best_episode}
        return state, metrics

    train.trainer = trainer
    return train


def check_policy(trainer: Trainer, actor_params, where: str, batched: bool) -> int | None:
    """The policy count of ``actor_params`` (None for one policy) after checking it has the
    trainer's actor parameter structure, with a leading policy axis when ``batched``."""
    if not isinstance(trainer, Trainer):
        raise TypeError(f"{where}: the first argument must be a Trainer (cached_trainer(config), "
                        f"make_trainer(config) or a result's .trainer), got {type(trainer).__name__}")
    # shapes only (an eager jnp.zeros would compile a program in every fresh process)
    obs = jax.ShapeDtypeStruct((1, trainer.system.obs_dim), trainer.params.x0.dtype)
    one = jax.eval_shape(lambda o: trainer.actor.init(jax.random.PRNGKey(0), o), obs)
    try:
        pairs = jax.tree.map(lambda want, got: (want.shape, np.shape(got)), one, actor_params)
    except (ValueError, TypeError):
        raise ValueError(f"{where}: the parameters are not this trainer's actor's (their tree "
                         f"structure differs)") from None
    pairs = jax.tree.leaves(pairs, is_leaf=lambda x: isinstance(x, tuple) and len(x) == 2
                            and isinstance(x[0], tuple))
    if not batched:
        if any(w != g for w, g in pairs):
            lead = {g[:len(g) - len(w)] for w, g in pairs if len(g) >= len(w) and g[len(g) - len(w):] == w}
            if len(lead) == 1 and all(len(g) >= len(w) and g[len(g) - len(w):] == w for w, g in pairs):
                raise ValueError(f"{where}: expected one policy's actor parameters (they have leading axes "
                                 f"{lead.pop()}: pick one policy, e.g. a[0])")
            name, (w, g) = next((n, wg) for n, wg in zip(_leaf_paths(one), pairs) if wg[0] != wg[1])
            raise ValueError(f"{where}: expected one policy's actor parameters; {name} has shape {g}, "
                             f"this actor's is {w}")
        return None
    if all(w == g for w, g in pairs):
        raise ValueError(f"{where}: got one policy's actor parameters; give a batch with a leading policy "
                         f"axis (e.g. jax.tree.map(lambda a: a[None], params))")
    leads = {g[:1] for w, g in pairs if len(g) == len(w) + 1 and g[1:] == w}
    bad = [(n, w, g) for n, (w, g) in zip(_leaf_paths(one), pairs) if len(g) != len(w) + 1 or g[1:] != w]
    if bad and len(leads) <= 1:
        name, w, g = bad[0]   # a leaf that is no batch of this actor's shape
        raise ValueError(f"{where}: {name} has shape {g}, expected (policies,) + {w}, this actor's shape "
                         f"with a leading policy axis")
    if len(leads) != 1:
        raise ValueError(f"{where}: the actor parameters need one common leading policy axis (they have "
                         f"{len(leads)} different ones: {sorted(lead[0] for lead in leads)})")
    return leads.pop()[0]


def _leaf_paths(tree) -> list[str]:
    """Each leaf's path in ``tree``, as jax.tree_util.keystr writes it, in leaf order."""
    return [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_leaves_with_path(tree)]
