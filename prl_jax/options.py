"""Option sets: named bundles of the learning options of a ``Config``.

* ``paper`` -- the paper's method as published (one-step DDPG, sigma = 0.05, tau = 0.005,
  lr 1e-3 / 2e-3, episodes from x0): the reproduction. Its values are the ``Config``
  defaults and never change silently.
* ``tuned`` -- the improved set measured in ``experiments/learning_quality``: model-free,
  and chosen without any knowledge of the optimal trajectory (no shaping toward an
  interface, no region labels for the selector).
* ``scaled`` -- ``tuned`` in the plant's own units (``prl_jax.scales``): the networks see
  scaled states, the critic learns costs over the plant's cost scale, and the start
  perturbation is a fraction of each state coordinate's scale.

An option set fixes only *how* a run learns; the plant, the actor, the network shapes
(the sweep's settings), the episode count and the Gumbel temperature stay the caller's.
A config's ``option_set`` is derived from its values, so every result names what it ran
with: ``'tuned'``, or ``'tuned + sigma=0.1'`` after a change.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # config imports this module; this one reads a config's class from the config
    from .config import Config

#: the fields an option set governs
OPTION_FIELDS = ("rule", "n_step", "n_envs", "policy_delay", "normalize_time",
                 "scaled_obs", "scaled_reward", "scaled_x0_noise", "patience", "patience_tol",
                 "actor_head_scale",
                 "actor_lr", "critic_lr", "actor_lr_decay", "critic_lr_decay", "tau", "sigma",
                 "noise_correlation", "sigma_decay", "gamma",
                 "x0_noise", "x0_noise_decay", "sat_guard", "sat_bound", "policy_average", "selector_balance", "target_noise",
                 "target_noise_clip", "alpha_init", "entropy_target", "log_std_init",
                 "population_every", "population_fraction", "population_perturb", "population_fields")

OPTION_SETS: dict[str, dict] = {
    "paper": {},
    "tuned": {"n_step": 10, "n_envs": 4, "noise_correlation": 0.99, "tau": 0.01, "policy_average": 0.0005,
              "sat_guard": 1.0, "x0_noise": 0.25, "x0_noise_decay": 1.0},
}
# tuned in the plant's own units (prl_jax.scales): observations, rewards and the start
# perturbation, which is fo's tuned 0.25 expressed in fo's state scale (2.98)
OPTION_SETS["scaled"] = {**OPTION_SETS["tuned"], "scaled_obs": True, "scaled_reward": True,
                         "scaled_x0_noise": True, "x0_noise": 0.1}


def names() -> list[str]:
    return list(OPTION_SETS)


def values(name: str, config_class: type[Config]) -> dict:
    """Every option field's value in the named set: the set's own, and the declared
    defaults of ``config_class`` (``Config``, or a subclass) for the rest."""
    if name not in OPTION_SETS:
        raise ValueError(f"unknown option set {name!r}; choose from {', '.join(OPTION_SETS)}")
    defaults = {f.name: f.default for f in dataclasses.fields(config_class) if f.name in OPTION_FIELDS}
    return {**defaults, **OPTION_SETS[name]}


def changes(config: Config) -> tuple[str, dict]:
    """The option set ``config`` is closest to, and the option fields it changed from it."""
    best, diff = None, None
    for name in OPTION_SETS:
        d = {k: getattr(config, k) for k, v in values(name, type(config)).items() if getattr(config, k) != v}
        if diff is None or len(d) < len(diff):
            best, diff = name, d
    return best, diff


def apply(config: Config, name: str, overrides: dict | None = None) -> Config:
    """``config`` with every option field set to the named set's value, then ``overrides``
    (one replace, so only the result is checked). An option that ``config`` changed from
    its own set (``Config(population_every=50)`` is ``paper + population_every=50``) and
    that the set would replace is refused, naming it, unless ``overrides`` gives it again:
    silently training without it is the mistake this catches. A config records no history,
    so a value that its closest set gives counts as that set's (``Config(n_step=10)`` is
    ``paper + n_step=10``, but five of tuned's values given by hand are ``tuned`` minus the
    rest, and another set replaces them without a word)."""
    overrides = overrides or {}
    new = values(name, type(config))
    _, diff = changes(config)
    lost = {k: v for k, v in diff.items() if k not in overrides and new[k] != v}
    if lost:
        given = ", ".join(f"{k}={v!r}" for k, v in sorted(lost.items()))
        raise ValueError(f"option set {name!r} would replace {given}, which the config set before it; pass "
                         f"{'it' if len(lost) == 1 else 'them'} after the set: with_options({name!r}, {given})")
    return config.replace(**{**new, **overrides})


def describe(config: Config) -> str:
    """The option set ``config`` matches, or the closest one plus what differs; then the
    fields that label claims (the set's own values, the changes) which the config's rule
    ignores (``rules.ignores``): 'tuned + rule=sac (noise_correlation ignored by rule sac)'."""
    from .rules import ignored_options
    best, diff = changes(config)
    label = best if not diff else best + " + " + ", ".join(f"{k}={v}" for k, v in sorted(diff.items()))
    ignored = [k for k in ignored_options(config.rule) if k in OPTION_SETS[best] or k in diff]
    return label + (f" ({', '.join(ignored)} ignored by rule {config.rule})" if ignored else "")
