"""Executing runs: compiled programs cached and reused, runs laid out on devices, chunks
dispatched asynchronously, results gathered (``run``, ``launch``, ``RunResult``).

``prl_jax.train`` builds the pure program (``make_trainer``: start, blocks, finish);
this module runs it: ``cached_trainer`` builds a trainer once per static configuration,
``_programs`` lowers and compiles its three programs for a device layout, ``launch``
flattens grid x seeds into one run axis sharded over the devices and dispatches the
chunks (with checkpoints and the convergence rule between them), ``run`` waits for the
``RunResult``. Process-level settings live apart: the device count in
``prl_jax.devices``, the compilation cache in ``prl_jax.compilation_cache``.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import program_cache, systems
from .compilation_cache import use_compilation_cache
from .config import CONVERGENCE_FIELDS, Config, HParams, field_problem
from .devices import use_host_devices
from .metrics import selector_report
from .networks import actor_info
from .threefry import use_unrolled_threefry
from .train import Trainer, check_policy, join_blocks, load_plant, make_trainer

__all__ = ["run", "launch", "Launched", "RunResult", "cached_trainer", "evaluate", "check_seeds", "check_grid",
           "run_sharding"]


@dataclasses.dataclass
class RunResult:
    """Per-run results of ``run`` as numpy arrays (leading axes: [grid,] seeds)."""

    config: Config
    seeds: list[int]
    episode_metrics: dict      # name -> (..., episodes): train_J (with exploration noise) and
                               # the rule's metrics (critic_loss, actor_loss, ...), per episode
    eval_episodes: np.ndarray  # (n_evals,)
    eval_metrics: dict         # "C" (deterministic cost), "V_pred" (critic's V(x0, 0)): (..., n_evals)
    final: dict                # final policy: cost, states, controls, modes, choices
    best: dict                 # the best-evaluated policy (keep-best), same keys
    best_episode: np.ndarray   # (...,) episode whose evaluation was best
    diverged_at: np.ndarray    # (...,) first non-finite episode, -1 if none
    actor_params: Any          # pytree, leaves stacked over the leading axes
    critic_params: Any
    best_actor_params: Any
    compile_s: float
    run_s: float
    n_devices: int = 1         # devices the run axis was sharded over (see prl_jax.devices)
    trainer: Trainer = dataclasses.field(repr=False, default=None)
    stopped_at: np.ndarray | None = None  # (...,) episode at which learning stopped (Config.patience), -1 if never
    episodes_run: int = 0      # episodes the program ran: config.episodes, or fewer when every run stopped
    population: dict | None = None  # Config.population_every > 0: per run and evaluation block,
                               # "source" (the run it copied at that block's step, -1 if none) and
                               # each explored field's value after the block, (..., n_blocks)
    programs_from: str = "compiled"  # where the programs came from: "compiled", "memory" (this
                               # process built them before) or "disk" (prl_jax.program_cache)

    @property
    def train_J(self) -> np.ndarray:
        return self.episode_metrics["train_J"]

    @property
    def eval_C(self) -> np.ndarray:
        return self.eval_metrics["C"]

    @property
    def eval_J(self) -> np.ndarray:
        return -self.eval_C

    @property
    def final_cost(self) -> np.ndarray:
        return self.final["cost"]

    @property
    def best_cost(self) -> np.ndarray:
        return self.best["cost"]

    @property
    def diverged(self) -> np.ndarray:
        return self.diverged_at >= 0


# ---------------------------------------------------------------------------------------
# compiled programs are reused: in the process by the static part of the configuration,
# across processes by JAX's persistent compilation cache

_TRAINERS: OrderedDict[tuple, tuple] = OrderedDict()
_PROGRAMS: OrderedDict[tuple, tuple] = OrderedDict()
_MAX_CACHED = 32


def remember(cache: OrderedDict, key, build: Callable, limit: int = _MAX_CACHED):
    """``cache[key]``, built by ``build()`` when missing, the ``limit`` most recently used
    kept. A key naming an object by ``id`` is safe only if its value holds the object (so
    its id is not reused while the entry lives)."""
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = cache[key] = build()
    while len(cache) > limit:
        cache.popitem(last=False)
    return value


def cached_trainer(config: Config, *, actor=None, critic=None, plant=None, rule=None) -> Trainer:
    """``make_trainer``, built once per distinct static configuration in this process:
    the config's static fields, the plant's fingerprint (``systems.fingerprint``: its
    functions and parameters), and the identity of any actor, critic or rule passed in.
    The traced hyperparameters are arguments of the programs, so they never miss."""
    system, params = load_plant(config, plant)
    key = (type(config), config.static_key(), systems.fingerprint(system, params),
           *(None if obj is None else id(obj) for obj in (actor, critic, rule)))
    entry = remember(_TRAINERS, key, lambda: (
        make_trainer(config, actor=actor, critic=critic, plant=(system, params), rule=rule),
        (actor, critic, rule)))  # holding the objects keeps their ids from being reused
    return entry[0]


def disk_key(trainer: Trainer, sharding, *parts) -> str | None:
    """The key under which programs of ``trainer`` for ``sharding``'s devices and
    ``parts`` (whatever else they depend on) are kept on disk (``prl_jax.program_cache``):
    None unless ``cached_trainer`` built the trainer from its config alone (an actor,
    critic or rule passed as an object is code no key covers). Exported programs name a
    device count, not devices, so the key names the devices' kind, not their ids."""
    for key, (built, objects) in _TRAINERS.items():
        if built is trainer:
            if any(obj is not None for obj in objects):
                return None
            devices = tuple((d.platform, d.device_kind) for d in sharding.mesh.devices.flat)
            return program_cache.run_key(trainer.config, key[2], devices, str(sharding.spec), *parts)
    return None


