"""Gradient-based checks of a value function against the HJB equation (paper eq. 5-6).

A value function here is ``value_fn(x, t) -> cost-to-go`` (x of shape (n_x,), t a
scalar; lower is better: C = sum L dt + psi). The checks, all vectorised over
points with ``vmap`` and differentiated with ``jax.grad`` / ``jax.jvp``:

* ``residual``: the continuous HJB residual
  ``R(x, t) = dV/dt + min_u [L_q(x, u) + grad_x V . f_q(x, u)]``, q = q(x) (eq. 5-6 in the
  cost convention; zero for the true V wherever it is differentiable), or with
  ``policy`` the residual of that policy, ``dV/dt + L_q(x, mu) + grad_x V . f_q(x, mu)``;
* ``bellman_residual``: the one-step residual of the *discrete* problem,
  ``V(x, t_k) - min_u [L_q(x, u) dt + V(x + f_q(x, u) dt, t_k + dt)]`` (and
  ``V(x, t_f) - psi(x)`` at the horizon) -- zero for the exact discrete value;
* ``interface_jump``: V on the two sides of a switching interface, extrapolated to it
  with the one-sided directional derivatives (Theorem III.1: V is continuous there,
  its gradient need not be), so a kink does not count as a jump;
* value functions from a trained critic (``value_from_critic``, V = -Q(obs, mu(obs)))
  and from grid dynamic programming (``value_from_dp``);
* statistics per region, along trajectories and on grids (``region_stats``,
  ``along_trajectory``, ``on_grid``); the heat map is ``prl_jax.plots.hjb``.

The minimum over the box [u_low, u_high] is exact when the minimised function is
quadratic in u (control-affine plant, quadratic control cost: the quadratic model from
the gradient and Hessian at the box centre is minimised over the box in closed form)
and otherwise comes from a fine grid search refined by golden sections; ``method="auto"``
takes the better of the two, which is always a feasible value.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .systems.core import HybridSystem, PlantParams

Array = jax.Array
ValueFn = Callable[[Array, Array], Array]
Policy = Callable[[Array], Array]

_METHODS = ("auto", "quadratic", "search")


# ---- inputs -------------------------------------------------------------------------------

def _dtype(params: PlantParams):
    """The plant's dtype, as ``jnp.asarray(params.x0)`` would have it (without converting)."""
    x0 = params.x0
    return jax.dtypes.canonicalize_dtype(x0.dtype if hasattr(x0, "dtype") else np.result_type(x0))


def _traced(*values) -> bool:
    """Whether any leaf of ``values`` (arrays, numbers, lists of them) is a tracer."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(values))


def _xp(*values):
    """numpy for concrete inputs, jax.numpy under a trace: as eager JAX operations, each
    conversion, reshape and broadcast compiles a small program in every fresh process."""
    return jnp if _traced(*values) else np


def _points(system: HybridSystem, params: PlantParams, xs, ts):
    """(P, n_x) states and (P,) times in the plant's dtype, checked (``_xp``)."""
    xp = _xp(xs, ts)
    dtype = _dtype(params)
    xs = xp.asarray(xs, dtype)
    if xs.ndim == 1 and system.n_x == 1:
        xs = xs[:, None]
    if xs.ndim != 2 or xs.shape[1] != system.n_x:
        raise ValueError(f"plant {system.name!r}: xs must have shape (P, n_x) = (P, {system.n_x}), "
                         f"got {tuple(xs.shape)}")
    ts = xp.asarray(ts, dtype)
    if ts.ndim > 1 or (ts.ndim == 1 and ts.shape[0] != xs.shape[0]):
        raise ValueError(f"plant {system.name!r}: ts must be a scalar or have shape (P,) = "
                         f"({xs.shape[0]},), got {tuple(ts.shape)}")
    if xp is np:  # concrete points only (under a trace there is nothing to look at)
        for name, a, what in (("xs", xs, "states"), ("ts", ts, "times")):
            rows = np.flatnonzero(~np.isfinite(a.reshape(a.shape[:1] + (-1,))).all(axis=-1))
            if rows.size:
                raise ValueError(f"plant {system.name!r}: {name} holds non-finite {what} (at {rows[:5].tolist()})")
    return xs, xp.broadcast_to(ts, (xs.shape[0],))


