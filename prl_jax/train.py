"""PureJaxRL-style DDPG trainer: ``make_train(config)`` returns a pure ``train(key, hp)``.

One run is one program: ``lax.scan`` over blocks of ``eval_every`` episodes, each a scan
over episodes, each a scan over the N environment steps (act with exploration noise,
store, one DDPG update once the buffer holds a batch), and a deterministic evaluation
after every block. ``jax.jit(jax.vmap(train))(keys)`` trains all seeds at once; the
hyperparameters that change no shape (``HParams``) are traced, so
``vmap(vmap(train, (0, None)), (None, 0))`` trains a grid of them x seeds in one program.

The replay buffer lives in the carry; its write position comes from the scan indices
(see buffer.py), so it is shared by all seeds and never copied.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import buffer as replay
from . import systems
from .ddpg import HParams, Learner, init_learner, make_nets, update
from .networks import Critic, PiecewiseActor, RLActor

ALGOS = ("rl", "prl")


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a run needs. Defaults follow SPEC §3 (authors' code where marked)."""

    plant: str = "fo"
    algo: str = "prl"            # "rl" | "prl" (any label when a custom actor is passed)
    episodes: int = 200
    # shapes (one compile per distinct combination)
    a_l: int = 2
    a_hid: int = 64
    batch_size: int = 64
    c_l: int = 2
    c_hid: int = 64
    n_d: int | None = None       # PRL sub-policies; None = number of plant regions
    buffer_size: int = 50_000
    n_envs: int = 1              # parallel rollouts per seed (each step adds n_envs transitions)
    eval_every: int = 10
    # traced hyperparameters (vmapped together with the seeds)
    actor_lr: float = 1e-3
    critic_lr: float = 2e-3
    tau: float = 0.005
    sigma: float = 0.05          # exploration std in normalised action units
    temperature: float = 0.01    # Gumbel-softmax T
    gamma: float = 1.0
    # environment options
    x0_noise: float = 0.0        # std of a Gaussian perturbation of x0 at every reset
    normalize_time: bool = False  # feed t / t_f instead of t to the networks
    dt: float | None = None      # override the plant's dt (None = plant default, 0.01)

    def __post_init__(self):
        def need(cond, field, msg):
            if not cond:
                raise ValueError(f"Config.{field}: {msg}, got {getattr(self, field)!r}")

        for f in ("episodes", "a_l", "a_hid", "batch_size", "c_l", "c_hid", "buffer_size",
                  "n_envs", "eval_every"):
            need(isinstance(getattr(self, f), int) and getattr(self, f) >= 1, f,
                 "must be a positive integer")
        need(self.n_d is None or (isinstance(self.n_d, int) and self.n_d >= 1), "n_d",
             "must be an integer >= 1 (or None for the number of regions)")
        need(self.batch_size <= self.buffer_size, "batch_size",
             f"must not exceed buffer_size={self.buffer_size}")
        need(self.n_envs <= self.buffer_size, "n_envs",
             f"must not exceed buffer_size={self.buffer_size} (one step's transitions must fit)")
        need(self.episodes % self.eval_every == 0, "episodes",
             f"must be a multiple of eval_every={self.eval_every}")
        for f in ("actor_lr", "critic_lr", "temperature"):
            v = getattr(self, f)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, f, "must be > 0")
        need(0 < self.tau <= 1, "tau", "must be in (0, 1]")
        need(self.sigma >= 0 and math.isfinite(self.sigma), "sigma", "must be >= 0")
        need(0 <= self.gamma <= 1, "gamma", "must be in [0, 1]")
        need(self.x0_noise >= 0, "x0_noise", "must be >= 0")
        need(self.dt is None or (math.isfinite(self.dt) and self.dt > 0), "dt", "must be > 0")
        need(isinstance(self.plant, str) and bool(self.plant), "plant", "must be a plant name")
        need(":" in self.plant or self.plant in systems.names(), "plant",
             f"unknown plant; known plants: {', '.join(systems.names())} "
             f"(or give 'package.module:attribute')")
        need(isinstance(self.algo, str) and bool(self.algo), "algo", "must be a string")

    def hparams(self) -> HParams:
        """The traced hyperparameters of this config, as scalars of JAX's default float."""
        return HParams(*(jnp.asarray(float(getattr(self, f))) for f in HParams._fields))

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def load_plant(config: Config, plant=None):
    """(system, params) for the config: the plant's dt/x0_noise overrides applied."""
    system, params = plant if plant is not None else systems.make(config.plant)
    if config.dt is not None and config.dt != system.dt:
        system = system.replace(dt=config.dt)
    if config.x0_noise:
        params = params.replace(x0_noise=jnp.asarray(config.x0_noise, params.x0.dtype))
    return system, params


