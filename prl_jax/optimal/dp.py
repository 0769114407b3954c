"""Dynamic programming on a state grid for low-dimensional plants (paper eq. 5, discrete).

``V_N = psi`` and ``V_k(x) = min_u [L_q(x)(x, u) dt + V_{k+1}(x + f_q(x)(x, u) dt)]``
on a regular grid, with multilinear interpolation of ``V_{k+1}`` and the minimum over a
control grid. The mode is evaluated at the grid point itself, so the switching
structure is handled globally (no gradient ever crosses an interface). The greedy
rollout of the grid value gives a control sequence from x0 that the schedule polish
then sharpens. Cost: grid points x controls x steps, so n_x <= 2 in practice.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..systems.core import HybridSystem, PlantParams

Array = jax.Array


class ValueGrid(NamedTuple):
    """Discrete value ``V_k`` on a grid: ``values[k]`` has shape ``shape`` over the box
    [lo, hi]; ``dt`` is the step it was computed with (t_k = k dt)."""
    lo: Array      # (n_x,)
    hi: Array      # (n_x,)
    values: Array  # (N+1, n_1, ..., n_{n_x})
    dt: float


def interpolate(values: Array, lo: Array, hi: Array, x: Array) -> Array:
    """Multilinear interpolation of grid ``values`` at x; outside the box the value at
    the nearest box point plus a penalty growing with the distance (leaving is costly)."""
    shape = jnp.asarray(values.shape)
    n_x = x.shape[0]
    span = hi - lo
    pos = (jnp.clip(x, lo, hi) - lo) / span * (shape - 1)
    i0 = jnp.clip(jnp.floor(pos), 0, shape - 2).astype(jnp.int32)
    w = pos - i0
    out = jnp.zeros((), values.dtype)
    for corner in itertools.product((0, 1), repeat=n_x):
        c = jnp.asarray(corner)
        weight = jnp.prod(jnp.where(c == 1, w, 1.0 - w))
        out = out + weight * values[tuple(i0 + c)]
    outside = jnp.sum(jnp.abs(x - jnp.clip(x, lo, hi)) / span)
    return out + 10.0 * (1.0 + jnp.max(values) - jnp.min(values)) * outside


def _controls(params: PlantParams, n: int) -> Array:
    """Control grid: ``n`` points per control axis over [u_low, u_high] (product grid)."""
    axes = [jnp.linspace(params.u_low[i], params.u_high[i], n) for i in range(params.u_low.shape[0])]
    mesh = jnp.meshgrid(*axes, indexing="ij")
    return jnp.stack([m.ravel() for m in mesh], axis=-1)


def grid_points(lo: Array, hi: Array, n_grid: tuple[int, ...]) -> Array:
    axes = [jnp.linspace(lo[i], hi[i], n) for i, n in enumerate(n_grid)]
    mesh = jnp.meshgrid(*axes, indexing="ij")
    return jnp.stack([m.ravel() for m in mesh], axis=-1)


def solve_grid(system: HybridSystem, params: PlantParams, lo: Array, hi: Array,
               n_grid: tuple[int, ...], n_controls: int) -> ValueGrid:
    """Backward DP over ``system.n_steps`` steps on the box [lo, hi]: ``n_grid`` points
    per state axis, ``n_controls`` per control axis (a product grid if n_u > 1)."""
    if len(n_grid) != system.n_x:
        raise ValueError(f"plant {system.name!r}: n_grid has {len(n_grid)} entries, expected n_x = {system.n_x}")
    lo, hi = jnp.asarray(lo, params.x0.dtype), jnp.asarray(hi, params.x0.dtype)
    xs = grid_points(lo, hi, n_grid)                       # (G, n_x)
    us = _controls(params, n_controls).astype(xs.dtype)    # (C, n_u)
    step = jax.vmap(jax.vmap(lambda x, u: system.euler(params, x, u), (None, 0)), (0, None))
    x_next, _, cost = step(xs, us)                         # (G, C, n_x), (G, C)
    v_n = jax.vmap(lambda x: system.terminal(params, x))(xs).reshape(n_grid)

    def back(v_next, _):
        interp = jax.vmap(jax.vmap(lambda y: interpolate(v_next, lo, hi, y)))(x_next)
        v = jnp.min(cost + interp, axis=1).reshape(n_grid)
        return v, v

    _, vs = jax.lax.scan(back, v_n, None, length=system.n_steps)
    values = jnp.concatenate([vs[::-1], v_n[None]], axis=0)
    return ValueGrid(lo, hi, values, system.dt)


def greedy_rollout(system: HybridSystem, params: PlantParams, grid: ValueGrid,
                   n_fine: int = 2001) -> Array:
    """Controls (N, n_u) of the greedy policy of the grid value from x0, the minimum over
    a fine control grid evaluated at the actual (off-grid) state."""
    us = _controls(params, n_fine if system.n_u == 1 else max(3, int(round(n_fine ** (1 / system.n_u)))))
    us = us.astype(params.x0.dtype)

    def body(x, v_next):
        x_next, _, cost = jax.vmap(lambda u: system.euler(params, x, u))(us)
        q = cost + jax.vmap(lambda y: interpolate(v_next, grid.lo, grid.hi, y))(x_next)
        j = jnp.argmin(q)
        return x_next[j], us[j]

    _, controls = jax.lax.scan(body, params.x0, grid.values[1:])
    return controls


def value(grid: ValueGrid, x: Array, t: Array) -> Array:
    """V(x, t) from the grid: multilinear in x, linear in t between steps t_k = k dt."""
    n = grid.values.shape[0] - 1
    s = jnp.asarray(t) / grid.dt
    # clamped by where, not clip: at t = 0 (or t_f) clip's derivative is 1/2, which halved dV/dt
    s = jnp.where(s < 0.0, 0.0, jnp.where(s > n, float(n), s))
    # t = k dt in float32 divides to just under k for some k (k = 5, 10, 15, ... at dt =
    # 0.01): such a step time belongs to [t_k, t_k+1], as every other one does, or its
    # dV/dt would be the backward difference
    k = jnp.clip(jnp.floor(s + 1e-4), 0, n - 1).astype(jnp.int32)
    a = s - k  # >= -1e-4: a step time read a hair early is values[k] to that precision
    v0 = interpolate(grid.values[k], grid.lo, grid.hi, x)
    v1 = interpolate(grid.values[k + 1], grid.lo, grid.hi, x)
    return (1.0 - a) * v0 + a * v1