@partial(jax.jit, static_argnames="system")
def _modes(params, xs, *, system):
    """The region index of each state (P, n_x), in one program."""
    return jax.vmap(lambda x: system.mode(params, x))(xs)


def _check_fns(system: HybridSystem, params: PlantParams, value_fn, policy=None) -> None:
    """A ValueError naming the shape unless ``value_fn(x, t)`` is a scalar and
    ``policy(obs)`` gives n_u actions (they fail inside jax.grad or a reshape otherwise)."""
    x, t = jax.ShapeDtypeStruct(np.shape(params.x0), _dtype(params)), jax.ShapeDtypeStruct((), _dtype(params))
    v = jax.eval_shape(value_fn, x, t)
    if np.shape(v) != ():
        raise ValueError(f"plant {system.name!r}: value_fn(x, t) must return a scalar, got shape {np.shape(v)}")
    if policy is not None:
        u = jax.eval_shape(lambda x, t: policy(_obs(x, t)), x, t)
        if int(np.prod(np.shape(u))) != system.n_u:
            raise ValueError(f"plant {system.name!r}: policy(obs) must return ({system.n_u},) actions, got shape "
                             f"{np.shape(u)}")


def _check_method(method):
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")


def _obs(x, t):
    return jnp.concatenate([x, jnp.reshape(t, (1,)).astype(x.dtype)])


_STATIC = ("value_fn", "system", "policy", "method", "n_search")


@partial(jax.jit, static_argnames=_STATIC)
def _hjb_batch(params, xs, ts, *, value_fn, system, policy, method, n_search):
    """All points at once; compiled once per value function, plant, policy and method
    (jit's static arguments: functions count by identity), so checking the same value
    function again, on other points or params, does not compile again."""
    one = partial(_hjb_one, value_fn, system, policy, method, n_search)
    return jax.vmap(one, in_axes=(None, 0, 0))(params, xs, ts)


@partial(jax.jit, static_argnames=_STATIC)
def _bellman_batch(params, xs, ts, *, value_fn, system, policy, method, n_search):
    one = partial(_bellman_one, value_fn, system, policy, method, n_search)
    return jax.vmap(one, in_axes=(None, 0, 0))(params, xs, ts)


# ---- minimum over the control box ------------------------------------------------------------

def _golden(g, a, b, iters=40):
    """Golden-section minimum of a scalar g on [a, b] (n_u = 1)."""
    r = (np.sqrt(5.0) - 1.0) / 2.0

    def body(_, ab):
        a, b = ab
        c, d = b - r * (b - a), a + r * (b - a)
        left = g(c) < g(d)
        return jnp.where(left, a, c), jnp.where(left, d, b)

    a, b = jax.lax.fori_loop(0, iters, body, (a, b))
    return 0.5 * (a + b)


