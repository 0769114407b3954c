"""Actors and critic (paper Fig. 2).

Actor protocol (what the trainer needs from any actor module, so research variants can
be passed in): ``actor.apply(params, obs, key=None, temperature=1.0) -> (u, choice)``
with ``u`` in normalised units [-1, 1]^n_u (the trainer scales it to the plant's bounds)
and ``choice`` the integer index of the acting sub-policy (0 for a single policy).
``key=None`` means deterministic evaluation. ``obs`` may carry leading batch axes.
An actor declares what it does with two attributes (``actor_info`` reads them):
``uses_temperature`` (its output depends on ``Config.temperature``; a sweep trains it once
per temperature, and once only when False) and ``n_choices`` (how many sub-policies it
picks among; 1 for a single policy). An actor that declares neither is taken to use the
temperature, with ``n_choices = n_d`` if it has that field, else 1.
An actor may ``sow`` into the ``"intermediates"`` collection: ``"pre_tanh"`` (the
saturation guard penalises it) and ``"selector_probs"`` (the load-balancing loss reads
it); an actor that sows nothing simply gets neither term.

Critic protocol: ``critic.apply(params, obs, u) -> Q`` with ``u`` normalised, one scalar
per leading index.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import ClassVar, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from . import registry
from .attributes import call_user


@jax.custom_jvp
def dense(x, kernel, bias):
    """``x @ kernel + bias``, whose weight gradient XLA:CPU runs in YNNPACK (``Dense``)."""
    return x @ kernel + bias


def _dense_jvp(primals, tangents):
    """The product rule, with ``x @ dkernel`` written as ``(x^T)^T @ dkernel`` over a
    row-major copy of x^T (flattened to (fan-in, rows)): its transpose, the weight gradient,
    is then the canonical ``x^T @ g``. Autodiff's own ``einsum("bi,bo->io", x, g)`` has a
    column-major operand, which XLA:CPU leaves to its slower dot emitter; the optimisation
    barrier keeps it from folding the copy back into the dot. Tangents that are symbolic
    zeros (the inputs' in a critic step, the critic's weights' in an actor step) add no
    term, so the copy is made only where a weight gradient is asked for."""
    x, kernel, bias = primals
    dx, dkernel, dbias = tangents
    y = x @ kernel + bias
    terms = []
    if not isinstance(dx, SymbolicZero):
        terms.append(dx @ kernel)
    if not isinstance(dkernel, SymbolicZero):
        xt = jax.lax.optimization_barrier(x.reshape(-1, x.shape[-1]).T)
        terms.append((xt.T @ dkernel).reshape(y.shape))
    if not isinstance(dbias, SymbolicZero):
        terms.append(jnp.broadcast_to(dbias, y.shape))
    return y, functools.reduce(jnp.add, terms).astype(y.dtype) if terms else jnp.zeros_like(y)


dense.defjvp(_dense_jvp, symbolic_zeros=True)


#: ``Dense`` takes ``dense``'s weight gradient for layers at most this wide (fan-in and
#: outputs): measured faster at the Fig. 3 networks' 64 units, and not at their 128
#: (``benchmarks/dense_gradient.py``)
COPY_WIDTH = 64


class Dense(nn.Dense):
    """``nn.Dense`` (its parameters, names and initialisers) whose weight gradient XLA:CPU
    runs in YNNPACK rather than in its own dot emitter (``dense``): a block of training of
    the tuned Fig. 3 groups of 64-unit networks takes 0.91-0.96x as long on this
    project's 2-core CPU (``benchmarks/dense_gradient.py``). The same function and derivatives of every order
    (grad, jacfwd, hessian); only the weight gradient's rounding differs. Used for a
    batch of inputs, more than one output, layers at most ``COPY_WIDTH`` wide and
    nn.Dense's default arithmetic; otherwise (one output, whose gradient is a vector and
    faster as emitted; one input; wider layers; a dtype, precision or dot_general of the
    caller's; no bias) it is ``nn.Dense`` itself."""

    @nn.compact
    def __call__(self, x):
        default = self.use_bias and self.dtype is None and self.precision is None and (
            self.dot_general is None and self.dot_general_cls is None)
        if not default or not 1 < self.features <= COPY_WIDTH or jnp.ndim(x) < 2 or jnp.shape(x)[-1] > COPY_WIDTH:
            return super().__call__(x)
        kernel = self.param("kernel", self.kernel_init, (jnp.shape(x)[-1], self.features), self.param_dtype)
        bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
        x, kernel, bias = self.promote_dtype(x, kernel, bias, dtype=None)
        return dense(x, kernel, bias)


class MLP(nn.Module):
    """ReLU hidden layers and a linear output layer (``Dense``); parameters in JAX's
    default float (float32, or float64 under ``jax.enable_x64``). ``out_scale`` scales the
    output layer's (LeCun-normal) initial weights: 1 is Flax's default."""

    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
        for width in self.hidden:
            x = nn.relu(Dense(width, param_dtype=dtype)(x))
        init = nn.initializers.variance_scaling(self.out_scale ** 2, "fan_in", "truncated_normal")
        return Dense(self.out, param_dtype=dtype, kernel_init=init)(x)


def gumbel_softmax_st(logits: jax.Array, key: jax.Array, temperature) -> jax.Array:
    """Hard straight-through Gumbel-softmax.

    Forward: the exact one-hot of argmax((logits + g) / T); backward: the gradient of
    y_soft = softmax((logits + g) / T).
    """
    g = jax.random.gumbel(key, logits.shape, logits.dtype)
    y_soft = jax.nn.softmax((logits + g) / temperature, axis=-1)
    hard = jax.nn.one_hot(jnp.argmax(y_soft, axis=-1), logits.shape[-1], dtype=logits.dtype)
    # (y_soft - sg(y_soft)) is exactly 0 forward, so the output is exactly one-hot
    return hard + (y_soft - jax.lax.stop_gradient(y_soft))


class RLActor(nn.Module):
    """Plain DDPG actor: MLP with a_l hidden layers of a_hid units and a tanh head."""

    n_u: int
    a_l: int = 2
    a_hid: int = 64
    head_scale: float = 1.0  # initial scale of the output layer (small: u ~ 0 at the start)
    uses_temperature: ClassVar[bool] = False
    n_choices: ClassVar[int] = 1

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        z = MLP((self.a_hid,) * self.a_l, self.n_u, self.head_scale)(obs)
        self.sow("intermediates", "pre_tanh", z)
        return jnp.tanh(z), jnp.zeros(obs.shape[:-1], jnp.int32)


class PiecewiseActor(nn.Module):
    """PRL actor (paper Fig. 2): n_d sub-policies and a selector MLP.

    In training (``key`` given) the selector's logits go through the hard straight-through
    Gumbel-softmax with temperature T, and u = sum_k w_k mu_k(obs); in evaluation
    (``key=None``) the sub-policy argmax(logits) acts, with no noise.

    The sub-policies are n_d MLP modules (``policy_0`` ...) in one traced program -- the
    loop over the static n_d unrolls at trace time. Stacking the networks computes the
    same function but is slower on XLA:CPU under the vmap over runs: one ``nn.vmap``-ed
    MLP made an update 1.4x as expensive, one stacked network with batched einsums
    (``benchmarks/prl_layouts.py``) 1.1-2.2x, and 1.2-1.5x for one-layer networks, whose
    n_d + 1 first layers as one wide matmul were 1.1-1.2x (``benchmarks/speed.py --only
    prl_layout``).
    """

    n_u: int
    n_d: int
    a_l: int = 2
    a_hid: int = 64
    head_scale: float = 1.0  # initial scale of the sub-policies' output layers
    uses_temperature: ClassVar[bool] = True

    @property
    def n_choices(self) -> int:
        return self.n_d

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        hidden = (self.a_hid,) * self.a_l
        z = jnp.stack([MLP(hidden, self.n_u, self.head_scale, name=f"policy_{k}")(obs)
                       for k in range(self.n_d)], axis=-2)                     # (..., n_d, n_u)
        logits = MLP(hidden, self.n_d, name="selector")(obs)  # (..., n_d)
        return self.combine(z, logits, key, temperature)

    def combine(self, z, logits, key, temperature):
        """(u, choice) from the sub-policies' pre-tanh outputs z (..., n_d, n_u) and the
        selector's logits (..., n_d); sows both for the optional loss terms."""
        self.sow("intermediates", "pre_tanh", z)
        mus = jnp.tanh(z)
        self.sow("intermediates", "selector_probs", jax.nn.softmax(logits, axis=-1))
        if key is None:
            w = jax.nn.one_hot(jnp.argmax(logits, axis=-1), self.n_d, dtype=mus.dtype)
        else:
            w = gumbel_softmax_st(logits, key, temperature)
        u = jnp.einsum("...k,...ku->...u", w, mus)
        return u, jnp.argmax(w, axis=-1).astype(jnp.int32)


class Critic(nn.Module):
    """Q(obs, u): MLP on concat(obs, u), c_l hidden ReLU layers, linear head (the paper's
    "ReLU output" would force Q >= 0 while every reward is <= 0)."""

    c_l: int = 2
    c_hid: int = 64

    @nn.compact
    def __call__(self, obs, u):
        q = MLP((self.c_hid,) * self.c_l, 1)(jnp.concatenate([obs, u], axis=-1))
        return q[..., 0]


# the built-in actors, by name in ``prl_jax.registry``: (config, system) -> module
registry.register("actor", "rl", lambda config, system: RLActor(
    n_u=system.n_u, a_l=config.a_l, a_hid=config.a_hid, head_scale=config.actor_head_scale))
registry.register("actor", "prl", lambda config, system: PiecewiseActor(
    n_u=system.n_u, n_d=config.n_d or system.n_regions, a_l=config.a_l, a_hid=config.a_hid,
    head_scale=config.actor_head_scale))


class ActorInfo(NamedTuple):
    """What an actor declares (see the module docstring)."""

    uses_temperature: bool
    n_choices: int


def actor_info(actor: nn.Module) -> ActorInfo:
    """The declared capabilities of an actor module, with the defaults for one that
    declares nothing."""
    uses = getattr(actor, "uses_temperature", True)
    n = getattr(actor, "n_choices", getattr(actor, "n_d", 1))
    if not isinstance(uses, bool) or not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"actor {type(actor).__name__}: uses_temperature must be a bool and n_choices an "
                         f"integer >= 1, got {uses!r} and {n!r}")
    return ActorInfo(uses, n)


