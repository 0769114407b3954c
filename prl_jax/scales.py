"""Scales of a plant, derived from the plant itself: what "small" means for its states and
its cost, so that options can be given in units that carry from plant to plant.

An absolute option does not carry: an x0 perturbation of 0.25 is a tenth of ``mr``'s
state range and a third of ``spring``'s leg length, and a reward of -1 per step is large
on ``spring`` (C(u = 0) = 0.9) and small on a plant whose costs run in the hundreds. The
scales come from rollouts a user could make before training anything: u = 0, constant
controls across the box and random smooth controls (no optimum, no region labels):

* ``cost_scale``: the lowest cost C among those rollouts -- what a naive controller
  already achieves, an upper bound on C* found without any optimisation;
* ``x_center``, ``x_scale`` (n_x,): the median and a robust spread ((q90 - q10) / 2.56,
  the standard deviation of a normal) of every state coordinate over the cheapest
  quarter of the rollouts (the states a sensible controller visits; the wild random
  ones would overstate them), floored at a tenth of the spread over all rollouts so a
  coordinate that the cheap rollouts leave still does not divide by zero.

``Config.scaled_x0_noise``, ``scaled_obs`` and ``scaled_reward`` use them (training.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .systems import rollout


class PlantScales(NamedTuple):
    x_center: np.ndarray  # (n_x,)
    x_scale: np.ndarray   # (n_x,) > 0
    cost_scale: float     # > 0


def probe_controls(system, params, n_random: int = 24, seed: int = 0) -> np.ndarray:
    """(B, N, n_u) controls: u = 0 clipped to the box, 5 constants across the box, and
    ``n_random`` smooth random ones (a few cosine modes through a tanh into the box)."""
    lo, hi = np.asarray(params.u_low, np.float64), np.asarray(params.u_high, np.float64)
    n, n_u = system.n_steps, system.n_u
    out = [np.broadcast_to(np.clip(0.0, lo, hi), (n, n_u))]
    out += [np.broadcast_to(lo + f * (hi - lo), (n, n_u)) for f in (0.1, 0.3, 0.5, 0.7, 0.9)]
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)[:, None]
    for _ in range(n_random):
        a = rng.normal(size=(4, n_u))
        wave = sum(a[j] * np.cos(np.pi * j * t) for j in range(4))
        out.append(lo + (np.tanh(wave) + 1.0) / 2.0 * (hi - lo))
    return np.stack(out)


def plant_scales(system, params, n_random: int = 24, seed: int = 0) -> PlantScales:
    """The plant's state and cost scales from u = 0, constant and random smooth rollouts.
    Deterministic (``seed``); rollouts that leave the float range are left out."""
    controls = probe_controls(system, params, n_random, seed)
    dtype = np.asarray(params.x0).dtype
    with jax.default_device(jax.devices("cpu")[0]):
        states, costs = jax.jit(jax.vmap(lambda u: (lambda tr: (tr.states, tr.cost))(
            rollout(system, params, u))))(jnp.asarray(controls, dtype))
    states, costs = np.asarray(states, np.float64), np.asarray(costs, np.float64)
    ok = np.isfinite(costs) & np.all(np.isfinite(states), axis=(1, 2))
    if not ok.any():
        raise ValueError(f"plant {system.name!r}: every probe rollout left the float range, "
                         f"so its scales cannot be derived")
    states, costs = states[ok], costs[ok]
    cheap = np.argsort(costs)[:max(3, len(costs) // 4)]
    spread = lambda xs: (lambda q: (q[2] - q[0]) / 2.56)(np.quantile(xs, [0.1, 0.5, 0.9], axis=0))
    xs = states[cheap].reshape(-1, system.n_x)
    floor = np.maximum(0.1 * spread(states.reshape(-1, system.n_x)),
                       1e-3 * (1.0 + np.max(np.abs(np.asarray(params.x0, np.float64)))))
    x_scale = np.maximum(spread(xs), floor)
    cost_scale = max(abs(float(np.min(costs))), 1e-6)
    return PlantScales(x_center=np.median(xs, axis=0).astype(dtype), x_scale=x_scale.astype(dtype),
                       cost_scale=cost_scale)
