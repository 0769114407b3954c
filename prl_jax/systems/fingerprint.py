"""A plant's fingerprint: a hash of everything that determines its numbers.

Two plants with the same fingerprint compute the same trajectories and costs, so cached
work (a sweep's finished groups, its reference optimum, compiled programs) keyed on it
is never stale: editing a user plant's module -- a weight, a guard, a constant -- changes
it. It hashes the static structure (dimensions, horizon, step, names), the jaxprs of
every guard, vector field, stage cost, the terminal cost and the margins traced on
example inputs (which hold their literal constants and any closed-over arrays), and the
values of the parameters.
"""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np

from .core import HybridSystem, PlantParams


def _jaxpr_text(fn, *args) -> str:
    closed = jax.make_jaxpr(fn)(*args)
    consts = "".join(np.asarray(c).tobytes().hex() for c in closed.consts)
    return str(closed.jaxpr) + consts


def fingerprint(system: HybridSystem, params: PlantParams) -> str:
    """A 16-hex-digit hash of the plant's structure, functions and parameter values.

    Raises whatever tracing the plant's functions raises (a plant that cannot be traced
    has no fingerprint; ``systems.check`` says why)."""
    h = hashlib.sha1()
    static = (system.n_x, system.n_u, float(system.t_f), float(system.dt), system.n_regions,
              system.region_names, system.state_names)
    h.update(repr(static).encode())
    # example inputs on the host (as eager JAX operations, ``jnp.zeros`` would compile small
    # programs in every fresh process); the dtype ``jnp.asarray(x0)`` would have
    x = np.zeros(system.n_x, jax.dtypes.canonicalize_dtype(np.asarray(params.x0).dtype))
    u = np.zeros(system.n_u, x.dtype)
    h.update(_jaxpr_text(lambda p, x: system.mode(p, x), params, x).encode())
    for i in range(system.n_regions):
        h.update(_jaxpr_text(lambda p, x, u: system.f(p, x, u, jnp.int32(i)), params, x, u).encode())
        h.update(_jaxpr_text(lambda p, x, u: system.stage_cost(p, x, u, jnp.int32(i)), params, x, u).encode())
    h.update(_jaxpr_text(lambda p, x: system.terminal(p, x), params, x).encode())
    for g in system.margins or ():
        h.update(_jaxpr_text(lambda p, x: jnp.asarray(g(p, x)), params, x).encode())
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        a = np.asarray(leaf)
        h.update(jax.tree_util.keystr(path).encode() + str(a.dtype).encode() + a.tobytes())
    return h.hexdigest()[:16]
