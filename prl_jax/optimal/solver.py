"""``solve``: the optimal open-loop control of the discrete problem (SPEC §1).

The cost jumps where a state crosses an interface, so plain gradient descent stops at
the wrong switching structure. ``solve`` therefore searches over schedules (the region
of every step) and optimises smoothly within one:

1. starts: multi-start L-BFGS on the true cost (constants over the box and random
   smooth controls, vmapped) and, for n_x <= 2, the greedy rollout of grid dynamic
   programming (which sees every region at once);
2. each start is polished with its schedule held fixed (``schedule.polish``: the
   interfaces are constraints with a margin, so the controls keep their modes when
   replayed in float32);
3. schedule search: move each switching step of the best by 1, 2, 4 steps either way
   and polish again, while that improves;
4. the winner is replayed with ``systems.rollout`` in the caller's precision; the
   reported cost *is* that replay (the margin grows if a mode would flip).

Everything up to the replay runs in float64. Deterministic for a given ``seed``.
"""

from __future__ import annotations

import math
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..systems import rollout, switch_times, validate_params
from ..systems.core import HybridSystem, PlantParams
from . import dp as dp_mod
from .schedule import forced_rollout, polish, probe_planes
from .solution import Solution

_AGREE_RTOL = 1e-4


def _cast(params: PlantParams, dtype) -> PlantParams:
    return jax.tree.map(lambda a: jnp.asarray(a, dtype), params)


# ---- 1. starts -------------------------------------------------------------------------

def _initial_controls(system, params, n_random: int, seed: int) -> np.ndarray:
    """Constant controls over the box (u = 0 included when inside) and random smooth ones."""
    lo, hi = np.asarray(params.u_low), np.asarray(params.u_high)
    n, m = system.n_steps, system.n_u
    levels = [lo + (hi - lo) * a for a in np.linspace(0.05, 0.95, 7)]
    if np.all((lo < 0) & (hi > 0)):
        levels.append(np.zeros(m))
    starts = [np.broadcast_to(c, (n, m)) for c in levels]
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] / n
    for _ in range(n_random):
        a = rng.normal(size=(4, m)) / np.arange(1, 5)[:, None]
        ph = rng.uniform(0, 2 * np.pi, size=(4, m))
        wave = sum(a[j] * np.cos(np.pi * (j + 1) * t + ph[j]) for j in range(4))
        starts.append((lo + hi) / 2 + (hi - lo) / 2 * 0.6 * np.tanh(wave))
    return np.stack(starts).astype(np.float64)


@partial(jax.jit, static_argnums=(0, 3))
def _descend(system, params, u, n_iter):
    """L-BFGS on the true (jumping) cost from one start, u = mid + half tanh(z) to stay in
    the box. Returns (controls, cost)."""
    mid, half = (params.u_high + params.u_low) / 2, (params.u_high - params.u_low) / 2
    fun = lambda z: rollout(system, params, mid + half * jnp.tanh(z)).cost
    opt = optax.lbfgs()
    vg = optax.value_and_grad_from_state(fun)
    z = jnp.arctanh(jnp.clip((u - mid) / half, -0.995, 0.995))

    def step(_, carry):
        z, st = carry
        val, g = vg(z, state=st)
        upd, st = opt.update(g, st, z, value=val, grad=g, value_fn=fun)
        return optax.apply_updates(z, upd), st

    z, _ = jax.lax.fori_loop(0, n_iter, step, (z, opt.init(z)))
    return mid + half * jnp.tanh(z), fun(z)


def _dp_grids(system, budget: float) -> list[tuple[tuple[int, ...], int]]:
    """Two grid resolutions (diverse starts) whose points x controls x steps ~ budget."""
    out = []
    for b in (budget, budget / 4):
        per = b / system.n_steps
        if system.n_x == 1:
            c = max(21, int(math.sqrt(per / 5)))
            out.append(((5 * c + 1,), c | 1))
        else:
            g = max(11, int(round(per ** (1 / (system.n_x + 1)))))
            out.append(((g,) * system.n_x, g | 1))
    return out