#: threads that compile a run's three programs side by side (1: one after the other)
COMPILE_THREADS = 3


def _programs(trainer: Trainer, sharding, keys, hp, per_chunk: int, n_members: int, donate: bool = True,
              stops: bool = True):
    """The compiled (start, chunk, finish) programs of ``trainer`` for these shapes and
    this device layout, and where they came from: ``"memory"`` (this process built them
    already), ``"disk"`` (``prl_jax.program_cache``: exported by an earlier process, so
    nothing is traced) or ``"compiled"`` (traced and exported here, then kept on disk).
    Either way they are compiled before anything runs (so compile time is measured apart
    from run time), each as soon as it is traced or loaded, side by side in threads (XLA
    compiles without the GIL), so the compile costs about the largest of the three
    instead of their sum (``program_cache.compile_cached``). Only a trainer built from
    its config alone goes to disk (``disk_key``).

    ``chunk(states, hp, first_block, key) -> (states, hp, outputs)``: the traced values
    come back because a population (``Config.population_every``, over the ``n_members``
    real runs) changes them; ``key`` draws its steps. ``donate``: the chunk reuses its
    input carry's buffers (off for a checkpointed run, whose carry is read meanwhile).
    Only a population's programs depend on ``n_members``; any other run's are shared by
    every run count that pads to the same run axis (1 or 2 seeds on two devices).
    ``stops``: some run has a convergence rule (``Trainer.blocks``; False only where every
    ``patience`` is 0)."""
    shape_of = lambda tree: jax.tree.map(lambda a: (a.shape, str(a.dtype)), tree)
    members = n_members if trainer.config.population_every else 0
    parts = (per_chunk, members, donate, stops, str(shape_of(keys)), str(shape_of(hp)))
    key = (id(trainer), tuple(d.id for d in sharding.mesh.devices.flat), *parts)
    if key in _PROGRAMS:
        return (*remember(_PROGRAMS, key, None)[:3], "memory")
    # every array carries the run axis first: one sharding for all of them, in and out,
    # so each chunk's carry is already where the next chunk wants it
    replicated = jax.sharding.NamedSharding(sharding.mesh, jax.sharding.PartitionSpec())
    layouts = (((sharding, sharding), sharding, ()),
               ((sharding, sharding, replicated, replicated), sharding, (0,) if donate else ()),
               ((sharding, sharding), sharding, ()))

    def trace(exported):  # each program traced when its turn comes, the chunk and finish on start's result
        if trainer.config.population_every:
            from .population import population_blocks
            pop_blocks = population_blocks(trainer, n_members, stops)
            chunk = lambda s, h, b, k: pop_blocks(s, h, b, per_chunk, k)
        else:
            per_run = jax.vmap(lambda s, h, b: trainer.blocks(s, h, b, per_chunk, stops), (0, 0, None))
            chunk = lambda s, h, b, k: (lambda st, out: (st, h, out))(*per_run(s, h, b))
        yield jax.vmap(trainer.start), (keys, hp)
        state_shapes = program_cache.out_shapes(exported[0])[0]
        yield chunk, (state_shapes, hp, jnp.int32(0), jax.random.PRNGKey(0))
        yield jax.vmap(trainer.finish), (state_shapes, hp)

    programs, source = program_cache.compile_cached(disk_key(trainer, sharding, *parts), layouts, trace,
                                                    COMPILE_THREADS)
    return (*remember(_PROGRAMS, key, lambda: (*programs, trainer))[:3], source)