def minimize_box(g: Callable[[Array], Array], u_low: Array, u_high: Array, *,
                 method: str = "auto", n_search: int = 401) -> tuple[Array, Array]:
    """``(u*, g(u*))`` for a scalar function g of u over the box [u_low, u_high].

    "quadratic": minimise the quadratic model of g at the box centre over the box (exact
    when g is quadratic in u: closed form for n_u = 1, projected gradient otherwise);
    "search": a grid of ``n_search`` points (per axis n_search^(1/n_u)), refined by
    golden sections when n_u = 1; "auto": the better of the two (the closed form on a
    tie within rounding).
    """
    _check_method(method)
    if not (isinstance(n_search, (int, np.integer)) and n_search >= 2):
        raise ValueError(f"n_search must be an int >= 2, got {n_search!r}")
    try:  # concrete bounds only (minimize_box also runs under a trace)
        reversed_ = bool(np.any(np.asarray(u_low) >= np.asarray(u_high)))
    except jax.errors.TracerArrayConversionError:
        reversed_ = False
    if reversed_:
        raise ValueError(f"minimize_box: need u_low < u_high, got {np.asarray(u_low).tolist()} and "
                         f"{np.asarray(u_high).tolist()}")
    n_u = u_low.shape[0]
    mid = (u_low + u_high) / 2
    cands = []
    if method in ("auto", "quadratic"):
        g0, gr = jax.value_and_grad(g)(mid)
        hess = jax.hessian(g)(mid)
        model = lambda u: g0 + gr @ (u - mid) + 0.5 * (u - mid) @ hess @ (u - mid)
        if n_u == 1:
            h = hess[0, 0]
            crit = jnp.clip(mid - gr / jnp.where(h > 0, h, 1.0), u_low, u_high)
            ends = [crit, u_low, u_high]
            vals = jnp.stack([jnp.where((h > 0) | (k > 0), model(e), jnp.inf) for k, e in enumerate(ends)])
            u_q = jnp.stack(ends)[jnp.argmin(vals)]
        else:
            lmax = jnp.maximum(jnp.max(jnp.abs(jnp.linalg.eigvalsh(hess))), 1e-12)
            u_q = jax.lax.fori_loop(0, 300, lambda _, u: jnp.clip(u - (gr + hess @ (u - mid)) / lmax,
                                                                  u_low, u_high), mid)
        cands.append(u_q)
    if method in ("auto", "search"):
        per = n_search if n_u == 1 else max(5, int(round(n_search ** (1.0 / n_u))))
        axes = [jnp.linspace(u_low[i], u_high[i], per) for i in range(n_u)]
        grid = jnp.stack([m.ravel() for m in jnp.meshgrid(*axes, indexing="ij")], -1)
        vals = jax.vmap(g)(grid)
        j = jnp.argmin(vals)
        u_s = grid[j]
        if n_u == 1:
            step = (u_high - u_low) / (per - 1)
            g1 = lambda s: g(jnp.reshape(s, (1,)))
            s = _golden(g1, jnp.maximum(u_s[0] - step[0], u_low[0]), jnp.minimum(u_s[0] + step[0], u_high[0]))
            u_s = jnp.where(g1(s) < vals[j], jnp.reshape(s, (1,)), u_s)
        cands.append(u_s)
    us = jnp.stack(cands)
    vals = jax.vmap(g)(us)
    if len(cands) == 1:
        return us[0], vals[0]
    # the search only wins by more than rounding (ties keep the closed form's u)
    tol = 100 * jnp.finfo(vals.dtype).eps * (1.0 + jnp.abs(vals[0]))
    k = jnp.where(vals[1] < vals[0] - tol, 1, 0)
    return us[k], vals[k]


# ---- residuals --------------------------------------------------------------------------------

class HJBTerms(NamedTuple):
    """Per point: the residual, the minimising (or policy) control, the region, V, dV/dt
    and grad_x V."""
    residual: Array  # (P,)
    u: Array         # (P, n_u)
    mode: Array      # (P,)
    value: Array     # (P,)
    dv_dt: Array     # (P,)
    grad_x: Array    # (P, n_x)


def hjb_terms(value_fn: ValueFn, system: HybridSystem, params: PlantParams, xs, ts, *,
              policy: Policy | None = None, method: str = "auto", n_search: int = 401) -> HJBTerms:
    """The HJB residual (eq. 5-6, cost convention) with its parts, per point (x_i, t_i).
    ``policy(obs) -> u`` with obs = (x, t) gives the policy residual instead of the min."""
    _check_method(method)
    _check_fns(system, params, value_fn, policy)
    xs, ts = _points(system, params, xs, ts)
    return _hjb_batch(params, xs, ts, value_fn=value_fn, system=system, policy=policy,
                      method=method, n_search=n_search)


def _hjb_one(value_fn, system, policy, method, n_search, params, x, t) -> HJBTerms:
    v, (gx, gt) = jax.value_and_grad(value_fn, argnums=(0, 1))(x, t)
    q = system.mode(params, x)
    ham = lambda u: system.stage_cost(params, x, u, q) + gx @ system.f(params, x, u, q)
    if policy is None:
        u, h = minimize_box(ham, params.u_low, params.u_high, method=method, n_search=n_search)
    else:
        u = system.clip(params, jnp.reshape(policy(_obs(x, t)), (system.n_u,)))
        h = ham(u)
    return HJBTerms(gt + h, u, q, v, gt, gx)


