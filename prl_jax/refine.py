"""Model-based refinement of a learned policy: gradient descent on its closed-loop rollout
cost through the plant's equations, over mode schedules. **Model-based** -- it uses the
plant's equations -- so its results are reported apart from the model-free RL and PRL
rows.

Descending the true cost C(theta) of u = mu_theta(x, t) cannot cross an interface: a
state's region is a step function of theta, so the gradient sees only the dynamics of
the region the trajectory is in, and it drifts into the basin that avoids the
interface (on ``fo``: every policy ends at the trajectory that never crosses x = 1,
C = 6.944 against C* = 6.600). Blurring the switch (regions mixed by a sigmoid of the
guard margin) does not cure it either: the blurred problem's optimum slides *along* the
interface, which the hard switch turns into chattering.

So the refinement works as the hybrid-systems literature does (fix the switching
sequence, optimise the continuous part, then move the switches): with the region of every
step fixed -- a schedule q_0..q_{N-1} -- the dynamics ``x_{k+1} = x_k + f_{q_k}(x_k, u_k) dt``
and the cost are smooth, and a hinge penalty on the plant's margins
(``HybridSystem.margins``, or derived from its guards: ``systems.margins``) keeps each
state in its scheduled region, where the forced cost is the true one. A round has two
stages, in the manner of guided policy search:

1. **Schedule search in the open loop**, where it is cheap (N x n_u numbers instead of a
   network): from the policy's own controls, every neighbouring schedule -- each switch
   moved by 1-8 steps, all of them together, a segment inserted (how a trajectory starts
   to cross an interface) or removed -- is descended by L-BFGS, all policies and
   schedules at once; the best by *true* cost is moved to. When no neighbour improves,
   every two switches are moved at once, each by 1-2 steps of its own (``joint_moves``:
   on ``mr`` no single move improves where such a pair does), before the search stops.
   The winner is polished with smaller margins too (an optimum that runs along an
   interface pays for the margin).
2. **The policy follows**: on its own schedule (plain descent), and on the best
   schedules found, first regressed onto their open-loop controls along their states,
   then descended in closed loop through the forced dynamics. The parameters with the
   lowest true cost are kept, starting from the input's, so the result is never worse
   than the policy given.

For PRL the selector's argmax has no gradient: its partition is kept and the
sub-policies are refined. The policies are sharded over the devices and refined side by
side. Measured (experiments/refine): one group of 5 policies in 19-55 s on a 2-core CPU,
compiling included.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import execution, program_cache, systems
from .compilation_cache import use_compilation_cache
from .optimal import lbfgs
from .threefry import use_unrolled_threefry

SHIFTS = (1, 2, 4, 8)
POLISH = (1.0, 0.3, 0.1, 0.03)  # margins (relative) the best open-loop schedule is polished with


class RefineResult(NamedTuple):
    """Per policy (leading axis: the policies refined together)."""
    params: Any               # refined actor parameters (the best by the true cost)
    cost: np.ndarray          # their true cost C (<= initial_cost)
    initial_cost: np.ndarray
    history: np.ndarray       # (policies, rounds) best true cost after each round
    schedules: np.ndarray     # (policies, N) the region per step of each result


def violation(system, params, x, q, delta) -> jax.Array:
    """How far ``x`` is from being in region ``q`` with margin ``delta``: the first-match
    rule needs m_j <= -delta for every earlier region j and m_q >= delta (q not last)."""
    n = system.n_regions
    if n == 1:
        return jnp.zeros((), x.dtype)
    m = jnp.stack([jnp.asarray(g(params, x)) for g in system.margins[: n - 1]])
    j = jnp.arange(n - 1)
    return jnp.sum(jnp.where(j < q, jax.nn.relu(m + delta), 0.0) + jnp.where(j == q, jax.nn.relu(delta - m), 0.0))


def forced_cost(system, params, act: Callable, schedule, rho, delta) -> tuple[jax.Array, jax.Array]:
    """(cost of the controls ``act(k, x)`` with step k forced through region
    ``schedule[k]`` + rho * sum violation^2, total violation)."""
    def body(x, inp):
        k, q = inp
        u = system.clip(params, jnp.reshape(act(k, x), (system.n_u,)))
        x_next = x + system.f(params, x, u, q) * system.dt
        return x_next, (system.stage_cost(params, x, u, q) * system.dt, violation(system, params, x, q, delta))

    ks = jnp.arange(system.n_steps, dtype=jnp.int32)
    x_end, (costs, viol) = jax.lax.scan(body, params.x0, (ks, schedule))
    cost = jnp.sum(costs) + system.terminal(params, x_end)
    return cost + rho * jnp.sum(viol ** 2), jnp.sum(viol)


def scheduled_cost(system, params, policy: Callable, schedule, rho, delta) -> tuple[jax.Array, jax.Array]:
    """``forced_cost`` of the closed loop u_k = policy(x_k, t_k)."""
    act = lambda k, x: policy(systems.observe(system, systems.EnvState(x=x, k=k)))
    return forced_cost(system, params, act, schedule, rho, delta)


def neighbours(schedule: np.ndarray, n_regions: int, n_inserts: int = 8) -> list[np.ndarray]:
    """The schedule itself, then every switch moved by +-SHIFTS steps, all switches moved
    together by +-SHIFTS steps, a segment of each other region inserted at ``n_inserts``
    steps (until the next switch), and every inner segment removed (merged into the one
    before)."""
    q = np.asarray(schedule)
    N = len(q)
    cuts = systems.switch_steps(q)
    out = [q]
    bounds = [0] + cuts + [N]
    for i, c in enumerate(cuts):
        lo, hi = bounds[i] + 1, bounds[i + 2] - 1
        for d in SHIFTS:
            for new in (c - d, c + d):
                if lo <= new <= hi:
                    s = q.copy()
                    s[min(c, new):max(c, new)] = q[c - 1] if new > c else q[c]
                    out.append(s)
    if len(cuts) > 1:
        for d in SHIFTS:
            out.append(np.concatenate([np.full(d, q[0]), q[:-d]]))    # every switch d steps later
            out.append(np.concatenate([q[d:], np.full(d, q[-1])]))    # and earlier
    for k in np.linspace(N // 16, N - 1, n_inserts).astype(int):
        end = next((c for c in cuts if c > k), N)
        for r in range(n_regions):
            if r != q[k]:
                s = q.copy()
                s[k:end] = r
                out.append(s)
    for i in range(1, len(bounds) - 1):
        s = q.copy()
        s[bounds[i]:bounds[i + 1]] = q[bounds[i] - 1]
        out.append(s)
    seen, unique = set(), []
    for s in out:
        key = s.tobytes()
        if key not in seen:
            seen.add(key)
            unique.append(s)
    return unique


def joint_moves(schedule: np.ndarray, shifts=(1, 2)) -> list[np.ndarray]:
    """The schedule with every two of its switches moved at once, each by +-``shifts``
    steps of its own (a switch can be one whose single moves all cost more while the
    pair's move costs less: on ``mr`` the optimum is two such steps away), nearest first."""
    q = np.asarray(schedule)
    N = len(q)
    cuts = systems.switch_steps(q)
    regions = [q[0]] + [q[c] for c in cuts]
    steps = sorted({d for s in shifts for d in (s, -s)}, key=abs)
    out = []
    for di, dj in sorted(((a, b) for a in steps for b in steps), key=lambda ab: abs(ab[0]) + abs(ab[1])):
        for i in range(len(cuts)):
            for j in range(i + 1, len(cuts)):
                new = list(cuts)
                new[i], new[j] = new[i] + di, new[j] + dj
                if all(a < b for a, b in zip([0] + new, new + [N])):
                    out.append(np.repeat(regions, np.diff([0] + new + [N])))
    return out


def _pad(rows: list[np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-policy lists of schedules into (policies, k, N), each list padded with
    copies of its first; and the count of real ones per policy."""
    return (np.stack([np.stack(r[:k] + [r[0]] * (k - len(r[:k]))) for r in rows]),
            np.array([min(len(r), k) for r in rows], np.int32))


def make_refiner(trainer, *, rounds: int = 3, steps: int = 300, lr: float = 3e-3, rho: float = 1e3,
                 clip_norm: float = 1.0, schedules: int = 3, search_rounds: int = 8, search_steps: int = 20,
                 max_candidates: int = 48, check_every: int = 10, tol: float = 1e-4, fit_steps: int = 2000,
                 fit_lr: float = 3e-3, linesearch_steps: int = 8) -> Callable[[Any], RefineResult]:
    """``refine(actor_params) -> RefineResult`` for a batch of policies of ``trainer``'s
    plant (parameter leaves with a leading policy axis, e.g. the seeds of a run).

    Up to ``rounds`` rounds (fewer once no policy improves by more than ``tol``,
    relative). Open loop: up to ``max_candidates`` neighbouring schedules per policy,
    ``search_steps`` L-BFGS steps each (each step's line search at most
    ``linesearch_steps`` evaluations: vmapped, every candidate waits for the slowest), at
    most ``search_rounds`` moves. Closed loop: the policy's own schedule and
    ``schedules - 1`` found ones; ``fit_steps`` Adam steps of
    ``fit_lr`` regress it onto a found schedule's controls, then ``steps`` Adam steps of
    ``lr`` (gradients clipped to ``clip_norm``) descend its forced cost, the true cost
    checked every ``check_every`` steps. ``rho`` weighs the squared violation of the
    scheduled regions, whose margin is 1e-3 (1 + the largest |margin| on the policy's
    trajectory). A plant without margins has them derived from its guards
    (``systems.margins``), or is refused in one line that says why not."""
    from .train import Trainer
    if not isinstance(trainer, Trainer):
        raise TypeError(f"make_refiner: the first argument must be a Trainer (cached_trainer(config), "
                        f"make_trainer(config) or a result's .trainer), got {type(trainer).__name__}")
    params = trainer.params
    system = systems.with_margins(trainer.system, params)     # the plant's own, or derived from its guards
    for name, v in (("rounds", rounds), ("steps", steps), ("schedules", schedules),
                    ("search_steps", search_steps), ("max_candidates", max_candidates),
                    ("check_every", check_every), ("search_rounds", search_rounds), ("fit_steps", fit_steps),
                    ("linesearch_steps", linesearch_steps)):
        least = 0 if name in ("search_rounds", "fit_steps") else 1
        if not (isinstance(v, int) and v >= least):
            raise ValueError(f"make_refiner: {name} must be an integer >= {least}, got {v!r}")
    # a NaN or negative rate would leave every policy as it came, which the never-worse
    # guard then reports as a refinement that found nothing better
    for name, v in (("lr", lr), ("fit_lr", fit_lr), ("rho", rho), ("clip_norm", clip_norm), ("tol", tol)):
        number = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
        if not (number and math.isfinite(v) and (v >= 0 if name == "tol" else v > 0)):
            bound = ">= 0" if name == "tol" else "> 0"
            raise ValueError(f"make_refiner: {name} must be a finite number {bound}, got {v!r}")
    dtype = params.x0.dtype
    policy = lambda theta: (lambda obs: trainer.policy(theta, obs)[0])
    tx = optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(lr))
    tx_fit = optax.adam(fit_lr)
    span = params.u_high - params.u_low

    def keep_best(best, best_c, now, new):
        better = jnp.isfinite(now) & (now < best_c)
        return jax.tree.map(lambda a, b: jnp.where(better, a, b), new, best), jnp.where(better, now, best_c)

    def descend_controls(u0, schedule, delta):
        """L-BFGS on an open-loop control sequence forced through ``schedule``: the
        controls (clipped to the box), their true cost and the regions they visit."""
        u = lbfgs.minimize(lambda u: forced_cost(system, params, lambda k, x: u[k], schedule, rho, delta)[0],
                           u0, search_steps, linesearch_steps)
        traj = systems.rollout(system, params, u)          # applies the clipped controls
        return traj.controls, traj.cost, traj.modes

    search_fn = jax.vmap(jax.vmap(descend_controls, (None, 0, 0)), (0, 0, 0))

    def fit_controls(theta, target):
        """Regress the policy onto open-loop ``target`` controls along their own states
        (full batch, in units of the control range)."""
        obs = systems.observations(system, systems.rollout(system, params, target).states)
        scale = jnp.where(jnp.isfinite(span), span, 1.0)

        def loss(th):
            u = jax.vmap(lambda o: system.clip(params, jnp.reshape(policy(th)(o), (system.n_u,))))(obs)
            return jnp.mean(((u - target) / scale) ** 2)

        g = jax.grad(loss)

        def step(c, _):
            th, st = c
            upd, st = tx_fit.update(g(th), st, th)
            return (optax.apply_updates(th, upd), st), None

        (theta, _), _ = jax.lax.scan(step, (theta, tx_fit.init(theta)), None, length=fit_steps)
        return theta

    def descend_policy(theta, schedule, delta):
        """The policy's parameters, its closed loop forced through ``schedule``; the best
        parameters by true cost and that cost."""
        fun = lambda th: scheduled_cost(system, params, policy(th), schedule, rho, delta)[0]
        loss = jax.grad(fun)

        def inner(c, _):
            th, st = c
            upd, st = tx.update(loss(th), st, th)
            return (optax.apply_updates(th, upd), st), None

        def outer(c, _):
            th, st, best, best_c = c
            (th, st), _ = jax.lax.scan(inner, (th, st), None, length=check_every)
            best, best_c = keep_best(best, best_c, trainer.evaluate(th).cost, th)
            return (th, st, best, best_c), None

        init = (theta, tx.init(theta), theta, trainer.evaluate(theta).cost)
        (_, _, best, best_c), _ = jax.lax.scan(outer, init, None, length=max(1, steps // check_every))
        return best, best_c

    def descend_fn(thetas, cands, targets, n_valid, deltas):
        """Every policy on each of its candidate schedules (the first its own, descended
        from its parameters; the others from a fit onto their controls); the best per policy."""
        starts = jax.tree.map(lambda a: jnp.repeat(a[:, None], cands.shape[1], axis=1), thetas)
        if fit_steps > 0 and cands.shape[1] > 1:
            fitted = jax.vmap(jax.vmap(fit_controls, (None, 0)))(thetas, targets[:, 1:])
            starts = jax.tree.map(lambda s, f: s.at[:, 1:].set(f), starts, fitted)
        best, best_c = jax.vmap(jax.vmap(descend_policy))(starts, cands, deltas)
        best_c = jnp.where(jnp.arange(cands.shape[1])[None] < n_valid[:, None], best_c, jnp.inf)
        i = jnp.argmin(best_c, axis=1)
        pick = lambda a: jax.vmap(lambda x, j: x[j])(a, i)
        return jax.tree.map(pick, best), pick(best_c)

    @jax.vmap
    def inspect_fn(theta):
        traj = trainer.evaluate(theta)
        m = jax.vmap(lambda x: jnp.stack([jnp.abs(g(params, x)) for g in system.margins[: system.n_regions - 1]]))
        return traj.cost, traj.modes, traj.controls, jnp.max(m(traj.states)) if system.n_regions > 1 else jnp.zeros(())

    width = max(max_candidates, len(POLISH))   # the search's candidates per policy, polish included
    # the constants the programs are built from: rounds, search_rounds and tol only steer
    # the loop around them, and max_candidates enters through the search's width alone, so
    # refiners that differ in those share their programs (in memory and on disk)
    built_from = tuple(sorted(dict(steps=steps, lr=lr, rho=rho, clip_norm=clip_norm, schedules=schedules,
                                   search_steps=search_steps, width=width, check_every=check_every,
                                   fit_steps=fit_steps, fit_lr=fit_lr, linesearch_steps=linesearch_steps).items()))
    own: dict = {}   # the programs this refiner used, whatever the shared table has let go

    def compiled(thetas, sharding):
        """(inspect, search, descend) compiled for this batch of policies, side by side
        (``program_cache.compile_cached``), before anything runs; exported to the disk
        under a key of the trainer, the settings they are built from and the shapes, so a
        later process traces none of them; kept for the process (``_PROGRAMS``), so another
        refiner of the same trainer and constants compiles nothing. Every input and output has the
        policy axis first, sharded over the devices (``execution.run_sharding``: one per
        core on a CPU), so the policies refine in parallel; each program puts its inputs
        where it wants them."""
        shapes = str(jax.tree.map(lambda a: (a.shape, str(a.dtype)), thetas))
        key = (id(trainer), built_from, shapes, tuple(d.id for d in sharding.mesh.devices.flat))
        if key in own:
            return own[key][1]

        def build():
            use_compilation_cache()   # as run does: a later process's compile is a cache hit
            use_unrolled_threefry()
            disk_key = execution.disk_key(trainer, sharding, "refine", list(built_from), shapes)

            def trace(_):   # the largest first: its compile runs while the others are traced
                _, modes, controls, _ = jax.eval_shape(inspect_fn, thetas)
                n_pol, shape = controls.shape[0], jax.ShapeDtypeStruct
                yield descend_fn, (thetas, shape((n_pol, schedules) + modes.shape[1:], jnp.int32),
                                   shape((n_pol, schedules) + controls.shape[1:], controls.dtype),
                                   shape((n_pol,), jnp.int32), shape((n_pol, schedules), dtype))
                yield search_fn, (controls, shape((n_pol, width) + modes.shape[1:], jnp.int32),
                                  shape((n_pol, width), dtype))
                yield inspect_fn, (thetas,)

            (descend, search, inspect), _ = program_cache.compile_cached(
                disk_key, [(sharding, sharding, ())] * 3, trace, execution.COMPILE_THREADS)
            placed = lambda program: (lambda *args: program(*jax.device_put(args, sharding)))
            return trainer, tuple(placed(c) for c in (inspect, search, descend))   # the trainer held: its id stays its own

        own[key] = execution.remember(_PROGRAMS, key, build, limit=8)   # kept here as long as this refiner lives
        return own[key][1]

    def open_loop(search, controls, modes, cost, delta, n_real):
        """Per policy, its own schedule first, then up to ``schedules - 1`` others (the
        regions visited by the best open-loop controls found), best first; with the
        controls to regress onto and the margin each was found with. Policies from
        ``n_real`` on are padding: searched alongside, never waited for."""
        found = [{} for _ in modes]          # schedule bytes -> (cost, schedule, controls, margin)

        def remember(p, cost, schedule, u, margin):
            """Keep the cheapest open-loop controls seen for each schedule visited."""
            old = found[p].get(schedule.tobytes())
            if np.isfinite(cost) and (old is None or cost < old[0]):
                found[p][schedule.tobytes()] = (cost, schedule, u, margin)

        u, q, c = np.array(controls), modes.copy(), cost.copy()
        live = np.arange(len(modes)) < n_real
        joint = np.zeros(len(modes), bool)   # stuck on single moves: try two switches at once
        for _ in range(search_rounds):
            moves = [joint_moves(s) if j else neighbours(s, system.n_regions) for s, j in zip(q, joint)]
            cands, n = _pad([(m or [s])[:max_candidates] for m, s in zip(moves, q)], width)
            deltas = jnp.broadcast_to(delta[:, None], cands.shape[:2])
            new_u, new_c, new_m = (np.asarray(a) for a in search(u, jnp.asarray(cands, jnp.int32), deltas))
            new_c = np.where((np.arange(width)[None] < n[:, None]) & np.isfinite(new_c), new_c, np.inf)
            for p in np.nonzero(live)[0]:
                for j in np.argsort(new_c[p])[: schedules]:
                    remember(p, new_c[p, j], new_m[p, j], new_u[p, j], delta[p])
                j = int(np.argmin(new_c[p]))
                if new_c[p, j] < c[p] - tol * abs(c[p]):
                    u[p] = new_u[p, j]
                    q[p], c[p], joint[p] = new_m[p, j], new_c[p, j], False
                elif not joint[p] and joint_moves(q[p]):
                    joint[p] = True
                else:
                    live[p] = False
            if not live.any():
                break
        # the margin keeps a forced state clear of its interface, which costs where the
        # optimum runs along one: polish the best schedule with smaller margins too (the
        # margins repeated to the search's width, so that it runs the search's program)
        cands = np.repeat(q[:, None], width, axis=1)
        scales = np.resize(np.asarray(POLISH, np.float64), width)
        deltas = jnp.asarray(delta)[:, None] * jnp.asarray(scales, dtype)[None]
        new_u, new_c, new_m = (np.asarray(a) for a in search(u, jnp.asarray(cands, jnp.int32), deltas))
        for p in range(len(modes)):
            for j in range(len(POLISH)):            # the rest are repeats
                remember(p, new_c[p, j], new_m[p, j], new_u[p, j], float(deltas[p, j]))
        out, targets, margins = [], [], []
        for p, own in enumerate(modes):
            others = [f for f in sorted(found[p].values(), key=lambda f: f[0]) if not np.array_equal(f[1], own)]
            others = others[: schedules - 1]
            out.append([own] + [f[1] for f in others])
            targets.append([np.asarray(controls[p])] + [f[2] for f in others])
            margins.append([np.asarray(delta[p])] + [np.asarray(f[3]) for f in others])
        return out, targets, margins

    def refine(thetas) -> RefineResult:
        from .train import check_policy
        check_policy(trainer, thetas, "refine", batched=True)
        n_pol = int(np.shape(jax.tree.leaves(thetas)[0])[0])
        sharding, padded = execution.run_sharding(n_pol)
        take = np.minimum(np.arange(padded), n_pol - 1)     # padding repeats the last policy, as run's does
        thetas = jax.device_put(jax.tree.map(lambda a: np.asarray(a)[take], thetas), sharding)
        inspect, search, descend = compiled(thetas, sharding)
        cost, modes, controls, scale = (np.asarray(a) for a in inspect(thetas))
        c0 = cost.copy()
        delta = jnp.asarray(1e-3 * (1.0 + scale), dtype)
        best, history = thetas, []
        for _ in range(rounds):
            scheds, targets, margins = open_loop(search, controls, modes, cost, delta, n_pol)
            cands, n = _pad(scheds, schedules)
            targets, _ = _pad(targets, schedules)
            margins, _ = _pad(margins, schedules)
            new, costs = descend(best, jnp.asarray(cands, jnp.int32), jnp.asarray(targets), jnp.asarray(n),
                                 jnp.asarray(margins, dtype))
            previous = (best, cost, modes, controls)
            best = _rows_where(np.asarray(costs) < cost, new, best)
            cost, modes, controls, _ = (np.asarray(a) for a in inspect(best))
            best, cost, modes, controls = never_worse(previous, (best, cost, modes, controls))
            before = previous[1]
            history.append(cost.copy())
            if np.all((before - cost <= tol * np.abs(before))[:n_pol]):
                break
        best = jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[:n_pol]), best)   # on the default device
        return RefineResult(best, cost[:n_pol], c0[:n_pol], np.stack(history, axis=1)[:n_pol], modes[:n_pol])

    return refine


def _rows_where(rows, a, b):
    """Per row (leading axis) of every leaf: ``a`` where ``rows``, else ``b``."""
    rows = np.asarray(rows)
    return jax.tree.map(lambda x, y: jnp.where(jnp.asarray(rows).reshape((-1,) + (1,) * (y.ndim - 1)), x, y), a, b)


def never_worse(previous: tuple, now: tuple) -> tuple:
    """``(params, cost, modes, controls)`` of ``now``, with ``previous``'s rows wherever
    ``now``'s cost is higher: the refinement is never worse than its input by
    construction. The descent's cost and inspect's come from two programs, and a
    trajectory that grazes an interface can flip its mode on a last-bit difference."""
    worse = np.asarray(now[1]) > np.asarray(previous[1])
    if not worse.any():
        return now
    keep = lambda old, new: np.where(worse.reshape((-1,) + (1,) * (np.ndim(new) - 1)), old, new)
    return (_rows_where(worse, previous[0], now[0]), *(keep(o, n) for o, n in zip(previous[1:], now[1:])))


#: (trainer id, the constants they are built from, shapes, devices) -> (trainer, the
#: compiled (inspect, search, descend)): shared by the refiners of a process, the 8 most
#: recent kept (the trainer is kept with them, so its id is not reused while they are; so
#: up to 8 trainers and their programs stay in memory after their refiners are gone)
_PROGRAMS: OrderedDict = OrderedDict()
_REFINERS: OrderedDict = OrderedDict()


def refiner(trainer, **settings) -> Callable[[Any], RefineResult]:
    """``make_refiner(trainer, **settings)``, kept for the process: the groups of a sweep
    that share a trainer (``execution.cached_trainer``: the same plant, actor and static
    fields) share its compiled programs."""
    key = (id(trainer), tuple(sorted(settings.items())))   # the trainer held with its refiner
    return execution.remember(_REFINERS, key, lambda: (trainer, make_refiner(trainer, **settings)), limit=8)[1]
