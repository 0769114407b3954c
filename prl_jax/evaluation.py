"""What an evaluation measures: the built-in keys and a user's metrics, declared once.

Every ``eval_every`` episodes the trainer rolls the deterministic policy out from x0 and
records ``C`` (its cost) and ``V_pred`` (the critic's V(x0, 0)). A *metric* adds keys of
its own: a function ``metric(view: EvalView) -> {name: scalar}``, traced inside the
training program at every evaluation, named in ``Config.eval_metrics`` (a registered
name, ``registry.register("metric", name, fn)``, or ``package.module:attribute``). Its
keys travel the way ``C`` does -- ``RunResult.eval_metrics``, ``run(progress=)``, the
trackers, and in a sweep ``results.json`` (``eval``), ``curves.csv`` (``eval_<key>``)
and, for the keys the metric lists in its ``summary`` attribute, a ``summary.md`` column
(median over the seeds of the final evaluation). A key that collides with a built-in
one, another metric's, or that is not a scalar is refused when the program is built,
naming the metric; so is a ``summary`` key the metric does not return.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

#: the keys every evaluation has (the trainer's own), and the names records use beside them
BUILTIN_KEYS = ("C", "V_pred", "stopped")
RESERVED_KEYS = BUILTIN_KEYS + ("J", "episodes")


class EvalView(NamedTuple):
    """What a metric sees of one run at one evaluation (traced values, plant units)."""

    actor_params: Any    # the evaluated policy's parameters
    critic_params: Any
    trajectory: Any      # systems.Trajectory of the deterministic rollout: states (N+1, n_x), controls, modes, cost
    policy: Callable     # obs (x, t) -> u in plant units
    q_value: Callable    # (obs, u) -> Q, the return-to-go in cost units (so V = -Q(obs, policy(obs)))
    system: Any
    params: Any
    config: Any
    hp: dict             # the run's traced hyperparameters


def names(config) -> tuple[str, ...]:
    """The metrics a config names (``Config.eval_metrics``, comma-separated)."""
    text = getattr(config, "eval_metrics", None) or ""
    return tuple(n.strip() for n in text.split(",") if n.strip())


def resolve(config) -> tuple[tuple[str, Callable], ...]:
    """``(name, function)`` of every metric the config names (a ValueError naming an
    unknown one)."""
    from . import registry
    out = []
    for name in names(config):
        fn = registry.resolve("metric", name)
        if not callable(fn):
            raise ValueError(f"metric {name!r}: need a function (view) -> {{name: scalar}}, got {fn!r}")
        out.append((name, fn))
    return tuple(out)


def summary_keys(metrics) -> tuple[str, ...]:
    """The keys the metrics ask ``summary.md`` to show (their ``summary`` attributes)."""
    return tuple(k for _, fn in metrics for k in getattr(fn, "summary", ()))


def compute(metrics, view: EvalView, taken=BUILTIN_KEYS) -> dict[str, jax.Array]:
    """Every metric's keys at one evaluation, checked: scalars, no key twice, none of
    ``taken``, and each ``summary`` key returned."""
    from .attributes import call_user
    out: dict[str, jax.Array] = {}
    for name, fn in metrics:
        got = call_user(fn, f"metric {name!r}", view)
        if not isinstance(got, dict):
            raise ValueError(f"metric {name!r}: returned {type(got).__name__}, need a dict {{name: scalar}}")
        for key, value in got.items():
            if not isinstance(key, str) or not key or key in RESERVED_KEYS or key in taken or key in out:
                raise ValueError(f"metric {name!r}: key {key!r} is taken (built-in keys "
                                 f"{', '.join(RESERVED_KEYS)}, and each key once over all metrics)")
            value = jnp.asarray(value)
            if value.shape != () or not jnp.issubdtype(value.dtype, jnp.number):
                raise ValueError(f"metric {name!r}: {key!r} must be a numeric scalar, got shape "
                                 f"{value.shape} and dtype {value.dtype}")
            out[key] = value.astype(view.params.x0.dtype)
        missing = [k for k in getattr(fn, "summary", ()) if k not in got]
        if missing:
            raise ValueError(f"metric {name!r}: its summary names {missing}, which it does not return "
                             f"(it returns {sorted(got)})")
    return out