def env_steps(config: Config, system=None) -> int:
    """Environment transitions of one run: episodes x N x n_envs."""
    system = load_plant(config)[0] if system is None else system
    return config.episodes * system.n_steps * config.n_envs


def default_actor(config: Config, system) -> Any:
    if config.algo == "rl":
        return RLActor(n_u=system.n_u, a_l=config.a_l, a_hid=config.a_hid)
    if config.algo == "prl":
        return PiecewiseActor(n_u=system.n_u, n_d=config.n_d or system.n_regions,
                              a_l=config.a_l, a_hid=config.a_hid)
    raise ValueError(f"Config.algo: unknown algorithm {config.algo!r}; choose one of "
                     f"{', '.join(ALGOS)} or pass actor=")


class RunnerState(NamedTuple):
    learner: Learner
    buffer: replay.Transition
    key: jax.Array
    diverged_at: jax.Array  # first episode with a non-finite loss or parameter, -1 if none


class Trainer(NamedTuple):
    """The pieces of ``train``, for callers that run it in chunks (e.g. the sweep)."""

    init: Callable      # (key, hp) -> RunnerState
    start: Callable     # (key, hp) -> (RunnerState, deterministic cost of the initial policy)
    blocks: Callable    # (state, hp, first_block, n_blocks) -> (state, block metrics)
    evaluate: Callable  # (actor_params) -> Trajectory of the deterministic policy
    policy: Callable    # (actor_params, obs) -> (u in plant units, choice)
    q_value: Callable   # (critic_params, obs, u in plant units) -> Q
    n_blocks: int
    system: Any
    params: Any
    actor: Any
    critic: Any