def config_actor_info(config) -> ActorInfo:
    """``actor_info`` of the actor ``config`` names, on its plant (``n_choices`` of the PRL
    actor is the plant's region count unless ``n_d`` is set)."""
    obj = registry.resolve("actor", config.actor) if registry.known("actor", config.actor) else None
    return _actor_info_of(config, id(obj))  # a re-registered or reloaded actor is read anew


@functools.lru_cache(maxsize=256)
def _actor_info_of(config, _object_id) -> ActorInfo:
    from . import systems
    return actor_info(make_actor(config, systems.make(config.plant)[0]))


def make_actor(config, system) -> nn.Module:
    """The actor a config names (``prl_jax.registry``): 'rl', 'prl', a registered name, or
    ``package.module:attribute``, each a Flax module or a function ``(config, system) ->
    module``."""
    if not registry.known("actor", config.actor):
        raise ValueError(f"Config.actor: unknown actor {config.actor!r}; choose one of "
                         f"{', '.join(registry.names('actor'))}, give 'package.module:attribute', or pass actor=")
    obj = registry.resolve("actor", config.actor)
    if isinstance(obj, nn.Module):
        return obj
    builtin = registry.is_builtin("actor", config.actor)
    module = obj(config, system) if builtin else call_user(obj, f"actor {config.actor!r}", config, system)
    if not isinstance(module, nn.Module):
        raise ValueError(f"actor {config.actor!r}: expected a Flax module or a function "
                         f"(config, system) -> module, got {type(module).__name__}")
    return module