def checkpoint_key(trainer: Trainer, seeds: list, hp, chunks: int, n_devices: int, state, custom=()) -> str:
    """What a checkpoint of a run names (``prl_jax.checkpoints``; one of another run is
    refused): its configuration, seeds, traced values, chunking, device count and carry
    shapes, the type of each object passed in its place (actor, critic, plant, rule), the
    plant's fingerprint (an edited plant, or other parameters, is another run) and the
    code and packages its programs are built from (``program_cache``)."""
    from . import checkpoints
    types = [None if x is None else f"{type(x).__module__}.{type(x).__qualname__}" for x in custom]
    return checkpoints.fingerprint(trainer.config.to_dict(), list(seeds), hp, chunks, n_devices, types,
                                   [(str(a.dtype), a.shape) for a in jax.tree.leaves(state)],
                                   systems.fingerprint(trainer.system, trainer.params), program_cache.environment())


#: with a convergence rule a chunk covers at least this many episodes (one evaluation block
#: where that is longer): a stop is noticed within a few episodes, without a host round trip
#: for every one (with ``eval_every = 1`` that cost 4-15 % of the run, benchmarks/stop_check.py)
STOP_CHECK_EPISODES = 10


def converging_chunks(n_blocks: int, eval_every: int) -> int:
    """The chunks of a run with a convergence rule: the most whose length is a whole
    number of evaluation blocks covering at least ``STOP_CHECK_EPISODES`` episodes. A stop
    inside a chunk takes effect there (learning stops in the program); the run ends after
    the chunk that follows it (chunks go out one ahead)."""
    need = -(-STOP_CHECK_EPISODES // eval_every)
    per = next((d for d in range(need, n_blocks + 1) if n_blocks % d == 0), n_blocks)
    return n_blocks // per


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


def _prng_keys(seeds: np.ndarray) -> np.ndarray:
    """``jax.vmap(jax.random.PRNGKey)(seeds)`` for uint32 seeds, computed on the host
    (threefry's key of a 32-bit seed is ``[0, seed]``); other key implementations go
    through JAX."""
    if jax.config.jax_default_prng_impl == "threefry2x32":
        return np.stack([np.zeros_like(seeds), seeds], axis=-1).astype(np.uint32)
    return np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))


def _host_value(v) -> np.ndarray:
    """A traced value as the numpy array ``jnp.asarray(v)`` would hold (float64 becomes
    float32 unless x64 is on)."""
    a = np.asarray(v)
    return a.astype(jax.dtypes.canonicalize_dtype(a.dtype))


def _to_host(a) -> np.ndarray:
    """The whole array on this host (gathered from the other processes of a cluster)."""
    if jax.process_count() > 1 and isinstance(a, jax.Array) and not a.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(a, tiled=True))
    return np.asarray(a)


def check_seeds(seeds) -> list[int]:
    """``seeds`` as a list of ints: a count n >= 1 (0..n-1) or a non-empty list of integers
    in [0, 2**32); TypeError for another type, ValueError for a bad value."""
    is_int = lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool)
    if is_int(seeds):
        if seeds < 1:
            raise ValueError(f"run: seeds must be a count >= 1 or a list of seeds, got {seeds!r}")
        return list(range(int(seeds)))
    if not isinstance(seeds, (list, tuple, np.ndarray)) or not all(is_int(s) for s in seeds):
        raise TypeError(f"run: seeds must be an int count or a list of ints, got {seeds!r}")
    if not len(seeds) or min(seeds) < 0 or max(seeds) >= 2 ** 32:
        raise ValueError(f"run: seeds must be a non-empty list of integers in [0, 2**32), got {seeds!r}")
    return [int(s) for s in seeds]