def _tree_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def make_trainer(config: Config, *, actor=None, critic=None, plant=None) -> Trainer:
    """Build the pure pieces of a run. ``actor``/``critic`` replace the default modules
    (they must follow the protocols of ``prl_jax.networks``); ``plant`` replaces
    ``config.plant`` by a ``(system, params)`` pair."""
    system, params = load_plant(config, plant)
    if env_steps(config, system) >= 2 ** 31:
        raise ValueError(f"Config: episodes x steps x n_envs = {config.episodes} x {system.n_steps}"
                         f" x {config.n_envs} transitions overflow the int32 buffer counter")
    actor = default_actor(config, system) if actor is None else actor
    critic = Critic(c_l=config.c_l, c_hid=config.c_hid) if critic is None else critic
    n_steps, n_envs, bs = system.n_steps, config.n_envs, config.batch_size
    obs_dim, n_u = system.obs_dim, system.n_u
    per_block = config.eval_every
    lo, hi = params.u_low, params.u_high
    t_scale = 1.0 / system.t_f if config.normalize_time else 1.0

    def net_obs(obs):
        return obs.at[..., -1].multiply(t_scale)

    def to_plant(u):
        return lo + (u + 1.0) * 0.5 * (hi - lo)

    def to_unit(u):
        return 2.0 * (u - lo) / (hi - lo) - 1.0

    def policy(actor_params, obs):
        u, choice = actor.apply(actor_params, net_obs(obs))
        return to_plant(u), choice

    def q_value(critic_params, obs, u):
        return critic.apply(critic_params, net_obs(obs), to_unit(u))

    def evaluate(actor_params):
        return systems.rollout_policy(system, params, lambda o: policy(actor_params, o)[0])

    def init(key, hp: HParams) -> RunnerState:
        k_net, key = jax.random.split(key)
        nets = make_nets(actor, critic, hp)
        learner = init_learner(nets, k_net, obs_dim, n_u)
        buf = replay.init(config.buffer_size, obs_dim, n_u, params.x0.dtype)
        return RunnerState(learner, buf, key, jnp.int32(-1))

    def start(key, hp: HParams):
        state = init(key, hp)
        return state, evaluate(state.learner.actor).cost

    def episode(hp, nets, carry: RunnerState, ep):
        learner, buf, key, diverged_at = carry
        key, k_reset = jax.random.split(key)
        obs, env_state = jax.vmap(system.reset, (0, None))(jax.random.split(k_reset, n_envs), params)

        def env_step(c, k):
            learner, buf, env_state, obs, key = c
            key, k_act, k_noise, k_upd, k_sample = jax.random.split(key, 5)
            u, _ = actor.apply(learner.actor, net_obs(obs), k_act, hp.temperature)
            a = jnp.clip(u + hp.sigma * jax.random.normal(k_noise, u.shape, u.dtype), -1.0, 1.0)
            next_obs, env_state, r, done, _ = jax.vmap(system.step, (None, 0, 0, None))(
                None, env_state, to_plant(a), params)
            count = (ep * n_steps + k) * n_envs  # transitions stored before this step
            buf = replay.add(buf, count, replay.Transition(
                net_obs(obs), a, r, net_obs(next_obs), done.astype(r.dtype)))

            def learn(learner):
                batch = replay.sample(buf, k_sample, count + n_envs, bs)
                return update(nets, learner, batch, k_upd, hp)

            def wait(learner):
                zero = jnp.zeros((), r.dtype)
                return learner, {"critic_loss": zero, "actor_loss": zero}

            learner, losses = jax.lax.cond(count + n_envs >= bs, learn, wait, learner)
            return (learner, buf, env_state, next_obs, key), (r, losses)

        (learner, buf, _, _, key), (rewards, losses) = jax.lax.scan(
            env_step, (learner, buf, env_state, obs, key), jnp.arange(n_steps))
        finite = (jnp.isfinite(losses["critic_loss"]).all() & jnp.isfinite(losses["actor_loss"]).all()
                  & _tree_finite((learner.actor, learner.critic)))
        diverged_at = jnp.where((diverged_at < 0) & ~finite, ep, diverged_at).astype(jnp.int32)
        metrics = {"train_J": jnp.mean(jnp.sum(rewards, axis=0)),
                   "critic_loss": jnp.mean(losses["critic_loss"]),
                   "actor_loss": jnp.mean(losses["actor_loss"])}
        return RunnerState(learner, buf, key, diverged_at), metrics

    def block(hp, state: RunnerState, b):
        nets = make_nets(actor, critic, hp)
        state, metrics = jax.lax.scan(lambda c, ep: episode(hp, nets, c, ep), state,
                                      b * per_block + jnp.arange(per_block))
        metrics["eval_C"] = evaluate(state.learner.actor).cost
        return state, metrics

    def blocks(state: RunnerState, hp: HParams, first_block, n_blocks: int):
        return jax.lax.scan(lambda c, b: block(hp, c, b), state,
                            first_block + jnp.arange(n_blocks))

    return Trainer(init, start, blocks, evaluate, policy, q_value, config.episodes // per_block,
                   system, params, actor, critic)


def flatten_block_metrics(metrics: dict) -> dict:
    """(n_blocks, per_block) episode metrics -> (episodes,); eval_C stays per block."""
    out = {k: v.reshape(v.shape[:-2] + (-1,)) if k != "eval_C" else v for k, v in metrics.items()}
    return out


def make_train(config: Config, *, actor=None, critic=None, plant=None):
    """``train(key, hp=None) -> (RunnerState, metrics)``, pure and jit-/vmap-able.

    metrics: ``train_J``, ``critic_loss``, ``actor_loss`` per episode (episodes,);
    ``eval_C`` (n_evals,) the deterministic cost at episodes 0, eval_every, ..., episodes;
    ``diverged_at`` (first episode with a non-finite loss/parameter, -1 if none).
    """
    trainer = make_trainer(config, actor=actor, critic=critic, plant=plant)

    def train(key, hp: HParams | None = None):
        hp = config.hparams() if hp is None else hp
        state, eval0 = trainer.start(key, hp)
        state, metrics = trainer.blocks(state, hp, 0, trainer.n_blocks)
        metrics = flatten_block_metrics(metrics)
        metrics["eval_C"] = jnp.concatenate([eval0[None], metrics["eval_C"]])
        metrics["diverged_at"] = state.diverged_at
        return state, metrics

    train.trainer = trainer
    return train


# ---------------------------------------------------------------------------------------
# Python entry point


