"""Mode-schedule parameterisation of the discrete problem and its polish.

With the region of every step fixed -- a schedule ``q_0..q_{N-1}`` -- the Euler dynamics
``x_{k+1} = x_k + f_{q_k}(x_k, u_k) dt`` and the cost are smooth in u, so the jump of the
true cost at a switching step (paper eq. 3-4: ``f`` and ``L`` change with q(x)) is gone.
The schedule is then enforced as constraints ``x_k in R_{q_k}`` with a margin: each
interface near ``x_k`` is located by bisection along the coordinate axes (only the
boolean guards are known, no signed distance) and replaced by the plane through the
crossing points. An augmented Lagrangian with L-BFGS inner steps solves the resulting
smooth constrained problem; re-probing at the new iterate refines the planes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..systems.core import HybridSystem, PlantParams
from . import lbfgs

Array = jax.Array


def forced_rollout(system: HybridSystem, params: PlantParams, controls: Array,
                   schedule: Array) -> tuple[Array, Array]:
    """States ``x_0..x_N`` (N+1, n_x) and cost when step k uses region ``schedule[k]``
    whatever the state (no clipping: the polish keeps u in the box by constraints)."""
    def body(x, inp):
        u, q = inp
        x_next = x + system.f(params, x, u, q) * system.dt
        return x_next, (x_next, system.stage_cost(params, x, u, q) * system.dt)

    x_n, (xs, cs) = jax.lax.scan(body, params.x0, (controls, schedule))
    states = jnp.concatenate([params.x0[None], xs], axis=0)
    return states, jnp.sum(cs) + system.terminal(params, x_n)


class Planes(NamedTuple):
    """Local linear constraints ``normal . x_k <= rhs`` (one slot per region, per step)."""
    normal: Array  # (N, n_regions, n_x), unit rows
    rhs: Array     # (N, n_regions)
    active: Array  # (N, n_regions) bool


# probe points along a ray, as fractions of the radius: fine near 0, then uniform (powers of
# two and multiples of 1/32, exact in any float; numpy's, as eager JAX operations would
# compile small programs at import)
_RAY = np.concatenate([2.0 ** -np.arange(24.0, 5.0, -1.0), np.linspace(1 / 32, 1.0, 32)])


def _first_flip(system, params, x, q, d, n_bisect=48):
    """Smallest s in (0, 1] with ``[mode(x + s d) == q]`` different from s = 0, by a
    scan and bisection. Returns (s, region beyond, found)."""
    inside0 = system.mode(params, x) == q
    ray = jnp.asarray(_RAY, x.dtype)
    modes = jax.vmap(lambda s: system.mode(params, x + s * d))(ray)
    flips = (modes == q) != inside0
    found = jnp.any(flips)
    j = jnp.argmax(flips)
    hi = ray[j]
    lo = jnp.where(j > 0, ray[jnp.maximum(j - 1, 0)], 0.0)

    def bisect(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        flip = (system.mode(params, x + mid * d) == q) != inside0
        return jnp.where(flip, lo, mid), jnp.where(flip, mid, hi)

    lo, hi = jax.lax.fori_loop(0, n_bisect, bisect, (lo, hi))
    return hi, system.mode(params, x + hi * d), found


def probe_planes(system: HybridSystem, params: PlantParams, states: Array, schedule: Array,
                 radius: Array, margin: Array) -> Planes:
    """Constraints keeping each ``x_k`` (k < N) in region ``schedule[k]`` by ``margin``.

    Along +-e_i (i < n_x, up to ``radius[i]``) find where membership of ``R_{q_k}``
    changes; crossings into the same region r are taken as one interface plane
    through those points (exact for plane interfaces). Inside ``R_{q_k}`` the plane to
    every neighbouring region is a constraint; outside, the plane into ``R_{q_k}``
    (slot ``q_k``) must be passed -- this is how a schedule changes a switching step.
    """
    n_x, m = system.n_x, system.n_regions
    eye = jnp.eye(n_x, dtype=states.dtype) * radius
    dirs = jnp.concatenate([eye, -eye], axis=0)           # (2 n_x, n_x)
    axis = jnp.concatenate([jnp.arange(n_x), jnp.arange(n_x)])

    def per_step(x, q):
        s, beyond, found = jax.vmap(lambda d: _first_flip(system, params, x, q, d))(dirs)
        dist = s * radius[axis]                            # (2 n_x,)
        inside = system.mode(params, x) == q

        def slot(r):
            cand = found & (beyond == r)
            d2 = jnp.where(cand, dist, jnp.inf).reshape(2, n_x)   # (sign, axis)
            pick = jnp.argmin(d2, axis=0)
            dmin = jnp.min(d2, axis=0)
            sg = jnp.where(pick == 0, 1.0, -1.0).astype(x.dtype)
            n = jnp.where(jnp.isfinite(dmin), sg / jnp.where(jnp.isfinite(dmin), dmin, 1.0), 0.0)
            norm = jnp.linalg.norm(n)
            ok = norm > 0
            nh = n / jnp.where(ok, norm, 1.0)
            b = (n @ x + 1.0) / jnp.where(ok, norm, 1.0)
            # inside: stay on this side by the margin; outside: cross into R_q by it
            normal = jnp.where(inside, nh, -nh)
            rhs = jnp.where(inside, b - margin, -b - margin)
            return normal, rhs, ok

        return jax.vmap(slot)(jnp.arange(m))

    normal, rhs, active = jax.vmap(per_step)(states[:-1], schedule)
    return Planes(normal, rhs, active)


class PolishResult(NamedTuple):
    controls: Array   # (N, n_u)
    cost: Array       # forced cost of the controls
    violation: Array  # max constraint violation (state and box)


def polish(system: HybridSystem, params: PlantParams, controls: Array, schedule: Array,
           planes: Planes, *, n_outer: int = 8, n_inner: int = 40,
           rho0: float = 1e3) -> PolishResult:
    """Minimise the forced-schedule cost subject to the plane and box constraints by an
    augmented Lagrangian (multipliers ``lam``, penalty ``rho``), L-BFGS inside."""
    lo, hi = params.u_low, params.u_high

    def parts(u):
        states, cost = forced_rollout(system, params, u, schedule)
        g = jnp.einsum("kri,ki->kr", planes.normal, states[:-1]) - planes.rhs
        g = jnp.where(planes.active, g, -1.0)
        gb = jnp.concatenate([u - hi, lo - u], axis=-1)
        return cost, g, gb

    def lagrangian(u, lam, lamb, rho):
        cost, g, gb = parts(u)
        pen = lambda l, c: jnp.sum(jnp.maximum(0.0, l + rho * c) ** 2 - l ** 2) / (2 * rho)
        return cost + pen(lam, g) + pen(lamb, gb)

    def inner(u, lam, lamb, rho):
        return lbfgs.minimize(lambda v: lagrangian(v, lam, lamb, rho), u, n_inner)

    def outer(_, carry):
        u, lam, lamb, rho, viol_prev = carry
        u = inner(u, lam, lamb, rho)
        _, g, gb = parts(u)
        lam = jnp.maximum(0.0, lam + rho * g)
        lamb = jnp.maximum(0.0, lamb + rho * gb)
        viol = jnp.maximum(jnp.max(g, initial=0.0), jnp.max(gb, initial=0.0))
        rho = jnp.where(viol > 0.25 * viol_prev, rho * 10.0, rho)
        return u, lam, lamb, jnp.minimum(rho, 1e8), viol

    dtype = controls.dtype
    init = (controls, jnp.zeros(planes.rhs.shape, dtype), jnp.zeros((controls.shape[0], 2 * system.n_u), dtype),
            jnp.asarray(rho0, dtype), jnp.asarray(jnp.inf, dtype))
    u, _, _, _, viol = jax.lax.fori_loop(0, n_outer, outer, init)
    cost, _, _ = parts(u)
    return PolishResult(u, cost, viol)