def _dp_starts(system, params, trajectories, budget) -> np.ndarray:
    """Greedy rollouts of grid DP over a box around the good start trajectories."""
    xs = np.concatenate([np.asarray(t).reshape(-1, system.n_x) for t in trajectories])
    x0 = np.asarray(params.x0)
    lo, hi = np.minimum(xs.min(0), x0), np.maximum(xs.max(0), x0)
    pad = 0.3 * (hi - lo) + 0.05 * (1 + np.abs(x0))
    lo, hi = lo - pad, hi + pad
    starts = []
    for n_grid, n_c in _dp_grids(system, budget):
        grid = jax.jit(dp_mod.solve_grid, static_argnums=(0, 4, 5))(
            system, params, jnp.asarray(lo), jnp.asarray(hi), n_grid, n_c)
        starts.append(np.asarray(jax.jit(dp_mod.greedy_rollout, static_argnums=(0, 3))(
            system, params, grid, 2001)))
    return np.stack(starts)


# ---- 2./3. polish with the schedule fixed -----------------------------------------------

@partial(jax.jit, static_argnums=(0, 4))
def _refine(system, params, u, sched, n_rounds, margin):
    """One candidate: probe the interfaces, polish, replay for real; ``n_rounds`` times
    (a later round re-probes, or takes the replay's schedule if a mode moved). Returns
    the best round: (controls, true cost, modes, ok) -- ok: the replay kept the
    schedule and every constraint holds."""
    mode0 = system.mode(params, params.x0)
    scale = 0.1 * (1.0 + jnp.abs(params.x0))
    sched = sched.at[0].set(mode0)

    def rnd(carry, _):
        u, sched, best = carry
        states, _ = forced_rollout(system, params, u, sched)
        radius = 0.5 * (jnp.max(states, 0) - jnp.min(states, 0)) + scale
        planes = probe_planes(system, params, states, sched, radius, margin)
        res = polish(system, params, u, sched, planes)
        u1 = system.clip(params, res.controls)
        tr = rollout(system, params, u1)
        ok = jnp.all(tr.modes == sched) & (res.violation <= 0.1 * margin)
        b_u, b_c, b_m, b_ok = best
        take = (ok & (~b_ok | (tr.cost < b_c))) | (~b_ok & ~ok & (tr.cost < b_c))
        pick = lambda new, old: jnp.where(take, new, old)
        best = (pick(u1, b_u), pick(tr.cost, b_c), pick(tr.modes, b_m), take | b_ok)
        return (u1, tr.modes, best), None

    tr0 = rollout(system, params, system.clip(params, u))
    best = (u, jnp.asarray(jnp.inf, u.dtype), tr0.modes, jnp.asarray(False))
    (_, _, best), _ = jax.lax.scan(rnd, (u, sched, best), None, length=n_rounds)
    return best


def _run_refine(system, params, controls, schedules, margin, n_rounds=2):
    """Refine candidates one by one (one compiled program; a vmap over the L-BFGS line
    searches is ~4x slower than a loop on CPU)."""
    margin = jnp.asarray(margin, params.x0.dtype)
    outs = [_refine(system, params, jnp.asarray(u), jnp.asarray(s), n_rounds, margin)
            for u, s in zip(controls, schedules)]
    u, c, m, ok = (np.stack([np.asarray(o[j]) for o in outs]) for j in range(4))
    c = np.where(np.isfinite(c), c, np.inf)
    return u, c, m, ok


def _distinct(controls, schedules, costs, origins):
    """One start per schedule (the cheapest), so equal pieces are not polished twice."""
    keep, count = {}, {}
    for i in np.argsort(costs, kind="stable"):
        key = schedules[i].tobytes()
        keep.setdefault(key, i)
        count[key] = count.get(key, 0) + 1
    idx = sorted(keep.values())
    mult = np.array([count[schedules[i].tobytes()] for i in idx])
    return controls[idx], schedules[idx], [origins[i] for i in idx], mult