def check_objects(*, plant=None, actor=None, critic=None, rule=None) -> None:
    """A TypeError naming the argument unless each object given in place of the config's
    name is what it stands for: ``plant`` a (HybridSystem, PlantParams) pair (a name goes
    in ``Config.plant``), ``actor`` and ``critic`` flax modules, ``rule`` a factory."""
    if plant is not None and not (isinstance(plant, tuple) and len(plant) == 2
                                  and isinstance(plant[0], systems.HybridSystem)
                                  and isinstance(plant[1], systems.PlantParams)):
        raise TypeError(f"run: plant must be a (HybridSystem, PlantParams) pair such as systems.make(...); a plant's "
                        f"name goes in Config(plant=...); got {type(plant).__name__}")
    for name, module in (("actor", actor), ("critic", critic)):
        if module is not None and not (callable(getattr(module, "init", None)) and callable(getattr(module, "apply", None))):
            builtin = "is named in Config(actor=...)" if name == "actor" else "is shaped by Config(c_l=..., c_hid=...)"
            raise TypeError(f"run: {name} must be a flax module (with init and apply); the built-in one {builtin}; "
                            f"got {type(module).__name__}")
    if rule is not None and not callable(rule):
        raise TypeError(f"run: rule must be a factory make(ctx) -> LearningRule; got {type(rule).__name__}")


def check_grid(config: Config, grid) -> int:
    """The grid's length; ValueError naming the problem unless ``grid`` maps every traced
    field of ``config`` (and nothing else) to a 1-D array of one common length."""
    if not isinstance(grid, dict):
        raise TypeError(f"run: grid must be a dict of traced values (e.g. stack_hparams(configs)), "
                        f"got {type(grid).__name__}")
    names = set(type(config).traced_names())
    unknown, missing = sorted(set(grid) - names), sorted(names - set(grid))
    if unknown or missing:
        raise ValueError(f"run: grid keys must be the traced fields of {type(config).__name__} "
                         f"(stack_hparams builds them): " + "; ".join(
                             p for p in (f"unknown {unknown}" if unknown else "",
                                         f"missing {missing}" if missing else "") if p))
    shapes = {k: np.shape(v) for k, v in grid.items()}
    bad = sorted(k for k, sh in shapes.items() if len(sh) != 1 or sh[0] < 1)
    if bad:
        raise ValueError(f"run: grid[{bad[0]!r}] has shape {shapes[bad[0]]}; every grid value must be a "
                         f"non-empty 1-D array")
    lengths = {sh[0] for sh in shapes.values()}
    if len(lengths) > 1:
        by = {n: sorted(k for k, sh in shapes.items() if sh[0] == n) for n in sorted(lengths)}
        raise ValueError("run: grid arrays have different lengths: " +
                         ", ".join(f"{n} ({', '.join(ks[:3])}{', ...' if len(ks) > 3 else ''})" for n, ks in by.items()))
    values = {}
    for k, v in grid.items():
        try:
            values[k] = np.asarray(v, float)
        except (TypeError, ValueError):
            raise ValueError(f"run: grid[{k!r}] must hold numbers, got {np.asarray(v).dtype} values") from None
    nonfinite = sorted(k for k, v in values.items() if not np.all(np.isfinite(v)))
    if nonfinite:
        raise ValueError(f"run: grid[{nonfinite[0]!r}] is not finite")
    fields = {f.name: f for f in type(config).fields_of("traced")}
    for k in sorted(values):  # each value as the field's own check takes it (temperature > 0, tau <= 1, ...)
        for i, v in enumerate(values[k].tolist()):
            problem = field_problem(fields[k], v)
            if problem is not None:
                raise ValueError(f"run: grid[{k!r}][{i}]: {problem}")
    return lengths.pop()