def residual(value_fn: ValueFn, system: HybridSystem, params: PlantParams, xs, ts, *,
             policy: Policy | None = None, method: str = "auto", n_search: int = 401) -> Array:
    """HJB residual ``R(x, t) = dV/dt + min_u [L_q + grad_x V . f_q]`` per point, shape (P,).

    xs: (P, n_x) states; ts: (P,) times or one time. With ``policy`` the minimum is
    replaced by u = clip(policy(obs)). Zero for the optimal V where it is differentiable;
    its size elsewhere says how far ``value_fn`` is from solving eq. 5.
    """
    return hjb_terms(value_fn, system, params, xs, ts, policy=policy, method=method,
                     n_search=n_search).residual


def bellman_residual(value_fn: ValueFn, system: HybridSystem, params: PlantParams, xs, ts, *,
                     policy: Policy | None = None, method: str = "auto",
                     n_search: int = 401) -> Array:
    """One-step residual of the discrete problem per point, shape (P,):
    ``V(x, t) - min_u [L_q(x, u) dt + V(x + f_q(x, u) dt, t + dt)]`` (u over the box, or
    u = clip(policy(obs))), with psi in place of V(., t_f) at the last step (a critic is
    never trained at t_f: the last step does not bootstrap), and ``V(x, t_f) - psi(x)``
    where t >= t_f - dt/2."""
    _check_method(method)
    _check_fns(system, params, value_fn, policy)
    xs, ts = _points(system, params, xs, ts)
    return _bellman_batch(params, xs, ts, value_fn=value_fn, system=system, policy=policy,
                          method=method, n_search=n_search)


def _bellman_one(value_fn, system, policy, method, n_search, params, x, t):
    dt = system.dt

    last = t + dt >= system.t_f - 0.5 * dt

    def step(u):
        x_next, _, cost = system.euler(params, x, u)
        return cost + jnp.where(last, system.terminal(params, x_next), value_fn(x_next, t + dt))

    if policy is None:
        _, best = minimize_box(step, params.u_low, params.u_high, method=method, n_search=n_search)
    else:
        best = step(system.clip(params, jnp.reshape(policy(_obs(x, t)), (system.n_u,))))
    end = t >= system.t_f - 0.5 * dt
    return value_fn(x, t) - jnp.where(end, system.terminal(params, x), best)


# ---- interfaces (Theorem III.1) ----------------------------------------------------------------

class Jump(NamedTuple):
    """Across an interface at x along a unit direction d, from x - eps d to x + eps d."""
    jump: Array        # (P,) V+ - V-, each side extrapolated to x with its slope (~0 if continuous)
    slope_jump: Array  # (P,) dV/dd on the + side minus on the - side (a kink; may be != 0)
    raw: Array         # (P,) V(x + eps d) - V(x - eps d)
    mode_minus: Array  # (P,) region at x - eps d
    mode_plus: Array   # (P,) region at x + eps d

    @property
    def crosses(self) -> Array:
        """Whether the two probe points lie in different regions."""
        return self.mode_minus != self.mode_plus


