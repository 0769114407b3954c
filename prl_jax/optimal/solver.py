"""``solve``: the optimal open-loop control of the discrete problem (forward Euler,
the mode decided before each step, u_k held over the step, u in the box).

The cost jumps where a state crosses an interface (the region of a step, and so f and
L of eq. 3-4, changes), so plain gradient descent stops at the wrong switching
structure. ``solve`` searches over *schedules* (the region of every step) and
optimises smoothly within one:

1. starts: multi-start L-BFGS on the true cost (constant controls over the box and
   random smooth ones) and, for n_x <= 2, the greedy rollouts of grid dynamic
   programming, which sees every region at once;
2. each start is polished with its schedule held fixed (``schedule.polish``: the
   interfaces become constraints kept with a margin);
3. schedule search: from the best polished starts, move a switching step by 1-3 (or
   N/50) steps,
   merge a short run, or collapse a chattering cluster into one switch, and polish
   again, while that improves;
4. the winner is replayed with ``systems.rollout`` in the caller's precision and the
   reported cost *is* that replay (the margin grows if a mode would flip).

Everything before the replay runs in float64. Deterministic for a given ``seed``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..compilation_cache import cache_dir, use_compilation_cache
from ..systems import require_ok, rollout, switch_times, validate_params
from ..systems.core import HybridSystem, PlantParams
from . import dp as dp_mod
from . import lbfgs
from .schedule import forced_rollout, polish, probe_planes
from .solution import Solution

logger = logging.getLogger(__name__)  # the solver's stages, at INFO (verbose=True shows them)

_AGREE_RTOL = 1e-4  # starts whose final cost is this close to the optimum "agree"


def _cast(params: PlantParams, dtype) -> PlantParams:
    return jax.tree.map(lambda a: jnp.asarray(a, dtype), params)


@partial(jax.jit, static_argnums=0)
def _replay_batch(system, params, controls):
    tr = jax.vmap(lambda u: rollout(system, params, u))(controls)
    return tr.modes, tr.cost, tr.states


def _replay(system, params, controls):
    """True rollouts of (B, N, n_u) controls as numpy (modes, costs, states); the batch
    is padded to a multiple of 32 so that one compiled program serves every call."""
    controls = np.asarray(controls)
    b = len(controls)
    pad = np.concatenate([controls, np.repeat(controls[:1], -b % 32, 0)])
    return tuple(np.asarray(a)[:b] for a in _replay_batch(system, params, jnp.asarray(pad)))


# ---- 1. starts -------------------------------------------------------------------------

def _initial_controls(system, params, constants: bool, n_random: int, seed: int) -> np.ndarray:
    """Constant controls over the box (u = 0 included when inside) and random smooth ones."""
    lo, hi = np.asarray(params.u_low), np.asarray(params.u_high)
    n, m = system.n_steps, system.n_u
    levels = [lo + (hi - lo) * a for a in np.linspace(0.05, 0.95, 7)] if constants else []
    if constants and np.all((lo < 0) & (hi > 0)):
        levels.append(np.zeros(m))
    starts = [np.broadcast_to(c, (n, m)) for c in levels]
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] / n
    for _ in range(n_random):
        a = rng.normal(size=(4, m)) / np.arange(1, 5)[:, None]
        ph = rng.uniform(0, 2 * np.pi, size=(4, m))
        wave = sum(a[j] * np.cos(np.pi * (j + 1) * t + ph[j]) for j in range(4))
        starts.append((lo + hi) / 2 + (hi - lo) / 2 * 0.6 * np.tanh(wave))
    return np.array(starts, np.float64).reshape(-1, n, m)


@partial(jax.jit, static_argnums=(0, 3))
def _descend(system, params, u, n_iter):
    """Plain gradient descent's answer from one start: L-BFGS on the true (jumping) cost,
    u = mid + half tanh(z) to stay in the box. Returns (controls, cost)."""
    mid, half = (params.u_high + params.u_low) / 2, (params.u_high - params.u_low) / 2
    fun = lambda z: rollout(system, params, mid + half * jnp.tanh(z)).cost
    z = jnp.arctanh(jnp.clip((u - mid) / half, -0.995, 0.995))
    z = lbfgs.minimize(fun, z, n_iter)
    return mid + half * jnp.tanh(z), fun(z)


def _dp_grid(system, budget: float) -> tuple[tuple[int, ...], int]:
    """Grid size and control points per control axis with points x controls x steps
    ~ budget (the controls are a product grid when n_u > 1)."""
    per = budget / system.n_steps
    if system.n_x == 1:
        c = max(21, int(math.sqrt(per / 5)))
        grid = (5 * c + 1,)
    else:
        c = max(11, int(round(per ** (1 / (system.n_x + 1)))))
        grid = (c,) * system.n_x
    return grid, max(3, int(round(c ** (1 / system.n_u)))) | 1


_solve_grid = jax.jit(dp_mod.solve_grid, static_argnums=(0, 4, 5))
_greedy = jax.jit(dp_mod.greedy_rollout, static_argnums=(0, 3))


def _dp_starts(system, params, states: np.ndarray, budget) -> np.ndarray:
    """Greedy rollouts of grid DP over a box around the given trajectories (+30 %); for
    n_x >= 2 a second box, larger by 1/3 cell and shifted, gives a second start whose
    grid errors differ (same shapes: no second compile)."""
    xs = states.reshape(-1, system.n_x)
    x0 = np.asarray(params.x0)
    lo, hi = np.minimum(xs.min(0), x0), np.maximum(xs.max(0), x0)
    pad = 0.3 * (hi - lo) + 0.05 * (1 + np.abs(x0))
    lo, hi = lo - pad, hi + pad
    n_grid, n_c = _dp_grid(system, budget)
    boxes = [(lo, hi)]
    if system.n_x >= 2:
        cell = (hi - lo) / (np.asarray(n_grid) - 1)
        boxes.append((lo - cell / 3, hi + cell / 2))
    return np.stack([np.asarray(_greedy(system, params, _solve_grid(
        system, params, jnp.asarray(a), jnp.asarray(b), n_grid, n_c), 2001)) for a, b in boxes])


# ---- 2./3. polish with the schedule fixed -----------------------------------------------

@partial(jax.jit, static_argnums=0)
def _refine_round(system, params, u, sched, margin):
    """Probe the interfaces around the forced trajectory, polish, replay for real.
    Returns (controls, true cost, true modes, ok); ok: the replay kept the schedule and
    every constraint holds with the margin."""
    sched = sched.at[0].set(system.mode(params, params.x0))
    states, _ = forced_rollout(system, params, u, sched)
    radius = 0.5 * (jnp.max(states, 0) - jnp.min(states, 0)) + 0.1 * (1.0 + jnp.abs(params.x0))
    planes = probe_planes(system, params, states, sched, radius, margin)
    res = polish(system, params, u, sched, planes)
    u1 = system.clip(params, res.controls)
    tr = rollout(system, params, u1)
    ok = jnp.all(tr.modes == sched) & (res.violation <= 0.1 * margin)
    return u1, tr.cost, tr.modes, ok


def _refine(system, params, controls, schedules, margin, n_rounds=2):
    """Refine candidates one by one: up to ``n_rounds`` rounds each, until one is
    verified (a later round polishes the replay's schedule where a mode moved); the
    best round is kept, a verified one first. One compiled program; on CPU a vmap over the L-BFGS line
    searches is ~4x slower than this loop."""
    margin = jnp.asarray(margin, params.x0.dtype)
    out_u, out_c, out_m, out_ok = [], [], [], []
    for u, s in zip(controls, schedules):
        best = None
        u, s = jnp.asarray(u), jnp.asarray(s)
        for _ in range(n_rounds):
            u, c, s, ok = _refine_round(system, params, u, s, margin)
            c, ok = float(c), bool(ok)
            c = c if math.isfinite(c) else math.inf
            if best is None or (ok, -c) > (best[3], -best[1]):
                best = (np.asarray(u), c, np.asarray(s), ok)
            if ok:
                break
        for lst, v in zip((out_u, out_c, out_m, out_ok), best):
            lst.append(v)
    return np.stack(out_u), np.array(out_c), np.stack(out_m).astype(np.int32), np.array(out_ok)


def _distinct(controls, schedules, costs, origins):
    """One start per schedule (the cheapest), so equal pieces are not polished twice;
    also how many starts each one stands for."""
    keep, count = {}, {}
    for i in np.argsort(costs, kind="stable"):
        key = schedules[i].tobytes()
        keep.setdefault(key, i)
        count[key] = count.get(key, 0) + 1
    idx = sorted(keep.values())
    mult = np.array([count[schedules[i].tobytes()] for i in idx])
    return controls[idx], schedules[idx], [origins[i] for i in idx], mult, costs[idx]


def _neighbours(sched: np.ndarray, shifts=None, short: int = 3) -> np.ndarray:
    """Schedules one move away: a switching step moved earlier or later by each shift;
    a run of at most ``short`` steps merged into the run before or after it; or a
    chattering cluster (switches at most ``short`` apart, from A to B) replaced by a
    single switch from A to B at each step of the cluster."""
    n = len(sched)
    shifts = shifts or (1, 2, 3, max(5, n // 50))
    out, seen = [], {sched.tobytes()}

    def add(s):
        if s.tobytes() not in seen:
            seen.add(s.tobytes())
            out.append(s)

    starts = np.concatenate([[0], np.nonzero(sched[1:] != sched[:-1])[0] + 1, [n]])
    switches = starts[1:-1]
    for k in switches:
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
    groups = np.split(switches, np.nonzero(np.diff(switches) > short)[0] + 1) if len(switches) else []
    for g in groups:
        if len(g) >= 2 and sched[g[0] - 1] != sched[g[-1]]:
            for j in range(g[0], g[-1] + 1):
                s = sched.copy()
                s[g[0]:j] = sched[g[0] - 1]
                s[j:g[-1]] = sched[g[-1]]
                add(s)
    return np.array(out, sched.dtype).reshape(-1, n)


def _best(cost, ok) -> int:
    return int(np.argmin(np.where(ok, cost, np.inf))) if np.any(ok) else int(np.argmin(cost))


def _search(system, params, u, c, m, margin, max_rounds, log):
    """Best-improvement local search over schedule neighbours."""
    for r in range(max_rounds):
        nb = _neighbours(m)
        if len(nb) == 0:
            break
        u_n, c_n, m_n, ok_n = _refine(system, params, np.repeat(u[None], len(nb), 0), nb,
                                      margin, n_rounds=1)
        j = _best(c_n, ok_n)
        if not (ok_n[j] and c_n[j] < c - 1e-12 * (1 + abs(c))):
            break
        u, c, m = u_n[j], c_n[j], m_n[j]
        log(f"  schedule search round {r + 1}: C = {c:.8g} ({len(nb)} neighbours)")
    return u, c, m


# ---- 4. replay in the caller's precision ---------------------------------------------------

def _replay_user(system, params, controls):
    """``systems.rollout`` eagerly (what a user does) and jitted; do their modes agree?
    Run in the caller's mode too (x64 off for float32 params): a plant that makes its own
    constants (``jnp.array([0.0, -0.5])``) gets the dtype it gets in training."""
    with jax.enable_x64(np.dtype(params.x0.dtype) == np.float64):
        u = jnp.asarray(np.asarray(controls), params.x0.dtype)
        tr = rollout(system, params, u)
        jitted = jax.jit(lambda c: rollout(system, params, c))(u)
    return tr, bool(np.array_equal(np.asarray(tr.modes), np.asarray(jitted.modes)))


def _resample(init, n_steps: int) -> np.ndarray:
    """Controls given on another step count, held piecewise constant in time (``solve``
    has checked their shape)."""
    init = np.asarray(init, np.float64)
    if init.ndim == 1:
        init = init[:, None]
    idx = np.minimum((np.arange(n_steps) * len(init)) // n_steps, len(init) - 1)
    return init[idx]


@contextlib.contextmanager
def _stages_on_stderr(on: bool):
    """``verbose=True``: the solver's stages on stderr, for this call only (the logger's
    handlers and level are restored after it)."""
    if not on:
        yield
        return
    handler, level = logging.StreamHandler(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def estimate_bytes(system: HybridSystem, n_random: int = 8) -> int:
    """Memory a solve holds, roughly: float64 controls and states of every start batch
    (8 constants, ``n_random`` random, a DP and an init start) over the N steps, about 40
    copies each (L-BFGS history, gradients through the rollout, temporaries)."""
    n_starts = 8 + n_random + 2
    return int(40 * 8 * n_starts * system.n_steps * (system.n_x + system.n_u + 2))


def _refuse_over_memory(need: int, available: int | None, say: Callable[[str, str], str]) -> None:
    """ValueError ``say(need, available)`` (both as text) when ``need`` bytes exceed 80 % of
    the memory ``available`` (default: what this machine has free)."""
    from ..devices import fmt_bytes, memory_available
    available = memory_available() if available is None else available
    if need > 0.8 * available:
        raise ValueError(say(fmt_bytes(need), fmt_bytes(available)))


def check_size(system: HybridSystem, n_random: int = 8, available: int | None = None) -> None:
    """ValueError naming dt when a solve of ``system`` cannot fit in memory."""
    _refuse_over_memory(estimate_bytes(system, n_random), available, lambda need, have: (
        f"dt={system.dt:g}: plant {system.name!r} has {system.n_steps:,} steps, and a solve needs about "
        f"{need} of memory, more than the {have} available; use a coarser dt"))


def dp_bytes(system: HybridSystem, budget: float) -> int:
    """Memory the grid DP of ``budget`` holds, roughly: float64 next states, costs and
    interpolated values of every (grid point, control) pair of a step, with the corners
    and weights of each interpolation, and the value grid of every step."""
    n_grid, n_c = _dp_grid(system, budget)
    points = math.prod(n_grid)
    pairs = points * n_c ** system.n_u
    return int(8 * pairs * (system.n_x + 3 + 2 * 2 ** system.n_x) + 8 * points * (system.n_steps + 2))


def check_dp_budget(system: HybridSystem, budget, used: bool = True, available: int | None = None) -> None:
    """ValueError naming dp_budget unless it is a finite number > 0 and, where the grid DP
    is ``used``, its DP fits in memory."""
    number = isinstance(budget, (int, float, np.integer, np.floating)) and not isinstance(budget, bool)
    if not (number and math.isfinite(budget) and budget > 0):
        raise ValueError(f"solve: dp_budget must be a finite number > 0 (grid points x controls x steps), "
                         f"got {budget!r}")
    if used:
        _refuse_over_memory(dp_bytes(system, budget), available, lambda need, have: (
            f"solve: dp_budget={budget:g} makes the grid DP of plant {system.name!r} need about {need} of "
            f"memory, more than the {have} available; give a smaller dp_budget (the default is 4e7)"))


def solve(system: HybridSystem, params: PlantParams, *, init=None, dp="auto",
          constants: bool = True, n_random: int = 8, n_iter: int = 100, n_polish: int = 6,
          max_search: int = 10, n_search_starts: int = 2, margin: float | None = None,
          dp_budget: float = 4e7, seed: int = 0, verbose: bool = False) -> Solution:
    """Optimal open-loop controls of the discrete problem (Euler, u held per step, bounds).

    init: an extra start (controls of any number of steps, resampled in time), e.g. the
        solution at a coarser dt; with ``dp=False, constants=False, n_random=0`` it is
        the only start. dp: "auto" (grid DP when n_x <= 2), True or False.
    constants / n_random: gradient starts from 8 constant controls over the box and from
        ``n_random`` random smooth controls (``seed``), ``n_iter`` L-BFGS steps each; of
        those with distinct schedules the ``n_polish`` cheapest are polished (every DP
        and init start is). dp_budget: grid points x controls x steps of the DP (refused by
        name where that DP would not fit in memory).
    max_search / n_search_starts: rounds of schedule search from each of the best
        polished starts (those within 2 % of the best). margin: distance kept from every interface, in state units
        (default 1e-5 (1 + |x0|_inf)); grown x10, up to 3 times, if the replay in the
        caller's precision flips a mode.
    """
    if not isinstance(system, HybridSystem):
        raise TypeError(f"system must be a HybridSystem, got {type(system).__name__}")
    validate_params(system, params)
    is_int = lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, bool)
    for name, value, least in (("n_random", n_random, 0), ("n_iter", n_iter, 1), ("n_polish", n_polish, 1),
                               ("max_search", max_search, 0), ("n_search_starts", n_search_starts, 1),
                               ("seed", seed, 0)):
        if not is_int(value) or value < least:
            raise ValueError(f"solve: {name} must be an integer >= {least}, got {value!r}")
    if init is not None:
        u = np.asarray(init, float)
        u = u[:, None] if u.ndim == 1 and system.n_u == 1 else u
        if u.ndim != 2 or u.shape[0] < 1 or u.shape[1] != system.n_u or not np.all(np.isfinite(u)):
            raise ValueError(f"solve: init must be finite controls of shape (steps, n_u) = (steps, {system.n_u}), "
                             f"got shape {u.shape}" + ("" if np.all(np.isfinite(u)) else " with non-finite values"))
    check_size(system, n_random)
    require_ok(system, params, cache_dir())  # a broken plant is refused before the solve
    use_compilation_cache()   # as run does: a later process's compile is a cache hit
    if dp not in ("auto", True, False):
        raise ValueError(f"dp must be 'auto', True or False, got {dp!r}")
    t0 = time.perf_counter()
    log = lambda msg: logger.info(f"[{time.perf_counter() - t0:5.1f} s] {msg}")
    if margin is None:
        margin = 1e-5 * (1.0 + float(np.max(np.abs(np.asarray(params.x0)))))
    if not (margin > 0):
        raise ValueError(f"margin must be > 0, got {margin!r}")
    use_dp = (system.n_x <= 2) if dp == "auto" else bool(dp)
    check_dp_budget(system, dp_budget, used=use_dp)

    with _stages_on_stderr(verbose), jax.enable_x64(True):
        p64 = _cast(params, jnp.float64)
        cand, origins = _starts(system, p64, init, use_dp, constants, n_random, n_iter, seed,
                                dp_budget, log)
        n_starts = len(cand)
        u_p, c_p, m_p, ok_p, origins, mult = _polish_starts(system, p64, cand, origins, n_polish,
                                                            margin, log)
        per_method: dict[str, float] = {}
        for o, c, ok in zip(origins, c_p, ok_p):
            if ok:
                per_method[o] = min(per_method.get(o, math.inf), float(c))
        best_u, best_m, method = _search_schedules(system, p64, u_p, c_p, m_p, ok_p, origins, margin,
                                                   max_search, n_search_starts, log)
        tr, cost64, used = _replay_final(system, params, p64, best_u, best_m, margin, log)
        cost = float(tr.cost)
        log(f"C = {cost:.8g} (float64 replay {cost64:.8g}), {method}")
    agree = ok_p & (c_p <= cost64 + _AGREE_RTOL * (1 + abs(cost64)))
    return Solution(
        cost=cost, controls=np.asarray(tr.controls), states=np.asarray(tr.states),
        modes=np.asarray(tr.modes), switch_times=switch_times(tr.modes, system.dt),
        method=method, n_agree=int(np.sum(mult[agree])), n_starts=n_starts, cost64=cost64,
        margin=used, plant=system.name, dt=system.dt, seconds=time.perf_counter() - t0,
        candidates=per_method)


def _starts(system, p64, init, use_dp, constants, n_random, n_iter, seed, dp_budget, log):
    """Stage 1: L-BFGS on the true cost from constant and random smooth controls, the
    ``init`` start, and (``use_dp``) the greedy rollouts of grid DP. Returns the
    candidate controls (S, N, n_u) and where each came from."""
    n = system.n_steps
    starts = _initial_controls(system, p64, constants, n_random, seed)
    if init is not None:
        u_init = _resample(init, n)
        if u_init.shape[1] != system.n_u:
            raise ValueError(f"plant {system.name!r}: init has {u_init.shape[1]} control "
                             f"columns, expected n_u = {system.n_u}")
        u_init = np.clip(u_init, np.asarray(p64.u_low), np.asarray(p64.u_high))
    if len(starts) == 0 and init is None and not use_dp:
        raise ValueError("no starts: give init, constants=True, n_random > 0 or dp=True")
    cands, origins = [], []
    if len(starts):
        outs = [_descend(system, p64, jnp.asarray(u), n_iter) for u in starts]
        cands.append(np.stack([np.asarray(o[0]) for o in outs]))
        origins += ["gradient"] * len(starts)
        log(f"gradient starts: best C = {min(float(o[1]) for o in outs):.6g}")
    if init is not None:
        cands.append(u_init[None])
        origins.append("init")
    if use_dp:
        pool = np.concatenate(cands) if cands else np.zeros((1, n, system.n_u))
        _, c_pool, s_pool = _replay(system, p64, pool)
        finite = np.isfinite(c_pool) & np.all(np.isfinite(s_pool), axis=(1, 2))
        good = finite & (c_pool <= 3 * np.min(c_pool, initial=np.inf, where=finite))
        x0 = np.asarray(p64.x0)
        box = s_pool[good] if np.any(good) else np.stack([x0 - 1 - abs(x0), x0 + 1 + abs(x0)])
        u_dp = _dp_starts(system, p64, box, dp_budget)
        cands.append(u_dp)
        origins += ["dp"] * len(u_dp)
        log(f"dp starts ({len(u_dp)})")
    return np.concatenate(cands), origins


def _polish_starts(system, p64, cand, origins, n_polish, margin, log):
    """Stage 2: of the starts with distinct schedules, polish every DP / init start and
    the ``n_polish`` cheapest gradient ones with their schedule held fixed. Returns the
    polished controls, costs, schedules, feasibility, origins and multiplicities."""
    m0, c0, _ = _replay(system, p64, cand)
    cand, scheds, origins, mult, c0 = _distinct(cand, m0.astype(np.int32), c0, origins)
    rank = np.argsort(np.where(np.array(origins) == "gradient", c0, -np.inf), kind="stable")
    keep = np.sort(rank[:n_polish + sum(o != "gradient" for o in origins)])
    cand, scheds, mult = cand[keep], scheds[keep], mult[keep]
    origins = [origins[i] for i in keep]
    u_p, c_p, m_p, ok_p = _refine(system, p64, cand, scheds, margin)
    i = _best(c_p, ok_p)
    log(f"polished {len(cand)} distinct starts: C = {c_p[i]:.8g} by {origins[i]}")
    return u_p, c_p, m_p, ok_p, origins, mult


def _search_schedules(system, p64, u_p, c_p, m_p, ok_p, origins, margin, max_search,
                      n_search_starts, log):
    """Stage 3: schedule search from the best polished starts (within 2 % of the best);
    updates ``u_p, c_p, m_p`` in place and returns the winner's controls, schedule and
    the method that found it."""
    searched = np.zeros(len(c_p), bool)
    order = [j for j in np.argsort(np.where(ok_p, c_p, np.inf), kind="stable") if ok_p[j]]
    near = [j for j in order if c_p[j] <= c_p[order[0]] + 0.02 * abs(c_p[order[0]])] if order else []
    for j in near[:n_search_starts]:
        log(f"schedule search from start {j} ({origins[j]}, C = {c_p[j]:.8g})")
        u_s, c_s, m_s = _search(system, p64, u_p[j], c_p[j], m_p[j], margin, max_search, log)
        searched[j] = c_s < c_p[j]
        u_p[j], c_p[j], m_p[j] = u_s, c_s, m_s
    i = _best(c_p, ok_p)
    # a tie goes to a start that needed no search (the report says who found it)
    ties = ok_p & (c_p <= c_p[i] + 1e-9 * (1 + abs(c_p[i]))) & ~searched
    i = int(np.argmax(ties)) if np.any(ties) else i
    return u_p[i], m_p[i], origins[i] + ("+schedule-search" if searched[i] else "")


def _replay_final(system, params, p64, best_u, best_m, margin, log):
    """Stage 4: replay the winner in the caller's precision; where a mode flips, polish
    again with a 10x larger margin (up to 3 times). Returns the replayed trajectory, its
    float64 cost and the margin used."""
    used = margin
    for attempt in range(4):
        m64, c64, _ = _replay(system, p64, best_u[None])
        tr, same = _replay_user(system, params, best_u)
        if (same and np.array_equal(np.asarray(tr.modes), m64[0])) or attempt == 3:
            break
        used *= 10.0
        log(f"replay in {params.x0.dtype} flips a mode; margin -> {used:g}")
        u_r, _, m_r, ok_r = _refine(system, p64, best_u[None], best_m[None], used)
        if ok_r[0]:
            best_u, best_m = u_r[0], m_r[0]
    return tr, float(c64[0]), used


def solve_continuation(system: HybridSystem, params: PlantParams, dts, **kwargs) -> list[Solution]:
    """Solve at ``dts[0]`` with every start, then at each finer step from the previous
    solution only (its schedule is searched again), e.g. ``dts=(0.01, 0.001)`` for the
    continuous-time limit. ``kwargs`` go to the first ``solve``."""
    dts = [float(d) for d in dts]
    if not dts:
        raise ValueError("dts must name at least one step")
    first = system if abs(dts[0] - system.dt) < 1e-12 else system.replace(dt=dts[0])
    out = [solve(first, params, **kwargs)]
    for dt in dts[1:]:
        out.append(solve(system.replace(dt=dt), params, init=out[-1].controls, dp=False,
                         constants=False, n_random=0, seed=kwargs.get("seed", 0),
                         verbose=kwargs.get("verbose", False)))
    return out
