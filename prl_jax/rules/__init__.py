"""Learning rules: the seam between the trainer and the method that learns.

A rule is a factory ``make(ctx: RuleContext) -> LearningRule``: pure functions closed over
the networks and the static part of the config, in the optax style (a NamedTuple of
functions, states as pytrees). The trainer owns the loop -- rollouts, the replay buffer
in the scan carry, evaluation, divergence checks -- and calls only these functions, so a
new rule (TD3, SAC, your own) is one module and no edit to ``make_trainer``:

* ``init(key, hp) -> state``: the learner state (parameters, targets, optimiser states);
* ``record(obs, action, reward, next_obs, done) -> pytree``: what the buffer stores per
  transition (default: ``buffer.Transition``);
* ``sample(buffer, key, count) -> batch``: how an update reads the buffer (``count``
  records written so far);
* ``update(state, batch, key, hp) -> (state, metrics)``: one learning step; ``metrics``
  is a dict of scalars, averaged per episode into the run's metrics;
* ``actor_params(state)``: the parameters that act (and are evaluated);
* ``critic_params(state)``: parameters for ``ctx.critic.apply(params, obs, u)``, used for
  the critic's prediction V(x0, 0) = -Q(obs0, mu(obs0)) at every evaluation;
* ``explore(state, obs, noise, k, keys, hp, progress) -> (actions, noise)``: how it acts
  while learning (``exploration``); None: Gaussian noise around the deterministic actor.

Built in: ``ddpg`` (the paper's rule; with the n-step, saturation-guard and
load-balancing options), ``td3`` and ``sac`` (a stochastic actor with entropy tuning,
which explores by sampling it). ``Config.rule`` may also name
``package.module:attribute``, a factory with the signature above.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from .. import buffer as replay


class RuleContext(NamedTuple):
    """What a rule is built from: the static config, the modules, and sizes."""

    config: Any        # prl_jax.config.Config (static fields fix shapes and loop lengths)
    actor: Any         # flax module, actor protocol of prl_jax.networks
    critic: Any        # flax module, critic protocol
    obs_dim: int
    n_u: int
    n_updates: int     # updates of the whole run (for learning-rate schedules)


def default_record(obs, action, reward, next_obs, done) -> replay.Transition:
    return replay.Transition(obs, action, reward, next_obs, done)


class LearningRule(NamedTuple):
    init: Callable[..., Any]
    update: Callable[..., tuple[Any, dict]]
    sample: Callable[..., Any]
    actor_params: Callable[[Any], Any]
    critic_params: Callable[[Any], Any]
    record: Callable[..., Any] = default_record
    explore: Callable[..., Any] | None = None


def ignores(*fields: str):
    """Declare the option fields (``options.OPTION_FIELDS``) a rule factory never reads:
    ``@ignores("sigma")`` above ``make``. ``Config.option_set`` names those its option
    set claims, so a result does not claim what did not run."""
    def mark(factory):
        factory.ignores = tuple(fields)
        return factory
    return mark


def ignored_options(name: str) -> tuple[str, ...]:
    """The option fields the rule ``name`` declares it ignores (none for a rule that
    declares nothing, or one passed to ``run`` as an object under a label)."""
    from .. import registry
    if not registry.known("rule", name):
        return ()
    try:
        return tuple(getattr(registry.resolve("rule", name), "ignores", ()))
    except ValueError:  # not importable: make_rule reports it where it matters
        return ()


#: the built-in rules (registered in ``prl_jax.registry`` below)
RULES = ("ddpg", "td3", "sac")


def make_rule(ctx: RuleContext) -> LearningRule:
    """The rule ``ctx.config.rule`` names, built for ``ctx``."""
    from .. import registry
    from ..attributes import call_user
    name = ctx.config.rule
    if not registry.known("rule", name):
        raise ValueError(f"Config.rule: unknown learning rule {name!r}; choose one of "
                         f"{', '.join(registry.names('rule'))}, give 'package.module:attribute', or pass rule=")
    factory = registry.resolve("rule", name)
    rule = factory(ctx) if registry.is_builtin("rule", name) else call_user(factory, f"rule {name!r}", ctx)
    if not isinstance(rule, LearningRule):
        raise ValueError(f"rule {name!r}: the factory must return a LearningRule, got "
                         f"{type(rule).__name__}")
    return rule


def _register_builtins() -> None:
    from .. import registry
    from . import ddpg, sac, td3
    for name, module in zip(RULES, (ddpg, td3, sac)):
        registry.register("rule", name, module.make)


_register_builtins()