@dataclasses.dataclass
class RunResult:
    """Per-seed results of ``run`` as numpy arrays (leading axes: [grid,] seeds)."""

    config: Config
    seeds: list[int]
    train_J: np.ndarray        # (..., episodes) training return, with exploration noise
    eval_episodes: np.ndarray  # (n_evals,)
    eval_C: np.ndarray         # (..., n_evals) deterministic cost
    final_cost: np.ndarray     # (...,) deterministic cost of the final policy
    diverged_at: np.ndarray    # (...,) first non-finite episode, -1 if none
    critic_loss: np.ndarray
    actor_loss: np.ndarray
    actor_params: Any          # pytree, leaves stacked over the leading axes
    critic_params: Any
    compile_s: float
    run_s: float
    trainer: Trainer = dataclasses.field(repr=False, default=None)

    @property
    def eval_J(self) -> np.ndarray:
        return -self.eval_C

    @property
    def diverged(self) -> np.ndarray:
        return self.diverged_at >= 0


def stack_hparams(configs: list[Config]) -> HParams:
    """Stack the traced hyperparameters of shape-compatible configs along a new axis."""
    return HParams(*(jnp.asarray([float(getattr(c, f)) for c in configs])
                     for f in HParams._fields))


def run_sharding(n_runs: int, devices=None):
    """A 1-D mesh over ``devices`` (default: all of ``jax.devices()``) for the run axis,
    and the padded run count (a multiple of the device count)."""
    devices = list(jax.devices() if devices is None else devices)
    mesh = jax.sharding.Mesh(np.array(devices), ("runs",))
    padded = -(-n_runs // len(devices)) * len(devices)
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs")), padded


def _global_array(a, sharding) -> jax.Array:
    """An array laid out by ``sharding`` from the same host data on every process (with
    ``jax.distributed.initialize`` each process supplies only its addressable shards)."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def _to_host(a) -> np.ndarray:
    """The whole array on this host (gathered from the other processes of a cluster)."""
    if jax.process_count() > 1 and isinstance(a, jax.Array) and not a.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(a, tiled=True))
    return np.asarray(a)


def run(config: Config, seeds: int | list[int] = 5, *, grid: HParams | None = None,
        actor=None, critic=None, plant=None, chunks: int = 1, devices=None,
        progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Train ``seeds`` (a count, 0..n-1, or a list of ints) in one compiled program.

    With ``grid`` (an ``HParams`` of 1-D arrays, e.g. from ``stack_hparams``) the grid x
    seeds is one program and every array gets a leading grid axis. Internally all runs
    (grid x seeds) form one vmapped run axis, sharded across ``devices`` (default: every
    device JAX sees; on a CPU, ``import prl_jax`` makes one host device per core), padded
    to a multiple of the device count. ``chunks`` > 1 runs the episodes in that many calls
    of the same compiled program (carry passed along, results identical) and calls
    ``progress(episodes_done, episodes)`` after each.
    """
    seed_list = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if not seed_list or min(seed_list) < 0 or max(seed_list) >= 2 ** 32:
        raise ValueError(f"run: seeds must be a count >= 1 or a non-empty list of integers in "
                         f"[0, 2**32), got {seeds!r}")
    trainer = make_trainer(config, actor=actor, critic=critic, plant=plant)
    n_blocks = trainer.n_blocks
    if not (isinstance(chunks, int) and 1 <= chunks <= n_blocks and n_blocks % chunks == 0):
        raise ValueError(f"run: chunks={chunks!r} must divide the {n_blocks} evaluation blocks")
    per_chunk = n_blocks // chunks
    hp = config.hparams() if grid is None else grid
    n_grid = 1 if grid is None else int(np.shape(grid.actor_lr)[0])
    n_seeds = len(seed_list)
    n_runs = n_grid * n_seeds
    sharding, padded = run_sharding(n_runs, devices)
    # run r = (grid g, seed s) with r = g * n_seeds + s; padding repeats the last run
    take = np.minimum(np.arange(padded), n_runs - 1)
    seeds_flat = np.tile(np.asarray(seed_list, np.uint32), n_grid)[take]
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds_flat))
    hp_flat = jax.tree.map(lambda v: jnp.repeat(jnp.broadcast_to(jnp.asarray(v), (n_grid,)),
                                                n_seeds)[take], hp)
    keys, hp_flat = jax.tree.map(lambda a: _global_array(a, sharding), (keys, hp_flat))

    chunk = lambda s, h, b: trainer.blocks(s, h, b, per_chunk)
    # every array carries the run axis first: one sharding for all of them, in and out,
    # so each chunk's carry is already where the next chunk wants it
    replicated = jax.sharding.NamedSharding(sharding.mesh, jax.sharding.PartitionSpec())
    t0 = time.perf_counter()
    start_c = jax.jit(jax.vmap(trainer.start), in_shardings=sharding, out_shardings=sharding
                      ).lower(keys, hp_flat).compile()
    state_shapes = start_c.out_info[0]  # lower the chunk before running anything
    chunk_c = jax.jit(jax.vmap(chunk, (0, 0, None)), donate_argnums=0,
                      in_shardings=(sharding, sharding, replicated), out_shardings=sharding
                      ).lower(state_shapes, hp_flat, jnp.int32(0)).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, eval0 = start_c(keys, hp_flat)
    parts = []
    for c in range(chunks):
        state, metrics = chunk_c(state, hp_flat, jnp.int32(c * per_chunk))
        parts.append(metrics)
        if progress is not None:
            jax.block_until_ready(metrics)
            progress((c + 1) * per_chunk * config.eval_every, config.episodes)
    jax.block_until_ready(state)
    run_s = time.perf_counter() - t0

    lead = (n_seeds,) if grid is None else (n_grid, n_seeds)
    unflat = lambda a: _to_host(a)[:n_runs].reshape(lead + np.shape(a)[1:])
    m = {k: np.concatenate([_to_host(p[k]) for p in parts], axis=1) for k in parts[0]}
    m = jax.tree.map(unflat, flatten_block_metrics(m))
    eval_C = np.concatenate([unflat(eval0)[..., None], m["eval_C"]], axis=-1)
    return RunResult(
        config=config, seeds=seed_list, train_J=m["train_J"],
        eval_episodes=np.arange(0, config.episodes + 1, config.eval_every),
        eval_C=eval_C, final_cost=eval_C[..., -1], diverged_at=unflat(state.diverged_at),
        critic_loss=m["critic_loss"], actor_loss=m["actor_loss"],
        actor_params=jax.tree.map(unflat, state.learner.actor),
        critic_params=jax.tree.map(unflat, state.learner.critic),
        compile_s=compile_s, run_s=run_s, trainer=trainer)