@dataclasses.dataclass
class Launched:
    """A run whose programs are compiled and whose chunks are dispatched: JAX executes
    them asynchronously, so the caller may compile and launch other runs (on other
    devices) meanwhile. ``chunks_done()`` polls progress; ``result()`` blocks.

    Without a convergence rule every chunk is dispatched at launch. With one
    (``Config.patience`` > 0 for some run) chunks go out one ahead of the last finished
    one, and none is dispatched once every run has stopped learning: the run ends early,
    with ``episodes_run`` < ``config.episodes``. With a ``checkpoint`` path the carry is
    written there after every ``checkpoint_every`` chunks (``prl_jax.checkpoints``), by a
    thread of its own while the next chunks run."""

    config: Config
    seeds: list[int]
    trainer: Trainer
    lead: tuple
    n_runs: int
    n_devices: int
    compile_s: float
    t_launch: float
    eval0: Any
    parts: list
    state: Any
    ends: Any
    n_chunks: int = 1
    programs: tuple = ()   # (chunk, finish) compiled programs, chunk length, population key
    hp: Any = None         # the runs' traced values (a population changes them chunk by chunk)
    watcher: Any = None    # a thread that notes when the run's last program has finished
    t_done: float | None = None
    checkpoint: Any = None     # a checkpoints.Writer, or None
    resumed_chunks: int = 0    # chunks restored from a checkpoint at launch
    programs_from: str = "compiled"  # "memory", "disk" or "compiled" (see _programs)

    @property
    def finished(self) -> bool:
        """Everything this run will execute has been dispatched."""
        return self.ends is not None

    def _dispatch(self, block: bool) -> None:
        """Dispatch chunks while the convergence rule allows (one ahead of the newest
        finished chunk), then the finish program."""
        while not self.finished:
            done = len(self.parts) == self.n_chunks
            if not done and len(self.parts) >= 2:
                latest_known = self.parts[-2]
                if not block and not all(leaf.is_ready() for leaf in jax.tree.leaves(latest_known)):
                    return
                stopped = _to_host(latest_known[1]["stopped"])[:self.n_runs, -1]
                done = bool(np.all(stopped))  # every run stopped learning
            chunk_c, finish_c, per_chunk, pop_key = self.programs
            if done:
                self.ends = finish_c(self.state, self.hp)
                # run_s is this run's own time: noted when it finishes, not when the caller
                # (a sweep busy compiling its next group) asks for the result
                self.watcher = threading.Thread(target=self._note_done, daemon=True)
                self.watcher.start()
                return
            self.state, self.hp, out = chunk_c(self.state, self.hp, np.int32(len(self.parts) * per_chunk),
                                               pop_key)
            self._dispatched(out)

    def _dispatched(self, out) -> None:
        """Note a dispatched chunk's outputs; queue its carry if a checkpoint is due."""
        self.parts.append(out)
        n = len(self.parts)
        if self.checkpoint is not None and self.checkpoint.due(n):
            self.checkpoint.put(n, self.state, self.hp, self.parts)

    def _note_done(self) -> None:
        jax.block_until_ready((self.state, self.ends))
        self.t_done = time.perf_counter()

    def chunks_done(self) -> int:
        """How many of the dispatched chunks have finished (without blocking)."""
        self._dispatch(block=False)
        if self.checkpoint is not None:
            self.checkpoint.trim()
        return sum(all(leaf.is_ready() for leaf in jax.tree.leaves(p)) for p in self.parts)

    def wait_chunk(self, c: int) -> bool:
        """Block until chunk ``c`` has finished; False if it will never run (the run
        converged before it)."""
        while len(self.parts) <= c and not self.finished:
            jax.block_until_ready(self.parts[-2])  # the next dispatch waits on this chunk's flags
            self._dispatch(block=False)
        if c >= len(self.parts):
            return False
        jax.block_until_ready(self.parts[c])
        if self.checkpoint is not None and self.checkpoint.kept(c + 1):
            self.checkpoint.wait(c + 1)  # a checkpoint due after chunk c is on disk before this returns
        return True

    def episodes_after(self, chunks: int) -> int:
        """Episodes each run has trained once ``chunks`` chunks have finished."""
        return chunks * self.config.episodes // self.n_chunks

    def chunk_metrics(self, c: int) -> dict:
        """What chunk ``c`` (finished) measured, as numpy arrays with the run's leading axes
        ([grid,] seeds): the evaluation that ended it (``C``, ``V_pred``, ``stopped``) and the
        mean over its last block of each episode metric (``train_J``, the rule's); plus
        ``episodes``, the run's total -- what ``run``'s ``progress`` and a tracker receive."""
        episode, evals = self.parts[c][0], self.parts[c][1]  # on the host: no eager programs to compile
        out = {k: self._unflat(v)[..., -1] for k, v in evals.items()}
        # correctly rounded, in the metric's float (jnp.mean's float32 for an integer one)
        mean = lambda a: np.mean(a, axis=-1, dtype=np.float64).astype(
            a.dtype if np.issubdtype(a.dtype, np.floating) else np.float32)
        out.update({k: mean(self._unflat(v)[..., -1, :]) for k, v in episode.items()})
        return {"episodes": self.config.episodes, **out}

    def _unflat(self, a) -> np.ndarray:
        """A run-axis array on the host, padding dropped, with the run's leading axes."""
        return _to_host(a)[:self.n_runs].reshape(self.lead + np.shape(a)[1:])

    def result(self) -> RunResult:
        try:
            self._dispatch(block=True)
            jax.block_until_ready((self.state, self.ends))
            self.watcher.join()
        except BaseException:  # a chunk that failed as it ran: its writer and the carries it holds go too
            if self.checkpoint is not None:
                self.checkpoint.abandon()
            raise
        if self.checkpoint is not None:  # nothing is written after the result (its caller deletes it)
            self.checkpoint.close()
        run_s = self.t_done - self.t_launch
        unflat = self._unflat
        parts = jax.tree.map(_to_host, self.parts)  # joined on the host: no eager programs to compile
        ep, ev = join_blocks(parts, jax.tree.map(_to_host, self.eval0), xp=np)
        state, ends, config = self.state, self.ends, self.config
        episodes_run = int(ep["train_J"].shape[1])
        population = None
        if config.population_every:
            population = {k: unflat(np.concatenate([p[2][k] for p in parts], axis=1)) for k in parts[0][2]}
        return RunResult(
            config=config, seeds=self.seeds, episode_metrics=jax.tree.map(unflat, ep),
            eval_episodes=np.arange(0, episodes_run + 1, config.eval_every),
            eval_metrics=jax.tree.map(unflat, ev), final=jax.tree.map(unflat, ends["final"]),
            best=jax.tree.map(unflat, ends["best"]), best_episode=unflat(state.best_episode),
            diverged_at=unflat(state.diverged_at),
            actor_params=jax.tree.map(unflat, ends["actor"]),
            # per run, in the finish program: a rule's critic_params sees one run's state (td3
            # and sac pick a critic from a stacked pair, which on the batched state would pick a run)
            critic_params=jax.tree.map(unflat, ends["critic"]),
            best_actor_params=jax.tree.map(unflat, state.best_actor),
            compile_s=self.compile_s, run_s=run_s, n_devices=self.n_devices, trainer=self.trainer,
            stopped_at=unflat(state.stopped_at), episodes_run=episodes_run, population=population,
            programs_from=self.programs_from)


