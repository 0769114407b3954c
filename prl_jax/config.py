"""``Config``: every setting of a run, each field declared once as *static* or *traced*.

A static field changes the compiled program (an array shape, a loop length, a module);
runs that differ in one are compiled apart. A traced field is a number the program reads
at run time, so a grid of traced values is ``vmap``-ed with the seeds inside one program.
Everything that needs that split derives it from the declaration here: ``hparams()``
(the traced values as a dict of arrays), ``stack_hparams`` (a grid of them),
``static_key()`` (the sweep's grouping into compiled programs) and the sweep's command
line flags (one ``--field-name`` per field, help from ``doc``).

A research variant that needs a new hyperparameter subclasses ``Config`` and declares it
with ``static(...)`` or ``traced(...)``; the rest follows.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from . import options

HParams = dict  # {traced field name: scalar array}; a pytree, so it vmaps and stacks
#: the convergence rule's fields: a population has one rule (``population.converge``), so its
#: members share their values, and ``population_fields`` cannot explore them
CONVERGENCE_FIELDS = ("patience", "patience_tol")


def _float_dtype():
    """JAX's default float (float32, or float64 under jax.enable_x64), without starting
    JAX's backend (numpy arrays: building configs must not fix the device count)."""
    return jax.dtypes.canonicalize_dtype(np.float64)


def _field(kind: str, default, type_, doc: str, check: Callable[[Any], str | None] | None = None,
           nullable: bool = False, comma_list: bool = False):
    return dataclasses.field(default=default, metadata={
        "kind": kind, "type": type_, "doc": doc, "check": check, "nullable": nullable,
        "comma_list": comma_list})


def static(default, type_, doc, check=None, nullable=False, comma_list=False):
    """A field that changes the compiled program (shape, loop length, module choice).
    ``comma_list``: a string whose one value is itself comma-separated, so its command-line
    flag takes one value, never a list of them (a grid of it goes in a sweep file)."""
    return _field("static", default, type_, doc, check, nullable, comma_list)


def traced(default, doc, check=None):
    """A float the program reads at run time: a grid of it is vmapped with the seeds."""
    return _field("traced", default, float, doc, check)


positive = lambda v: None if v >= 1 else "must be >= 1"
gt0 = lambda v: None if v > 0 else "must be > 0"
ge0 = lambda v: None if v >= 0 else "must be >= 0"
unit = lambda v: None if 0 <= v <= 1 else "must be in [0, 1]"