def best_label_agreement(choices, modes, n_choices: int, n_regions: int) -> float:
    """Fraction of steps where the acting sub-policy matches the plant's region, under
    the best one-to-one relabelling of sub-policies (their numbering is arbitrary).
    Exhaustive over relabellings up to 7 labels, greedy beyond."""
    choices, modes = np.asarray(choices), np.asarray(modes)
    n = max(n_choices, n_regions)
    confusion = np.zeros((n, n))
    np.add.at(confusion, (choices, modes), 1)
    if n <= 7:
        best = max(confusion[np.arange(n), list(p)].sum() for p in itertools.permutations(range(n)))
    else:
        best, c = 0.0, confusion.copy()
        for _ in range(n):
            i, j = np.unravel_index(np.argmax(c), c.shape)
            best += c[i, j]
            c[i, :], c[:, j] = -1, -1
    return float(best / max(len(modes), 1))


def evaluate(trainer: Trainer, actor_params) -> dict:
    """Deterministic evaluation of one policy (SPEC §4): trajectory, modes, switching
    times, the acting sub-policy per step and its agreement with the plant's region."""
    traj = jax.jit(trainer.evaluate)(actor_params)
    states = np.asarray(traj.states)
    system = trainer.system

    def choice(x, k):  # the observation exactly as the rollout built it
        return trainer.policy(actor_params, systems.observe(system, systems.EnvState(x=x, k=k)))[1]

    choices = jax.jit(jax.vmap(choice))(traj.states[:-1], jnp.arange(system.n_steps, dtype=jnp.int32))
    choices, modes = np.asarray(choices), np.asarray(traj.modes)
    n_choices = getattr(trainer.actor, "n_d", 1)
    return {
        "cost": float(traj.cost), "J": -float(traj.cost),
        "times": np.arange(system.n_steps + 1) * system.dt,
        "states": states, "controls": np.asarray(traj.controls), "modes": modes,
        "switch_times": systems.switch_times(modes, system.dt),
        "choices": choices,
        "agreement": best_label_agreement(choices, modes, max(n_choices, int(choices.max()) + 1),
                                          system.n_regions),
    }