def _neighbours(sched: np.ndarray, shifts=(1, 2, 3), short: int = 3) -> np.ndarray:
    """Schedules one move away: a switching step moved earlier or later by each shift;
    a run of at most ``short`` steps merged into the run before or after it; or a
    chattering cluster (switches at most ``short`` apart, A..B alternating) replaced by
    a single switch from A to B at each step of the cluster."""
    n = len(sched)
    out, seen = [], {sched.tobytes()}

    def add(s):
        if s.tobytes() not in seen:
            seen.add(s.tobytes())
            out.append(s)

    starts = np.concatenate([[0], np.nonzero(sched[1:] != sched[:-1])[0] + 1, [n]])
    for k in starts[1:-1]:
        for j in shifts:
            later = sched.copy()
            later[k:min(n, k + j)] = sched[k - 1]
            earlier = sched.copy()
            earlier[max(1, k - j):k] = sched[k]
            add(later)
            add(earlier)
    for a, b in zip(starts[1:-1], starts[2:]):   # runs [a, b) after the first
        if b - a <= short:
            for fill in (sched[a - 1], sched[b] if b < n else sched[a - 1]):
                s = sched.copy()
                s[a:b] = fill
                add(s)
    switches = starts[1:-1]
    groups = np.split(switches, np.nonzero(np.diff(switches) > short)[0] + 1) if len(switches) else []
    for g in groups:
        if len(g) >= 2 and sched[g[0] - 1] != sched[g[-1]]:
            for j in range(g[0], g[-1] + 1):
                s = sched.copy()
                s[g[0]:j] = sched[g[0] - 1]
                s[j:g[-1]] = sched[g[-1]]
                add(s)
    return np.array(out, sched.dtype).reshape(-1, n)


def _best(cost, ok):
    score = np.where(ok, cost, np.inf)
    return int(np.argmin(score)) if np.any(ok) else int(np.argmin(cost))


# ---- 4. replay in the caller's precision ---------------------------------------------------

def _replay(system, params, controls):
    u = jnp.asarray(np.asarray(controls), params.x0.dtype)
    tr = rollout(system, params, u)
    jitted = jax.jit(lambda c: rollout(system, params, c))(u)
    same = bool(np.array_equal(np.asarray(tr.modes), np.asarray(jitted.modes)))
    return tr, same


