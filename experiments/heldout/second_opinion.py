"""A second method for the held-out optima, independent of ``prl_jax.optimal``.

* ``grid_dp`` (n_x <= 2): float64 dynamic programming in numpy on a fine state grid with
  a control grid, multilinear interpolation of V_{k+1}, the region evaluated at each grid
  point (so the switching structure is seen globally). Its greedy policy is then rolled
  out through the true discrete dynamics, which gives a feasible cost: an upper bound on
  C* of the same discretisation, from a method that shares no code with the solver.
* ``shooting`` (any n_x): float64 multi-start Adam on the open-loop controls through the
  true discrete cost (projected onto the box), from constant and random smooth starts.
  Gradients do not cross interfaces, so each start ends at its own schedule's optimum:
  the best of them is again an upper bound on C*.

``solve``'s C* passes when no second-method cost is lower than it beyond the float32
replay's rounding. Where one is lower, the suite solves again with that method's controls
as an extra start (``solve(init=...)``) and says so: C* is the best cost known for the
discrete problem, whoever found it.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax


def _np_fns(system, params):
    """Vectorised float64 (mode, f, L, psi) over a batch of states (B, n_x) and controls."""
    p64 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
    mode = jax.jit(jax.vmap(lambda x: system.mode(p64, x)))
    step = jax.jit(jax.vmap(lambda x, u: (x + system.f(p64, x, u) * system.dt,
                                          system.stage_cost(p64, x, u) * system.dt)))
    psi = jax.jit(jax.vmap(lambda x: system.terminal(p64, x)))
    return mode, step, psi


def _interp(values, lo, hi, x):
    """Multilinear interpolation of ``values`` (n_1, ..., n_d) over the box at x (B, d);
    states outside the box are clamped to it and pay a steep penalty."""
    shape = np.asarray(values.shape)
    pos = (np.clip(x, lo, hi) - lo) / (hi - lo) * (shape - 1)
    i0 = np.clip(np.floor(pos).astype(int), 0, shape - 2)
    w = pos - i0
    out = np.zeros(len(x))
    for corner in itertools.product((0, 1), repeat=len(shape)):
        idx = tuple(i0[:, d] + c for d, c in enumerate(corner))
        weight = np.prod([w[:, d] if c else 1.0 - w[:, d] for d, c in enumerate(corner)], axis=0)
        out += weight * values[idx]
    outside = np.sum(np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0), axis=1)
    return out + 1e3 * outside


def grid_dp(system, params, lo, hi, n_grid, n_controls):
    """(value of the grid DP at x0, cost of its greedy policy's true rollout, that rollout's
    controls (N, n_u)) in float64."""
    with jax.enable_x64(True):
        mode, step, psi = _np_fns(system, params)
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        axes = [np.linspace(lo[d], hi[d], n_grid) for d in range(system.n_x)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, system.n_x)
        u_axes = [np.linspace(float(params.u_low[i]), float(params.u_high[i]), n_controls)
                  for i in range(system.n_u)]
        controls = np.stack(np.meshgrid(*u_axes, indexing="ij"), -1).reshape(-1, system.n_u)
        xs = np.repeat(grid, len(controls), 0)
        us = np.tile(controls, (len(grid), 1))
        x_next, cost = (np.asarray(a) for a in step(jnp.asarray(xs), jnp.asarray(us)))
        shape = (n_grid,) * system.n_x
        values = [np.asarray(psi(jnp.asarray(grid))).reshape(shape)]
        for _ in range(system.n_steps):  # the grid dynamics do not depend on k
            q = cost + _interp(values[-1], lo, hi, x_next)
            values.append(q.reshape(len(grid), len(controls)).min(1).reshape(shape))
        values = values[::-1]  # values[k] = V_k
        x = np.asarray(params.x0, float)[None]
        total, used = 0.0, []
        for k in range(system.n_steps):
            xn, c = (np.asarray(a) for a in step(jnp.asarray(np.repeat(x, len(controls), 0)),
                                                 jnp.asarray(controls)))
            best = np.argmin(c + _interp(values[k + 1], lo, hi, xn))
            x, total = xn[best][None], total + c[best]
            used.append(controls[best])
        total += float(np.asarray(psi(jnp.asarray(x)))[0])
        v0 = float(_interp(values[0], lo, hi, np.asarray(params.x0, float)[None])[0])
        return v0, total, np.stack(used)


def shooting(system, params, n_random=12, n_iter=3000, lr=0.05, seed=0):
    """Best true float64 cost over multi-start projected Adam on the open-loop controls."""
    with jax.enable_x64(True):
        p64 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
        lo, hi = jnp.asarray(p64.u_low), jnp.asarray(p64.u_high)
        n = system.n_steps

        def cost(u):
            def body(x, uk):
                x_next = x + system.f(p64, x, uk) * system.dt
                return x_next, system.stage_cost(p64, x, uk) * system.dt
            x_end, costs = jax.lax.scan(body, p64.x0, u)
            return jnp.sum(costs) + system.terminal(p64, x_end)

        opt = optax.adam(lr)

        def descend(u):
            def body(carry, _):
                u, s = carry
                g = jax.grad(cost)(u)
                upd, s = opt.update(g, s)
                return (jnp.clip(u + upd, lo, hi), s), None
            (u, _), _ = jax.lax.scan(body, (u, opt.init(u)), None, n_iter)
            return cost(u), u

        rng = np.random.default_rng(seed)
        levels = np.linspace(0.1, 0.9, 5)
        starts = [np.broadcast_to(np.asarray(lo) + f * np.asarray(hi - lo), (n, system.n_u)) for f in levels]
        t = np.linspace(0.0, 1.0, n)[:, None]
        for _ in range(n_random):  # smooth random controls: a few cosine modes in the box
            a = rng.normal(size=(4, system.n_u))
            wave = sum(a[j] * np.cos(np.pi * j * t) for j in range(4)) / 2.0
            starts.append(np.asarray(lo) + (np.tanh(wave) + 1.0) / 2.0 * np.asarray(hi - lo))
        costs, controls = jax.jit(jax.vmap(descend))(jnp.asarray(np.stack(starts), jnp.float64))
        best = int(jnp.argmin(costs))
        return float(costs[best]), np.asarray(costs), np.asarray(controls[best])