def _type_error(value, type_, nullable) -> str | None:
    """None if ``value`` has the declared type; else what is wrong (bool is not an int)."""
    if value is None:
        return None if nullable else "must not be None"
    if type_ is bool:
        return None if isinstance(value, bool) else f"must be true or false, got {value!r}"
    if isinstance(value, bool):
        return f"must be {'an integer' if type_ is int else 'a number'}, got {value!r}"
    if type_ is int:
        return None if isinstance(value, int) else f"must be an integer, got {value!r}"
    if type_ is float:
        if not isinstance(value, (int, float)):
            return f"must be a number, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        # the programs run in float32 by default: a value it cannot hold would silently
        # become inf or 0 (a temperature of 1e-300 would be T = 0, and the run NaN)
        with np.errstate(over="ignore", under="ignore"):
            as32 = float(np.float32(value))
        if not math.isfinite(as32):
            return f"overflows float32 (|value| <= {float(np.finfo(np.float32).max):.3g})"
        if value != 0 and abs(as32) < float(np.finfo(np.float32).tiny):
            return f"underflows float32 to {as32!r} (use 0 or |value| >= 1.2e-38)"
        return None
    if type_ is str:
        return None if isinstance(value, str) and value else f"must be a non-empty string, got {value!r}"
    return None


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a run needs. The defaults are the paper's method (the ``paper`` option
    set of ``prl_jax.options``; authors' code values where the paper is silent)."""

    # ---- what is trained -----------------------------------------------------------
    plant: str = static("fo", str, "plant: a registered name or package.module:attribute")
    actor: str = static("prl", str, "actor: 'rl' (MLP), 'prl' (piecewise) or package.module:attribute "
                                    "(any label when run(actor=module) is given)")
    rule: str = static("ddpg", str, "learning rule: 'ddpg', 'td3', 'sac' or package.module:attribute "
                                    "(any label when run(rule=factory) is given)")
    episodes: int = static(200, int, "training episodes per run", positive)
    # ---- shapes --------------------------------------------------------------------
    a_l: int = static(2, int, "actor hidden layers", positive)
    a_hid: int = static(64, int, "actor hidden width", positive)
    batch_size: int = static(64, int, "minibatch size of an update", positive)
    c_l: int = static(2, int, "critic hidden layers", positive)
    c_hid: int = static(64, int, "critic hidden width", positive)
    n_d: int | None = static(None, int, "PRL sub-policies (default: the plant's regions)", positive,
                             nullable=True)
    buffer_size: int = static(50_000, int, "replay buffer capacity (transitions)", positive)
    n_envs: int = static(1, int, "parallel rollouts per seed (one update per step still)", positive)
    eval_every: int = static(10, int, "episodes between deterministic evaluations", positive)
    n_step: int = static(1, int, "critic target horizon in steps (1 = one-step TD, the paper)", positive)
    policy_delay: int = static(1, int, "critic updates per actor update (rule td3; ddpg needs 1)", positive)
    actor_head_scale: float = static(1.0, float, "initial scale of the actor's output layer "
                                     "(1: Flax's default; small: u ~ 0 at the start)", gt0)
    normalize_time: bool = static(False, bool, "feed t / t_f instead of t to the networks")
    scaled_obs: bool = static(False, bool, "feed (x - x_center) / x_scale to the networks, the plant's own "
                              "state scales (prl_jax.scales)")
    scaled_reward: bool = static(False, bool, "divide the rewards, and so the critic's targets, by the "
                                 "plant's cost scale (prl_jax.scales); V_pred stays in cost units")
    scaled_x0_noise: bool = static(False, bool, "x0_noise is in units of the plant's state scale, per "
                                   "coordinate (prl_jax.scales), instead of absolute")
    dt: float | None = static(None, float, "Euler step (None: the plant's own, 0.01 for the built-in plants)", gt0, nullable=True)
    eval_metrics: str | None = static(None, str, "evaluation metrics of your own, computed at every evaluation "
                                      "(prl_jax.evaluation): registered names or package.module:attribute, "
                                      "comma-separated", nullable=True, comma_list=True)
    # ---- traced hyperparameters ----------------------------------------------------
    actor_lr: float = traced(1e-3, "actor Adam learning rate", gt0)
    critic_lr: float = traced(2e-3, "critic Adam learning rate", gt0)
    actor_lr_decay: float = traced(0.0, "the actor's learning rate falls linearly to "
                                   "actor_lr * (1 - actor_lr_decay) over the run", unit)
    critic_lr_decay: float = traced(0.0, "the critic's learning rate falls linearly to "
                                    "critic_lr * (1 - critic_lr_decay) over the run", unit)
    tau: float = traced(0.005, "Polyak rate of the target networks",
                        lambda v: None if 0 < v <= 1 else "must be in (0, 1]")
    sigma: float = traced(0.05, "exploration noise std, normalised action units", ge0)
    noise_correlation: float = traced(0.0, "exploration noise is sigma e with AR(1) e' = rho e + "
                                      "sqrt(1 - rho^2) xi, this rho (0: white, the paper)",
                                      lambda v: None if 0 <= v < 1 else "must be in [0, 1)")
    sigma_decay: float = traced(0.0, "exploration std falls linearly to sigma * (1 - sigma_decay)", unit)
    temperature: float = traced(0.01, "Gumbel-softmax temperature T of the PRL selector", gt0)
    gamma: float = traced(1.0, "discount (1: finite horizon, time in the observation)", unit)
    x0_noise: float = traced(0.0, "std of a Gaussian perturbation of x0 at every reset (0: the plant's "
                                  "own x0_noise, 0 for the built-in plants)", ge0)
    x0_noise_decay: float = traced(0.0, "the x0 perturbation falls linearly to (1 - x0_noise_decay) "
                                        "times its start over the run: broad starts first, then x0", unit)
    sat_guard: float = traced(0.0, "weight of the hinge penalty on abs(pre-tanh) > sat_bound", ge0)
    sat_bound: float = traced(2.5, "pre-tanh magnitude the saturation guard allows", gt0)
    policy_average: float = traced(0.0, "rate of a moving average of the actor's parameters that is "
                                   "evaluated and returned instead of the online actor (0: off)", unit)
    selector_balance: float = traced(0.0, "weight of the PRL selector load-balancing loss", ge0)
    patience: float = traced(0.0, "stop a run's learning once this many episodes pass without a new best "
                             "deterministic cost at the evaluations (0: never); the run ends when all of "
                             "its runs have stopped. With a population: every member stops at once, "
                             "when the population's best cost has gone this long without a new best", ge0)
    patience_tol: float = traced(0.001, "a new best must lower the best deterministic cost by this "
                                 "fraction to reset the patience", unit)
    population_every: int = static(0, int, "population-based training over the run axis (prl_jax.population): "
                                   "every this many episodes the worst members copy the best and perturb "
                                   "their traced values (0: off, independent runs)", ge0)
    population_fraction: float = static(0.25, float, "fraction of the population that copies, and that is "
                                        "copied from, at a population step",
                                        lambda v: None if 0 < v <= 0.5 else "must be in (0, 0.5]")
    population_perturb: float = static(1.2, float, "a copier's explored values are multiplied by this or its "
                                       "inverse", lambda v: None if v > 1 else "must be > 1")
    population_fields: str = static("actor_lr,critic_lr,sigma", str, "the traced fields a population "
                                    "explores (comma-separated)", comma_list=True)
    alpha_init: float = traced(0.01, "SAC: initial entropy temperature alpha (then tuned)", gt0)
    entropy_target: float = traced(-1.0, "SAC: target entropy of the policy per action dimension")
    log_std_init: float = traced(-2.3, "SAC: initial log std of the policy's Gaussian, pre-tanh units")
    target_noise: float = traced(0.2, "TD3 target policy smoothing std (normalised units)", ge0)
    target_noise_clip: float = traced(0.5, "TD3 clip of the target smoothing noise", ge0)

    def __post_init__(self):
        for f in self.fields_of():  # numpy scalars (np.int64(10), np.float32(0.1)) as the Python values they hold
            if isinstance(getattr(self, f.name), np.generic):
                object.__setattr__(self, f.name, getattr(self, f.name).item())
        for f in self.fields_of():
            msg = field_problem(f, getattr(self, f.name))
            if msg is not None:
                raise ValueError(f"Config.{f.name}: {msg}")

        def need(cond, field, msg):
            if not cond:
                raise ValueError(f"Config.{field}: {msg}, got {getattr(self, field)!r}")

        need(self.batch_size <= self.buffer_size, "batch_size",
             f"must not exceed buffer_size={self.buffer_size}")
        need(self.n_envs <= self.buffer_size, "n_envs",
             f"must not exceed buffer_size={self.buffer_size} (one step's transitions must fit)")
        need(self.episodes % self.eval_every == 0, "episodes",
             f"must be a multiple of eval_every={self.eval_every}")
        need(self.population_every % self.eval_every == 0, "population_every",
             f"must be a multiple of eval_every={self.eval_every} (a population step ranks evaluations)")
        if self.population_every:
            for name in self.population_fields.split(","):
                try:
                    field_bounds(type(self), name.strip())
                except ValueError as e:
                    raise ValueError(f"Config.population_fields: {e}") from None
                if name.strip() in CONVERGENCE_FIELDS:
                    raise ValueError(f"Config.population_fields: {name.strip()!r} is the population's own "
                                     f"convergence rule, one value for every member; it cannot be explored")
        from . import systems
        need(":" in self.plant or self.plant in systems.names(), "plant",
             f"unknown plant; known plants: {', '.join(systems.names())} "
             f"(or give 'package.module:attribute')")

    # ---- the declaration, read back -------------------------------------------------
    @classmethod
    def fields_of(cls, kind: str | None = None) -> list[dataclasses.Field]:
        """The declared fields (``kind``: 'static', 'traced' or None for all)."""
        return [f for f in dataclasses.fields(cls) if f.metadata and kind in (None, f.metadata["kind"])]

    @classmethod
    def traced_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in cls.fields_of("traced"))

    def hparams(self) -> HParams:
        """The traced values of this config, as scalars of JAX's default float."""
        return {name: np.asarray(float(getattr(self, name)), _float_dtype()) for name in self.traced_names()}

    def static_key(self) -> tuple:
        """What the compiled program depends on: configs with equal keys share a program
        and can be trained as one grid."""
        return (type(self).__name__,) + tuple((f.name, getattr(self, f.name))
                                              for f in self.fields_of("static"))

    def replace(self, **changes) -> Config:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Config:
        """The inverse of ``to_dict``; unknown keys are an error that names them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"Config: unknown fields {unknown}")
        return cls(**d)

    def with_options(self, name: str, **overrides) -> Config:
        """This config with the named option set applied (``prl_jax.options``), then
        ``overrides``. The set assigns every option field (``options.OPTION_FIELDS``), so
        change options through ``overrides`` (or ``.replace`` after), e.g.
        ``Config().with_options("tuned", n_step=5)``; an option changed *before* that the
        set would replace is refused with its name (``Config(sigma=0.2).with_options("tuned")``)."""
        return options.apply(self, name, overrides)

    @property
    def option_set(self) -> str:
        """Which option set this config is: 'paper', 'tuned', or 'tuned + sigma=0.1' when a
        set was changed (derived from the values, so a result always names what it ran)."""
        return options.describe(self)


def field_problem(field: dataclasses.Field, value) -> str | None:
    """Why ``value`` cannot be the declared ``field`` (its type, then its check), or None:
    what ``Config`` checks of each field, also asked of a sweep grid's values one by one."""
    meta = field.metadata
    msg = _type_error(value, meta["type"], meta["nullable"])
    if msg is None and value is not None and meta["check"] is not None:
        msg = meta["check"](value)
    return None if msg is None else msg + ("" if "got" in msg else f", got {value!r}")