def _resample(init, n_steps: int) -> np.ndarray:
    """Controls given on another step count, held piecewise constant in time."""
    init = np.asarray(init, np.float64)
    if init.ndim == 1:
        init = init[:, None]
    idx = np.minimum((np.arange(n_steps) * len(init)) // n_steps, len(init) - 1)
    return init[idx]


def solve(system: HybridSystem, params: PlantParams, *, init=None, dp="auto",
          n_random: int = 8, n_iter: int = 100, max_search: int = 10,
          n_search_starts: int = 2,
          margin: float | None = None, dp_budget: float = 4e7, seed: int = 0,
          verbose: bool = False) -> Solution:
    """Optimal open-loop controls of the discrete problem (Euler, u held per step, bounds).

    init: extra start controls (any number of steps; resampled in time), e.g. the
        solution at a coarser dt. dp: "auto" (grid DP for n_x <= 2), True or False.
    margin: distance kept from every interface, in state units (default
        1e-5 (1 + |x0|_inf)); grown x10 (up to 3 times) if the replay flips a mode.
    max_search: rounds of the schedule search, from each of the ``n_search_starts``
        best polished starts. Returns a ``Solution``.
    """
    if not isinstance(system, HybridSystem):
        raise TypeError(f"system must be a HybridSystem, got {type(system).__name__}")
    validate_params(system, params)
    if dp not in ("auto", True, False):
        raise ValueError(f"dp must be 'auto', True or False, got {dp!r}")
    t0 = time.perf_counter()
    log = print if verbose else (lambda *a, **k: None)
    n = system.n_steps
    if margin is None:
        margin = 1e-5 * (1.0 + float(np.max(np.abs(np.asarray(params.x0)))))
    use_dp = (system.n_x <= 2) if dp == "auto" else bool(dp)

    with jax.enable_x64(True):
        p64 = _cast(params, jnp.float64)
        starts = _initial_controls(system, p64, n_random, seed)
        origin = ["gradient"] * len(starts)
        if init is not None:
            u_init = _resample(init, n)
            if u_init.shape != (n, system.n_u):
                raise ValueError(f"plant {system.name!r}: init has {u_init.shape[1]} control "
                                 f"columns, expected n_u = {system.n_u}")
            starts = np.concatenate([starts, u_init[None]])
            origin.append("init")
        outs = [_descend(system, p64, jnp.asarray(u), n_iter) for u in starts]
        u_g = np.stack([np.asarray(o[0]) for o in outs])
        c_g = np.array([float(o[1]) for o in outs])
        if init is not None:  # keep the given controls themselves as a start too
            u_g[-1] = np.clip(u_init, np.asarray(p64.u_low), np.asarray(p64.u_high))
        log(f"gradient starts: best C = {np.min(c_g):.6g} ({time.perf_counter() - t0:.1f} s)")
        cands, origin_all = [u_g], list(origin)
        if use_dp:
            good = np.isfinite(c_g) & (c_g <= 3 * np.nanmin(c_g))
            trajs = [np.asarray(rollout(system, p64, jnp.asarray(u)).states) for u in u_g[good]]
            u_dp = _dp_starts(system, p64, trajs, dp_budget)
            cands.append(u_dp)
            origin_all += ["dp"] * len(u_dp)
            log(f"dp starts ({time.perf_counter() - t0:.1f} s)")
        cand = np.concatenate(cands)
        replays = [rollout(system, p64, jnp.asarray(u)) for u in cand]
        scheds = np.stack([np.asarray(t.modes) for t in replays])
        costs = np.array([float(t.cost) for t in replays])
        n_cand = len(cand)
        cand, scheds, origin_all, mult = _distinct(cand, scheds, costs, origin_all)

        u_p, c_p, m_p, ok_p = _run_refine(system, p64, cand, scheds, margin)
        per_method = {}
        for o, c, ok in zip(origin_all, c_p, ok_p):
            if ok:
                per_method[o] = min(per_method.get(o, np.inf), float(c))
        i = _best(c_p, ok_p)
        best_u, best_c, best_m, best_ok = u_p[i], c_p[i], m_p[i], ok_p[i]
        method = origin_all[i]
        log(f"polished: C = {best_c:.8g} by {method} ({time.perf_counter() - t0:.1f} s)")

        searched = False
        order = [j for j in np.argsort(np.where(ok_p, c_p, np.inf), kind="stable") if ok_p[j]]
        for j0 in order[:n_search_starts]:
            u_s, c_s, m_s = u_p[j0], c_p[j0], m_p[j0].astype(np.int32)
            for r in range(max_search):
                nb = _neighbours(m_s)
                if len(nb) == 0:
                    break
                u_n, c_n, m_n, ok_n = _run_refine(system, p64, np.repeat(u_s[None], len(nb), 0),
                                                  nb, margin, n_rounds=1)
                j = _best(c_n, ok_n)
                if not (ok_n[j] and c_n[j] < c_s - 1e-12 * (1 + abs(c_s))):
                    break
                u_s, c_s, m_s = u_n[j], c_n[j], m_n[j].astype(np.int32)
                log(f"schedule search from start {j0}, round {r + 1}: C = {c_s:.8g} "
                    f"({len(nb)} neighbours, {time.perf_counter() - t0:.1f} s)")
            if c_s < best_c - 1e-12 * (1 + abs(best_c)):
                best_u, best_c, best_m, best_ok = u_s, c_s, m_s, True
                method, searched = origin_all[j0], True

        # replay in the caller's precision; keep away from interfaces until modes hold
        used = margin
        for attempt in range(4):
            tr64 = rollout(system, p64, jnp.asarray(best_u))
            tr, same = _replay(system, params, best_u)
            modes_ok = same and np.array_equal(np.asarray(tr.modes), np.asarray(tr64.modes))
            if modes_ok or attempt == 3:
                break
            used *= 10.0
            log(f"replay flips a mode; margin -> {used:g}")
            u_r, c_r, m_r, ok_r = _run_refine(system, p64, best_u[None], best_m[None], used)
            best_u, best_m = u_r[0], m_r[0]
        cost64 = float(tr64.cost)

    cost = float(tr.cost)
    n_agree = int(np.sum(mult[ok_p & (c_p <= cost64 + _AGREE_RTOL * (1 + abs(cost64)))]))
    if searched:
        method += "+schedule-search"
    return Solution(
        cost=cost, controls=np.asarray(tr.controls), states=np.asarray(tr.states),
        modes=np.asarray(tr.modes), switch_times=switch_times(tr.modes, system.dt),
        method=method, n_agree=n_agree, n_starts=n_cand, cost64=cost64, margin=used,
        plant=system.name, dt=system.dt, seconds=time.perf_counter() - t0,
        candidates=per_method)