def launch(config: Config, seeds: int | list[int] = 5, *, grid: HParams | None = None,
           actor=None, critic=None, plant=None, rule=None, chunks: int | None = None,
           devices=None, checkpoint=None, checkpoint_every: int = 1,
           on_unusable_checkpoint: Callable[[str], None] | None = None) -> Launched:
    """Compile the programs of a run (or take them from the cache) and dispatch it -- the
    start, the chunks, the finish -- without waiting; see ``run``. A checkpoint that cannot
    be used (``checkpoints.Unusable``: torn, or another run's) is refused, unless
    ``on_unusable_checkpoint`` is given: then it hears the reason and the run starts afresh
    (its first checkpoint replaces the file)."""
    if not isinstance(config, Config):
        raise TypeError(f"run: config must be a prl_jax Config, got {type(config).__name__}")
    if not (isinstance(checkpoint_every, int) and not isinstance(checkpoint_every, bool) and checkpoint_every >= 1):
        raise ValueError(f"run: checkpoint_every={checkpoint_every!r} must be a whole number of chunks >= 1")
    seed_list = check_seeds(seeds)
    if devices is not None and (isinstance(devices, (str, bytes)) or not hasattr(devices, "__len__") or not len(devices)
                                or not all(isinstance(d, jax.Device) for d in devices)):
        raise TypeError(f"run: devices must be a non-empty list of jax devices (e.g. jax.devices()[:1]), "
                        f"got {devices!r}")
    check_objects(plant=plant, actor=actor, critic=critic, rule=rule)
    n_devices = use_host_devices() if devices is None else len(devices)
    use_compilation_cache()
    use_unrolled_threefry()
    # Every eager operation of the launch (the plant check, keys, hyperparameters) runs on
    # this run's own first device: on the default device it would queue behind whatever
    # another run (a sweep's other group) is executing there, and wait for it to finish.
    with jax.default_device(list(jax.devices() if devices is None else devices)[0]):
        return _launch(config, seed_list, n_devices, grid, actor, critic, plant, rule, chunks, devices,
                       checkpoint, checkpoint_every, on_unusable_checkpoint)