def field_bounds(config_cls, name: str) -> tuple[float, float]:
    """[lo, hi] a population (``prl_jax.population``) clips an explored value of the traced
    field ``name`` to: 0, or -inf where the field's declared check takes a negative value
    (e.g. SAC's ``entropy_target``, which has none), and +inf, or the 1 that the check
    enforces (``unit`` fields, tau), just below it if 1 itself is refused."""
    field = next((f for f in config_cls.fields_of("traced") if f.name == name), None)
    if field is None:
        raise ValueError(f"population: {name!r} is not a traced field of {config_cls.__name__}; "
                         f"choose from {', '.join(config_cls.traced_names())}")
    check = field.metadata["check"] or (lambda v: None)
    lo = -math.inf if check(-1.0) is None else 0.0
    if check(2.0) is None:
        return lo, math.inf
    return lo, 1.0 if check(1.0) is None else 1.0 - 1e-6


def stack_hparams(configs: list[Config]) -> HParams:
    """Stack the traced values of configs with equal ``static_key`` along a new axis."""
    keys = {c.static_key() for c in configs}
    if len(keys) != 1:
        raise ValueError("stack_hparams: the configs differ in static fields "
                         "(they need separate programs)")
    return {name: np.asarray([float(getattr(c, name)) for c in configs], _float_dtype())
            for name in type(configs[0]).traced_names()}


def field_table(cls=Config) -> str:
    """The declaration as a markdown table (docs/training.md holds it; a test keeps the two
    equal)."""
    rows = ["| field | kind | default | meaning |", "|---|---|---|---|"]
    for f in cls.fields_of():
        rows.append(f"| `{f.name}` | {f.metadata['kind']} | `{f.default!r}` | {f.metadata['doc']} |")
    return "\n".join(rows)