def interface_jump(value_fn: ValueFn, system: HybridSystem, params: PlantParams, xs, ts, *,
                   direction=None, eps: float = 1e-2) -> Jump:
    """Jump of V across the interface through each x_i (e.g. from ``interface_points``)
    along ``direction`` (n_x,) or (P, n_x) (default the first axis), at time t_i.

    ``V+ = V(x + eps d) - eps dV/dd(x + eps d)`` and ``V- = V(x - eps d) + eps dV/dd(x - eps d)``
    (directional derivatives by ``jax.jvp``): O(eps^2) for a continuous V even with a
    kink at x, the size of the step for a discontinuous one. Choose eps larger than the
    resolution of a tabulated V (a few grid cells) and small against its curvature.
    """
    xs, ts = _points(system, params, xs, ts)
    if not (float(eps) > 0):
        raise ValueError(f"interface_jump: eps must be > 0, got {eps!r}")
    if direction is None:  # the first axis, a unit vector already (numpy: no eager operation)
        d = np.broadcast_to(np.eye(system.n_x, dtype=xs.dtype)[0], xs.shape)
    else:  # normalised by JAX, as it always was (numpy's norm can round otherwise)
        d = jnp.asarray(direction, xs.dtype)
        if d.shape not in ((system.n_x,), xs.shape):
            raise ValueError(f"plant {system.name!r}: direction must have shape (n_x,) = ({system.n_x},) or "
                             f"(P, n_x) = {tuple(xs.shape)}, got {tuple(d.shape)}")
        d = jnp.broadcast_to(d, xs.shape)
        norm = jnp.linalg.norm(d, axis=1, keepdims=True)
        if not _traced(norm) and not bool(jnp.all(jnp.isfinite(norm) & (norm > 0))):
            raise ValueError(f"plant {system.name!r}: direction must be finite and nonzero")
        d = d / norm

    return _jump_batch(params, xs, ts, d, np.asarray(eps, xs.dtype), value_fn=value_fn, system=system)


@partial(jax.jit, static_argnames=("value_fn", "system"))
def _jump_batch(params, xs, ts, d, eps, *, value_fn, system):
    def one(x, t, d):
        side = lambda y: jax.jvp(lambda z: value_fn(z, t), (y,), (d,))
        vp, sp = side(x + eps * d)
        vm, sm = side(x - eps * d)
        return Jump((vp - eps * sp) - (vm + eps * sm), sp - sm, vp - vm,
                    system.mode(params, x - eps * d), system.mode(params, x + eps * d))

    return jax.vmap(one)(xs, ts, d)


def interface_points(system: HybridSystem, params: PlantParams, a, b, n_bisect: int = 60) -> Array:
    """Where the segment from a_i to b_i (each (P, n_x)) crosses an interface, by
    bisection on the region index; a_i and b_i must lie in different regions."""
    a, _ = _points(system, params, a, 0.0)
    b, _ = _points(system, params, b, 0.0)
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same shape, got {a.shape} and {b.shape}")
    qa, qb = np.asarray(_modes(params, a, system=system)), np.asarray(_modes(params, b, system=system))
    if np.any(qa == qb):
        raise ValueError(f"plant {system.name!r}: {int(np.sum(qa == qb))} segment(s) have both "
                         f"ends in the same region; no interface to find")

    return _bisect(params, a, b, qa, system=system, n_bisect=n_bisect)


@partial(jax.jit, static_argnames=("system", "n_bisect"))
def _bisect(params, a, b, qa, *, system, n_bisect):
    def one(x0, x1, q0):
        def body(_, lh):
            lo, hi = lh
            mid = 0.5 * (lo + hi)
            same = system.mode(params, x0 + mid * (x1 - x0)) == q0
            return jnp.where(same, mid, lo), jnp.where(same, hi, mid)

        lo, hi = jax.lax.fori_loop(0, n_bisect, body, (jnp.zeros((), a.dtype), jnp.ones((), a.dtype)))
        return x0 + 0.5 * (lo + hi) * (x1 - x0)

    return jax.vmap(one)(a, b, qa)


# ---- value functions ----------------------------------------------------------------------------

def value_from_critic(q_fn: Callable[[Array, Array], Array], policy_fn: Policy) -> ValueFn:
    """``V(x, t) = -Q(obs, mu(obs))`` with obs = (x, t), t in seconds, u in plant units.

    The rewards are -L dt (and -psi at the last step), so Q is the return-to-go in
    cost units and its negative is the cost-to-go V of the HJB equation.
    """
    def value_fn(x, t):
        obs = _obs(jnp.asarray(x), jnp.asarray(t))
        return -jnp.reshape(q_fn(obs, jnp.reshape(policy_fn(obs), (-1,))), ())
    return value_fn