def _launch(config, seed_list, n_devices, grid, actor, critic, plant, rule, chunks, devices,
            checkpoint=None, checkpoint_every=1, on_unusable=None) -> Launched:
    if grid is not None:
        check_grid(config, grid)
    trainer = cached_trainer(config, actor=actor, critic=critic, plant=plant, rule=rule)
    n_blocks = trainer.n_blocks
    hp = config.hparams() if grid is None else grid
    converging = bool(np.any(np.asarray(hp["patience"]) > 0))
    n_grid = 1 if grid is None else int(np.shape(next(iter(grid.values())))[0])
    if config.population_every:
        from .population import unshared_rule
        unshared = unshared_rule({name: np.asarray(hp[name]).ravel() for name in CONVERGENCE_FIELDS})
        if unshared:  # the rule is the population's: one value for all
            name, values = unshared
            raise ValueError(f"run: a population's members share one convergence rule, but the grid "
                             f"gives {name} = {', '.join(f'{v:g}' for v in values)}; give every run "
                             f"the same value")
        if n_grid * len(seed_list) < 2:
            raise ValueError(f"run: a population (Config.population_every={config.population_every}) needs "
                             f"at least 2 runs (grid x seeds), got {n_grid * len(seed_list)}")
    if chunks is None:  # with a convergence rule: a chance to stop every few episodes
        chunks = converging_chunks(n_blocks, config.eval_every) if converging else 1
    if not (isinstance(chunks, int) and not isinstance(chunks, bool) and 1 <= chunks <= n_blocks
            and n_blocks % chunks == 0):
        raise ValueError(f"run: chunks={chunks!r} must divide the {n_blocks} evaluation blocks")
    per_chunk = n_blocks // chunks
    n_seeds = len(seed_list)
    n_runs = n_grid * n_seeds
    sharding, padded = run_sharding(n_runs, devices)
    # run r = (grid g, seed s) with r = g * n_seeds + s; padding repeats the last run
    take = np.minimum(np.arange(padded), n_runs - 1)
    seeds_flat = np.tile(np.asarray(seed_list, np.uint32), n_grid)[take]
    # the keys, the values and the population's key are built on the host: as eager JAX
    # operations each would compile a small program of its own in every fresh process
    keys = _prng_keys(seeds_flat)
    hp_flat = jax.tree.map(lambda v: np.repeat(np.broadcast_to(_host_value(v), (n_grid,)), n_seeds)[take], hp)
    keys, hp_flat = jax.tree.map(lambda a: _global_array(a, sharding), (keys, hp_flat))

    # a population's steps draw from their own key, fixed by the seeds (same seeds, same
    # run); without a population the chunk program ignores it
    pop_key = (jax.random.fold_in(jax.random.PRNGKey(seed_list[0]), n_runs) if config.population_every
               else _prng_keys(np.zeros(1, np.uint32))[0])
    from . import checkpoints

    def unusable(e: checkpoints.Unusable) -> None:
        if on_unusable is None:
            raise e
        on_unusable(str(e))

    saved_content = None
    if checkpoint is not None and Path(checkpoint).is_file():
        try:
            saved_content = checkpoints.read(checkpoint)  # a torn file is refused before compiling
        except checkpoints.Unusable as e:
            unusable(e)
    t0 = time.perf_counter()
    # a checkpointed run keeps each chunk's carry readable while the next runs (no donation)
    start_c, chunk_c, finish_c, programs_from = _programs(trainer, sharding, keys, hp_flat, per_chunk, n_runs,
                                                          donate=checkpoint is None, stops=converging)
    compile_s = time.perf_counter() - t0
    t_launch = time.perf_counter()
    state, eval0 = start_c(keys, hp_flat)
    lead = (n_seeds,) if grid is None else (n_grid, n_seeds)
    parts, saved = [], None
    if checkpoint is not None:
        key = checkpoint_key(trainer, seed_list, hp_flat, chunks, n_devices, state, (actor, critic, plant, rule))
        if saved_content is not None:
            part_tree = jax.tree_util.treedef_children(chunk_c.out_tree)[2]
            try:
                state, hp_flat, parts = checkpoints.restore(checkpoint, saved_content, key=key, state=state,
                                                            hp=hp_flat, part_tree=part_tree)[:3]
            except checkpoints.Unusable as e:
                unusable(e)
        saved = checkpoints.Writer(checkpoint, key, checkpoint_every, chunks, on_disk=len(parts))
    launched = Launched(config, seed_list, trainer, lead, n_runs, n_devices, compile_s, t_launch,
                        eval0, parts, state, None, chunks, (chunk_c, finish_c, per_chunk, pop_key), hp_flat,
                        checkpoint=saved, resumed_chunks=len(parts), programs_from=programs_from)
    if not converging:  # all of it at once
        for c in range(len(parts), chunks):
            launched.state, launched.hp, out = chunk_c(launched.state, launched.hp,
                                                       np.int32(c * per_chunk), pop_key)
            launched._dispatched(out)
    launched._dispatch(block=False)
    return launched


