"""Margins derived from a plant's guards, for a plant that gives none: the smooth
surrogates the model-based refinement (``prl_jax.refine``) keeps states inside a region
with.

A guard written as comparisons joined by ``&``, ``|`` and ``~`` -- ``(x[1] >= -5) &
(x[0] <= -2)`` -- has a margin of the same shape: each comparison ``a <= b`` (or ``<``)
becomes ``b - a``, ``&`` the minimum, ``|`` the maximum, ``~`` the negation, ``jnp.all``
/ ``jnp.any`` the min / max over its axes. It is positive where the guard holds and
negative where it does not (a tie, where ``>`` and ``>=`` differ, is 0), in the state's
own units: on fo, mr and spring it is the margin their authors wrote by hand. The guard's
jaxpr is read, so any guard traced from ``jnp`` code works; one that decides through
something else (``==``, a table, a boolean turned into a number) is refused in one line
that names it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.extend import core

_COMPARE = {"lt": lambda a, b: b - a, "le": lambda a, b: b - a,
            "gt": lambda a, b: a - b, "ge": lambda a, b: a - b}
_LOGIC = {"and": jnp.minimum, "or": jnp.maximum}
_REDUCE = {"reduce_and": jnp.min, "reduce_or": jnp.max}
_SHAPE = {"squeeze", "reshape", "broadcast_in_dim", "slice", "transpose", "expand_dims", "copy", "copy_p"}
_CALLS = {"jit", "pjit", "closed_call", "core_call"}


class NoMargin(ValueError):
    """A guard whose result does not come from comparisons joined by and / or / not."""


def _is_bool(v) -> bool:
    return getattr(v.aval, "dtype", None) == jnp.bool_


def _eval(jaxpr: core.Jaxpr, consts, args, marks_in, dtype):
    """Evaluate ``jaxpr`` on ``args`` and, beside every value, its mark: for a boolean its
    margin (an array), for a number computed from a boolean the name of the operation
    that made it one (a string); None otherwise. Returns the outputs' marks."""
    env, marks = {}, {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    def mark(v):
        if isinstance(v, core.Literal):
            return jnp.asarray(jnp.inf if v.val else -jnp.inf, dtype) if _is_bool(v) else None
        return marks.get(v, "a boolean input" if _is_bool(v) else None)

    for v, a in zip(jaxpr.constvars, consts):
        env[v] = a
    for v, a, m in zip(jaxpr.invars, args, marks_in):
        env[v] = a
        if m is not None:
            marks[v] = m
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        vals = [read(v) for v in eqn.invars]
        params = eqn.primitive.get_bind_params(eqn.params)
        with eqn.ctx.manager:
            out = eqn.primitive.bind(*vals, **params)
        for v, o in zip(eqn.outvars, out if eqn.primitive.multiple_results else [out]):
            env[v] = o
        ms = [mark(v) for v in eqn.invars]
        if name in _CALLS:
            inner = eqn.params["jaxpr"]
            for v, m in zip(eqn.outvars, _eval(inner.jaxpr, inner.consts, vals, ms, dtype)):
                if m is not None:
                    marks[v] = m
            continue
        why = next((m for m in ms if isinstance(m, str)), None)   # a boolean turned number, upstream
        if not any(_is_bool(v) for v in eqn.outvars):
            if why is not None or any(isinstance(m, jax.Array) for m in ms):
                for v in eqn.outvars:
                    marks[v] = why or f"`{name}`"
            continue
        if why is not None:
            m = why
        elif name in _COMPARE and not _is_bool(eqn.invars[0]):
            m = _COMPARE[name](*(jnp.asarray(x, dtype) for x in vals))
        elif name == "convert_element_type" and _is_bool(eqn.invars[0]):
            m = ms[0]
        elif not all(isinstance(m, jax.Array) for m in ms):
            m = f"`{name}`"
        elif name in _LOGIC:
            m = _LOGIC[name](*ms)
        elif name == "not":
            m = -ms[0]
        elif name in _REDUCE:
            m = _REDUCE[name](ms[0], axis=tuple(eqn.params["axes"]))
        elif name in _SHAPE:
            m = eqn.primitive.bind(ms[0], *vals[1:], **params)
        else:
            m = f"`{name}`"
        for v in eqn.outvars:
            marks[v] = m
    return [mark(v) for v in jaxpr.outvars]


def derive_margin(guard, params, n_x: int, dtype=jnp.float32):
    """``m(params, x)``: the margin of ``guard(params, x)`` (module docstring), or
    ``NoMargin`` naming what the guard decides through."""
    closed = jax.make_jaxpr(guard)(params, jnp.zeros((n_x,), dtype))
    out = closed.jaxpr.outvars
    if len(out) != 1 or not _is_bool(out[0]) or out[0].aval.shape != ():
        raise NoMargin(f"it returns {', '.join(str(v.aval) for v in out)}, not one boolean")

    def margin(p, x):
        (m,) = _eval(closed.jaxpr, closed.consts, jax.tree.leaves((p, x)), [None] * len(closed.jaxpr.invars),
                     jnp.result_type(x))
        return m

    why = margin(params, jnp.zeros((n_x,), dtype))
    if isinstance(why, str):
        raise NoMargin(f"its result comes through {why}, which has no margin (only <, <=, >, >= "
                       f"joined by &, |, ~, jnp.all and jnp.any have one)")
    return margin


def with_margins(system, params):
    """``system`` itself if it gives margins, else a copy with margins derived from its
    guards; a ValueError of one line when they cannot be derived."""
    if system.margins is not None:
        return system
    if system.mode_fn is not None:
        raise ValueError(f"plant {system.name!r} gives no margins and cannot have them derived: its "
                         f"regions come from mode_fn, not guards; give HybridSystem(margins=...)")
    derived = []
    for i, g in enumerate(system.guards[: system.n_regions - 1]):
        try:
            derived.append(derive_margin(g, params, system.n_x, params.x0.dtype))
        except NoMargin as e:
            raise ValueError(f"plant {system.name!r} gives no margins and guard {i} "
                             f"({system.region_names[i]}) has none to derive: {e}; give "
                             f"HybridSystem(margins=...)") from None
    return dataclasses.replace(system, margins=tuple(derived))