def value_from_grid(grid) -> ValueFn:
    """V(x, t) from an ``optimal.ValueGrid``: multilinear in x, linear in t between steps.

    One compiled program per shape and dtype of (x, t), with the grid among its arguments
    (op by op, the interpolation compiled about 50 small programs in every fresh process).
    JAX arrays and Python numbers are passed as they are; other inputs (lists, numpy
    arrays) go through numpy, since ``jnp.asarray`` compiles a small program for each."""
    arg = lambda a: a if isinstance(a, (jax.Array, int, float)) else _xp(a).asarray(a)
    return lambda x, t: _grid_value(grid, arg(x), arg(t))


@jax.jit
def _grid_value(grid, x, t):
    from .optimal.dp import value
    return value(grid, x, t)


def value_from_dp(system: HybridSystem, params: PlantParams, lo, hi, *, n_grid=None,
                  n_controls: int | None = None) -> ValueFn:
    """The discrete value of grid dynamic programming (paper eq. 5, Euler step
    ``system.dt``) on the box [lo, hi], interpolated (``value_from_grid``). Default grid:
    2001 points for 1-D plants, 101 per axis for 2-D; controls: 401 in all (per axis
    401^(1/n_u)). The box should hold every state of interest with room (leaving it is
    penalised)."""
    from .optimal.dp import solve_grid
    lo = jnp.asarray(np.atleast_1d(lo), params.x0.dtype)
    hi = jnp.asarray(np.atleast_1d(hi), params.x0.dtype)
    if lo.shape != (system.n_x,) or hi.shape != (system.n_x,) or not bool(jnp.all(lo < hi)):
        raise ValueError(f"plant {system.name!r}: need lo < hi of shape ({system.n_x},), "
                         f"got {lo.tolist()} and {hi.tolist()}")
    if n_grid is None:
        n_grid = {1: (2001,), 2: (101, 101)}.get(system.n_x)
        if n_grid is None:
            raise ValueError(f"plant {system.name!r}: give n_grid for n_x = {system.n_x}")
    if n_controls is None:
        n_controls = max(3, int(round(401 ** (1 / system.n_u))))
    grid = jax.jit(solve_grid, static_argnums=(0, 4, 5))(system, params, lo, hi, tuple(n_grid), n_controls)
    return value_from_grid(grid)


# ---- statistics ---------------------------------------------------------------------------------

def region_stats(residuals, modes, system: HybridSystem) -> dict[str, dict[str, float]]:
    """Per region (by name) and "all": count, mean |R|, rms and max |R| (NaNs skipped)."""
    r = np.asarray(residuals, float)
    m = np.asarray(modes)
    if r.shape != m.shape:
        raise ValueError(f"residuals {r.shape} and modes {m.shape} must have the same shape")
    out = {}
    for name, mask in [(n, m == i) for i, n in enumerate(system.region_names)] + [("all", np.ones_like(m, bool))]:
        v = r[mask & np.isfinite(r)]
        out[name] = {"count": int(v.size),
                     "mean_abs": float(np.mean(np.abs(v))) if v.size else float("nan"),
                     "rms": float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan"),
                     "max_abs": float(np.max(np.abs(v))) if v.size else float("nan")}
    return out


def along_trajectory(value_fn: ValueFn, system: HybridSystem, params: PlantParams, states, *,
                     kind: str = "hjb", policy: Policy | None = None,
                     **kwargs) -> tuple[Array, Array]:
    """Residuals at (x_k, t_k = k dt), k < N, of a trajectory's states (N+1, n_x) (the
    optimal one from ``optimal.solve``, a learned one from ``systems.rollout_policy``).
    kind: "hjb" (``residual``) or "bellman" (``bellman_residual``). Returns (R, modes)."""
    xp = _xp(states)
    states = xp.asarray(states, _dtype(params))
    if states.ndim != 2 or states.shape[1] != system.n_x or states.shape[0] < 2:
        raise ValueError(f"plant {system.name!r}: states must have shape (N+1, {system.n_x}), "
                         f"got {tuple(states.shape)}")
    xs = states[:-1]
    step = jnp.result_type(xs.dtype, system.dt)  # the dtype ``jnp.arange(...) * dt`` has
    ts = xp.arange(xs.shape[0]).astype(step) * xp.asarray(system.dt, step)
    fn = {"hjb": residual, "bellman": bellman_residual}.get(kind)
    if fn is None:
        raise ValueError(f"kind must be 'hjb' or 'bellman', got {kind!r}")
    r = fn(value_fn, system, params, xs, ts, policy=policy, **kwargs)
    return r, _modes(params, xs, system=system)


