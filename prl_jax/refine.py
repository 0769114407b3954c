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
step fixed -- a schedule q_0..q_{N-1} -- the closed loop
``x_{k+1} = x_k + f_{q_k}(x_k, mu_theta(x_k, t_k)) dt`` and its cost are smooth in theta,
and a hinge penalty on the plant's margins (``HybridSystem.margins``) keeps each state in
its scheduled region, where the forced cost is the true one. A round tries, in parallel,
the current schedule and its neighbours -- every switch moved by 1-8 steps, a segment
inserted (this is how a trajectory starts to cross an interface) or removed -- descends
each for ``steps`` Adam steps, and keeps the parameters with the lowest *true* cost. The
best parameters seen are returned, starting from the input's, so the result is never
worse than the policy given. For PRL the selector's argmax has no gradient: its
partition is kept and the sub-policies are refined.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import systems

SHIFTS = (1, 2, 4, 8)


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


def scheduled_cost(system, params, policy: Callable, schedule, rho, delta) -> tuple[jax.Array, jax.Array]:
    """(cost of the closed loop forced through ``schedule`` + rho * sum violation^2,
    total violation)."""
    def body(x, inp):
        k, q = inp
        obs = systems.observe(system, systems.EnvState(x=x, k=k))
        u = system.clip(params, jnp.reshape(policy(obs), (system.n_u,)))
        x_next = x + system.f(params, x, u, q) * system.dt
        return x_next, (system.stage_cost(params, x, u, q) * system.dt, violation(system, params, x, q, delta))

    ks = jnp.arange(system.n_steps, dtype=jnp.int32)
    x_end, (costs, viol) = jax.lax.scan(body, params.x0, (ks, schedule))
    cost = jnp.sum(costs) + system.terminal(params, x_end)
    return cost + rho * jnp.sum(viol ** 2), jnp.sum(viol)


def neighbours(schedule: np.ndarray, n_regions: int, n_inserts: int = 8) -> list[np.ndarray]:
    """The schedule itself, then every switch moved by +-SHIFTS steps, a segment of each
    other region inserted at ``n_inserts`` steps (until the next switch), and every inner
    segment removed (merged into the one before)."""
    q = np.asarray(schedule)
    N = len(q)
    cuts = list(np.nonzero(q[1:] != q[:-1])[0] + 1)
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


def make_refiner(trainer, *, rounds: int = 4, steps: int = 300, lr: float = 1e-2, rho: float = 1e3,
                 clip_norm: float = 1.0, max_candidates: int = 48) -> Callable[[Any], RefineResult]:
    """``refine(actor_params) -> RefineResult`` for a batch of policies of ``trainer``'s
    plant (parameter leaves with a leading policy axis, e.g. the seeds of a run).

    Each of ``rounds`` rounds descends up to ``max_candidates`` schedules per policy in
    parallel (``steps`` Adam steps of ``lr``, gradients clipped to ``clip_norm``,
    violation weight ``rho``)."""
    system, params = trainer.system, trainer.params
    if system.margins is None:
        raise ValueError(f"plant {system.name!r}: the refinement needs margins (smooth "
                         f"surrogates of the guards, HybridSystem(margins=...))")
    policy = lambda theta: (lambda obs: trainer.policy(theta, obs)[0])
    tx = optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(lr))

    def true_cost(theta):
        return trainer.evaluate(theta).cost

    def descend(theta, schedule, delta):
        loss = jax.grad(lambda th: scheduled_cost(system, params, policy(th), schedule, rho, delta)[0])

        def step(c, _):
            th, opt, best, best_c = c
            upd, opt = tx.update(loss(th), opt, th)
            th = optax.apply_updates(th, upd)
            now = true_cost(th)
            better = jnp.isfinite(now) & (now < best_c)
            best = jax.tree.map(lambda a, b: jnp.where(better, a, b), th, best)
            return (th, opt, best, jnp.where(better, now, best_c)), None

        init = (theta, tx.init(theta), theta, jnp.asarray(jnp.inf, params.x0.dtype))
        (_, _, best, best_c), _ = jax.lax.scan(step, init, None, length=steps)
        return best, best_c

    # policies x candidate schedules, one program
    descend_all = jax.jit(jax.vmap(jax.vmap(descend, (None, 0, None)), (0, 0, 0)))

    @jax.jit
    def inspect(theta):
        traj = trainer.evaluate(theta)
        m = jax.vmap(lambda x: jnp.stack([jnp.abs(g(params, x)) for g in system.margins[: system.n_regions - 1]]))
        return traj.cost, traj.modes, jnp.max(m(traj.states)) if system.n_regions > 1 else jnp.zeros(())

    inspect_all = jax.vmap(inspect)

    def refine(thetas) -> RefineResult:
        from .train import check_policy
        check_policy(trainer, thetas, "refine", batched=True)
        cost, modes, scale = (np.asarray(a) for a in inspect_all(thetas))
        c0 = cost.copy()
        delta = jnp.asarray(1e-3 * (1.0 + scale), cost.dtype)
        best, history = thetas, []
        for _ in range(rounds):
            cands = []
            for q in modes:
                c = neighbours(q, system.n_regions)[:max_candidates]
                cands.append(np.stack(c + [c[0]] * (max_candidates - len(c))))  # one shape
            new, costs = descend_all(best, jnp.asarray(np.stack(cands), jnp.int32), delta)
            costs = np.where(np.isfinite(np.asarray(costs)), np.asarray(costs), np.inf)
            i = np.argmin(costs, axis=1)
            won = costs[np.arange(len(i)), i] < cost
            pick = lambda a, b: jnp.where(jnp.asarray(won).reshape((-1,) + (1,) * (b.ndim - 1)),
                                          a[jnp.arange(len(i)), jnp.asarray(i)], b)
            best = jax.tree.map(pick, new, best)
            cost, modes, _ = (np.asarray(a) for a in inspect_all(best))
            history.append(cost.copy())
        return RefineResult(best, cost, c0, np.stack(history, axis=1), modes)

    return refine
