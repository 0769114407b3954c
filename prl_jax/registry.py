"""One registry for what a config names by string: plants, actors, learning rules, metrics.

A name is a registered one (the built-ins: the paper's plants, ``rl``/``prl``,
``ddpg``/``td3``/``sac``; and whatever a user registers) or ``package.module:attribute``.
What each kind's object is: a plant, a zero-argument factory of ``(system, params)`` or
the pair (``prl_jax.systems``); an actor, a Flax module or a factory
``(config, system) -> module`` (``prl_jax.networks``); a rule, a factory
``RuleContext -> LearningRule`` (``prl_jax.rules``); a metric, a function
``EvalView -> {name: scalar}`` (``prl_jax.evaluation``, none built in). What an actor or a rule can do is
declared on the object itself (``networks.actor_info``, ``rules.ignores``).
"""

from __future__ import annotations

from typing import Any

from .attributes import is_own_module, load_attribute

KINDS = ("plant", "actor", "rule", "metric")
_ENTRIES: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
_LOADED: set[str] = set()  # kinds whose built-ins are registered


def _kind(kind: str) -> dict[str, Any]:
    if kind not in _ENTRIES:
        raise ValueError(f"registry: unknown kind {kind!r}; choose from {', '.join(KINDS)}")
    if kind not in _LOADED:  # the module that defines the built-ins registers them on import
        _LOADED.add(kind)  # first: that module's own register calls come back here
        import importlib
        try:
            importlib.import_module({"plant": ".systems", "actor": ".networks", "rule": ".rules",
                                     "metric": ".evaluation"}[kind], __package__)
        except BaseException:
            _LOADED.discard(kind)
            raise
    return _ENTRIES[kind]


def register(kind: str, name: str, obj: Any, *, overwrite: bool = False) -> None:
    """Register ``obj`` as the ``kind`` called ``name`` (then ``Config(actor=name)``,
    ``--actor name`` and sweep files name it like a built-in)."""
    entries = _kind(kind)  # the built-ins first, so that a user's name never hides one by accident
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"{kind} name must be a non-empty string without ':', got {name!r}")
    if name in entries and not overwrite:
        raise ValueError(f"{kind} {name!r} is already registered (pass overwrite=True to replace it)")
    entries[name] = obj


def names(kind: str) -> list[str]:
    """The registered names of ``kind``, in the order they were registered."""
    return list(_kind(kind))


def known(kind: str, name: str) -> bool:
    """``name`` is registered or a ``package.module:attribute`` path (checked when loaded)."""
    return isinstance(name, str) and (name in _kind(kind) or ":" in name)


def resolve(kind: str, name: str) -> Any:
    """The object ``name`` stands for, or a ValueError of one line that lists the known
    names."""
    entries = _kind(kind)
    if isinstance(name, str) and name in entries:
        return entries[name]
    if isinstance(name, str) and ":" in name:
        return load_attribute(name, kind)
    known = (f"choose from {', '.join(sorted(entries))}, or give" if entries
             else f"none is registered (prl_jax.registry.register({kind!r}, name, obj)); give")
    raise ValueError(f"unknown {kind} {name!r}; {known} 'package.module:attribute'")


def is_builtin(kind: str, name: str) -> bool:
    """``name`` is one of prl_jax's own (called directly; a user's factory is called
    through ``attributes.call_user``, whose errors are one line)."""
    return name in _kind(kind) and user_module(kind, name) is None  # registered names hold no ':'


def user_module(kind: str, name: str) -> str | None:
    """The module that defines the object registered as ``name``, when it is not
    prl_jax's own (a user's registered actor or rule: the sweep digests that module's
    source into its group ids, as it does for ``module:attribute`` names); else None."""
    obj = _kind(kind).get(name)
    if obj is None:
        return None
    module = getattr(obj, "__module__", None) or type(obj).__module__
    return None if is_own_module(module) else module