@jax.jit
def _grid(axes, ts):
    """Every (point, time) pair of ``on_grid``, flat: the points of the axes' product
    grid, repeated per time, in one program (as eager operations, about 20 small ones)."""
    pts = jnp.stack([m.ravel() for m in jnp.meshgrid(*axes, indexing="ij")], axis=-1)
    xs = jnp.broadcast_to(pts, (ts.shape[0],) + pts.shape).reshape(-1, pts.shape[1])
    return xs, jnp.repeat(ts, pts.shape[0])


@partial(jax.jit, static_argnames="value_fn")
def _values(xs, ts, *, value_fn):
    return jax.vmap(value_fn)(xs, ts)


@partial(jax.jit, static_argnames="shape")
def _on_grid_shapes(xs, r, v, modes, *, shape):
    """``on_grid``'s flat results as (n_t, n_points, ...) arrays, in one program."""
    return xs.reshape(shape + xs.shape[1:]), r.reshape(shape), v.reshape(shape), modes.reshape(shape)


class GridResiduals(NamedTuple):
    xs: Array        # (n_t, n_points, n_x)
    ts: Array        # (n_t,)
    residual: Array  # (n_t, n_points)
    value: Array     # (n_t, n_points)
    mode: Array      # (n_t, n_points)


def on_grid(value_fn: ValueFn, system: HybridSystem, params: PlantParams, lo, hi, *,
            n_points=101, n_t: int = 51, t_max: float | None = None, kind: str = "hjb",
            policy: Policy | None = None, **kwargs) -> GridResiduals:
    """Residuals on a regular grid of states (``n_points`` per axis over [lo, hi]) times
    ``n_t`` times in [0, t_max] (default t_f - dt, the last step that has one)."""
    dtype = _dtype(params)
    lo, hi = np.asarray(np.atleast_1d(lo), dtype), np.asarray(np.atleast_1d(hi), dtype)
    if lo.shape != (system.n_x,) or hi.shape != (system.n_x,):
        raise ValueError(f"plant {system.name!r}: lo and hi must have shape ({system.n_x},)")
    if not np.all(np.isfinite(lo) & np.isfinite(hi) & (lo < hi)):
        raise ValueError(f"plant {system.name!r}: need finite lo < hi, got lo={lo.tolist()}, hi={hi.tolist()}")
    counts = (n_points,) * system.n_x if np.isscalar(n_points) else tuple(n_points)
    if len(counts) != system.n_x or not all(isinstance(c, (int, np.integer)) and c >= 2 for c in counts) \
            or not (isinstance(n_t, (int, np.integer)) and n_t >= 1):
        raise ValueError(f"on_grid: n_points must be an int >= 2 (or one per axis) and n_t an int >= 1, "
                         f"got n_points={n_points!r}, n_t={n_t!r}")
    t_max = system.t_f - system.dt if t_max is None else t_max
    # the axes and times as ``optimal.dp.grid_points`` makes them (one program per length):
    # in one fused program with the rest, a 2-D plant's points moved by a rounding
    axes = tuple(jnp.linspace(lo[i], hi[i], n) for i, n in enumerate(counts))
    ts = jnp.linspace(0.0, t_max, n_t).astype(axes[0].dtype)
    xs, tt = _grid(axes, ts)
    if kind == "hjb":
        terms = hjb_terms(value_fn, system, params, xs, tt, policy=policy, **kwargs)
        r, v = terms.residual, terms.value
    elif kind == "bellman":
        r = bellman_residual(value_fn, system, params, xs, tt, policy=policy, **kwargs)
        v = _values(xs, tt, value_fn=value_fn)
    else:
        raise ValueError(f"kind must be 'hjb' or 'bellman', got {kind!r}")
    modes = _modes(params, xs, system=system)
    xs, r, v, modes = _on_grid_shapes(xs, r, v, modes, shape=(n_t, math.prod(counts)))
    return GridResiduals(xs, ts, r, v, modes)