def run(config: Config, seeds: int | list[int] = 5, *, grid: HParams | None = None,
        actor=None, critic=None, plant=None, rule=None, chunks: int | None = None, devices=None,
        progress: Callable[[int, dict], None] | None = None, checkpoint=None,
        checkpoint_every: int = 1) -> RunResult:
    """Train ``seeds`` (a count, 0..n-1, or a list of ints) in one compiled program. A seed
    listed twice trains the same run twice, bit for bit (a check of determinism, or a way to
    give the runs the shape of an earlier program; the CLI refuses it, as it would count the
    copies as more seeds).

    With ``grid`` (traced hyperparameters as 1-D arrays, e.g. from ``stack_hparams``) the
    grid x seeds is one program and every array gets a leading grid axis. Internally all
    runs (grid x seeds) form one vmapped run axis, sharded across ``devices`` (default:
    every device JAX sees), padded to a multiple of the device count. ``chunks`` > 1 runs
    the episodes in that many calls of the same compiled program (carry passed along,
    results identical) and calls ``progress(episodes_done, metrics)`` after each
    (``Launched.chunk_metrics``: the evaluation that ended the chunk and the last block's
    mean episode metrics, per run, with ``"episodes"`` the run's total); the default is 1,
    or ``converging_chunks`` (chunks of at least ``STOP_CHECK_EPISODES`` episodes) when a
    convergence rule (``Config.patience``) may end the run early. Programs are compiled once per static
    configuration and reused (``cached_trainer``).

    ``checkpoint`` (a file path) keeps the run's carry there after every
    ``checkpoint_every`` chunks: a run killed midway and started again with the same
    arguments resumes from it, with results bit-identical to an uninterrupted run, and
    the file is deleted once the result is in hand (``prl_jax.checkpoints``).
    """
    if progress is not None and not callable(progress):
        raise TypeError(f"run: progress must be a callable (episodes_done, metrics), got {progress!r}")
    launched = launch(config, seeds, grid=grid, actor=actor, critic=critic, plant=plant, rule=rule,
                      chunks=chunks, devices=devices, checkpoint=checkpoint, checkpoint_every=checkpoint_every)
    if progress is not None:
        for c in range(launched.resumed_chunks, launched.n_chunks):
            if not launched.wait_chunk(c):
                break
            progress(launched.episodes_after(c + 1), launched.chunk_metrics(c))
    result = launched.result()
    if checkpoint is not None:
        Path(checkpoint).unlink(missing_ok=True)
    return result


def evaluate(trainer: Trainer, actor_params) -> dict:
    """Deterministic evaluation of one policy: trajectory, modes, switching times, the
    acting sub-policy per step, and the selector report (regions visited; agreement with
    the plant's region when at least two are visited)."""
    check_policy(trainer, actor_params, "evaluate", batched=False)
    t = jax.jit(trainer.trajectory)(actor_params)
    system = trainer.system
    choices, modes = np.asarray(t["choices"]), np.asarray(t["modes"])
    n_choices = actor_info(trainer.actor).n_choices
    return {
        "cost": float(t["cost"]), "J": -float(t["cost"]),
        "times": np.arange(system.n_steps + 1) * system.dt,
        "states": np.asarray(t["states"]), "controls": np.asarray(t["controls"]), "modes": modes,
        "switch_times": systems.switch_times(modes, system.dt), "choices": choices,
        **selector_report(choices, modes, n_choices, system.n_regions),
    }
