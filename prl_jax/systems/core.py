"""State-dependent switched systems as data plus pure functions (paper eq. 1-4).

A plant is split the gymnax way into
  * ``HybridSystem`` -- static structure: dimensions, horizon, and the per-region
    functions (guards, vector fields, stage costs, terminal cost);
  * ``PlantParams`` -- a pytree of traced numbers (x0, bounds, constants) that can be
    changed, batched and ``vmap``-ed without recompiling.

The active region ``q(x)`` is the first guard that holds (so ties on an interface go
to the region named first); ``f``/``L`` evaluate every region and pick one with
``jnp.select`` (eq. 3-4), so nothing branches in Python on traced values and
everything stays jit-, vmap- and grad-able.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from . import env

Array = jax.Array
Guard = Callable[["PlantParams", Array], Array]
VectorField = Callable[["PlantParams", Array, Array], Array]
StageCost = Callable[["PlantParams", Array, Array], Array]
TerminalCost = Callable[["PlantParams", Array], Array]


@struct.dataclass
class PlantParams:
    """Traced parameters of a plant.

    x0: initial state (n_x,); u_low/u_high: control bounds (n_u,);
    x0_noise: std of a Gaussian perturbation of x0 at ``reset`` (0 = always x0);
    consts: any pytree of plant constants (matrices, stiffness, mass, ...).
    """

    x0: Array
    u_low: Array
    u_high: Array
    consts: Any = struct.field(default_factory=dict)
    x0_noise: Array | float = 0.0


def _zero_terminal(params, x):
    return jnp.zeros((), x.dtype)


@dataclasses.dataclass(frozen=True, eq=False)
class HybridSystem:
    """Static structure of a switched plant.

    guards: one boolean function per region, or one fewer (the last region is then
        "everything else"); region i is active where guard i holds and no earlier one.
    mode_fn: instead of guards, ``mode_fn(params, x)`` returning either the boolean
        masks (n_regions,) (first true wins, none true -> last region) or the index.
    vector_fields: ``f_i(params, x, u) -> dx/dt`` per region.
    stage_costs: ``L_i(params, x, u) -> scalar`` per region, or one shared function.
    terminal_cost: ``psi(params, x) -> scalar``.
    t_f, dt: horizon and Euler step (static: they fix the number of steps N).
    margins: optional smooth surrogates of the guards, ``m_i(params, x) -> scalar`` with
        m_i > 0 where guard i holds (a signed distance-like margin), one per guard (or
        per region but the last). Only the model-based refinement (``prl_jax.refine``)
        uses them, to keep states inside a region; the switching itself, ties included,
        is always the guards'.
    """

    name: str
    n_x: int
    n_u: int
    guards: tuple[Guard, ...]
    vector_fields: tuple[VectorField, ...]
    stage_costs: tuple[StageCost, ...] | StageCost
    terminal_cost: TerminalCost = _zero_terminal
    t_f: float = 1.0
    dt: float = 0.01
    region_names: tuple[str, ...] | None = None
    state_names: tuple[str, ...] | None = None
    mode_fn: Callable[[PlantParams, Array], Array] | None = None
    margins: tuple[Callable[[PlantParams, Array], Array], ...] | None = None

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise TypeError(f"HybridSystem: name must be a str, got {self.name!r}")
        for what in ("vector_fields", "guards"):
            value = getattr(self, what)
            if not isinstance(value, (tuple, list)):
                raise TypeError(f"plant {self.name!r}: {what} must be a tuple of functions, got "
                                f"{type(value).__name__}")
        fields = tuple(self.vector_fields)
        object.__setattr__(self, "vector_fields", fields)
        object.__setattr__(self, "guards", tuple(self.guards))
        m = len(fields)
        if m < 1:
            raise ValueError(f"plant {self.name!r}: needs at least one vector field")
        if self.mode_fn is not None:
            if self.guards:
                raise ValueError(f"plant {self.name!r}: give guards or mode_fn, not both")
        elif len(self.guards) not in (m, m - 1):
            raise ValueError(
                f"plant {self.name!r}: {len(self.guards)} guards for {m} regions; give one "
                f"guard per region, or {m - 1} (the last region is then 'else')")
        costs = self.stage_costs
        costs = tuple(costs) if isinstance(costs, (tuple, list)) else (costs,) * m
        if len(costs) != m:
            raise ValueError(f"plant {self.name!r}: {len(costs)} stage costs for {m} regions")
        object.__setattr__(self, "stage_costs", costs)
        if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in (self.n_x, self.n_u)):
            raise ValueError(f"plant {self.name!r}: n_x and n_u must be positive ints, "
                             f"got n_x={self.n_x!r}, n_u={self.n_u!r}")
        for what in ("dt", "t_f"):
            value = getattr(self, what)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"plant {self.name!r}: {what} must be a number, got {value!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"plant {self.name!r}: dt must be > 0, got dt={self.dt!r}")
        if not (math.isfinite(self.t_f) and self.t_f > 0):
            raise ValueError(f"plant {self.name!r}: t_f must be > 0, got t_f={self.t_f!r}")
        ratio = self.t_f / self.dt
        if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio):
            raise ValueError(f"plant {self.name!r}: t_f={self.t_f} is not a multiple of "
                             f"dt={self.dt} (t_f/dt = {ratio:.6g})")
        if self.margins is not None:
            object.__setattr__(self, "margins", tuple(self.margins))
            if len(self.margins) not in (m, m - 1):
                raise ValueError(f"plant {self.name!r}: {len(self.margins)} margins for {m} regions; "
                                 f"give one per guard ({m - 1} or {m})")
        for what, fns in (("vector_fields", fields), ("guards", self.guards), ("stage_costs", costs)):
            bad = [i for i, fn in enumerate(fns) if not callable(fn)]
            if bad:
                raise TypeError(f"plant {self.name!r}: {what}[{bad[0]}] is not a function, got "
                                f"{type(fns[bad[0]]).__name__}")
        if isinstance(self.region_names, str):
            raise TypeError(f"plant {self.name!r}: region_names must be a tuple of names, got the string "
                            f"{self.region_names!r}")
        names = self.region_names or tuple(f"R{i + 1}" for i in range(m))
        if len(names) != m:
            raise ValueError(f"plant {self.name!r}: {len(names)} region names for {m} regions")
        object.__setattr__(self, "region_names", tuple(names))

    # -- structure ---------------------------------------------------------------
    @property
    def n_regions(self) -> int:
        return len(self.vector_fields)

    @property
    def n_steps(self) -> int:
        """N = round(t_f / dt)."""
        return int(round(self.t_f / self.dt))

    @property
    def obs_dim(self) -> int:
        """Observation (x, t)."""
        return self.n_x + 1

    def replace(self, **changes) -> HybridSystem:
        """A copy with some fields changed (e.g. ``dt=0.001``); validated again."""
        return dataclasses.replace(self, **changes)

    # -- pure functions of (params, x, u) ------------------------------------------
    def mode(self, params: PlantParams, x: Array) -> Array:
        """Index (from 0, in declaration order) of the active region q(x)."""
        if self.mode_fn is None:
            masks = [jnp.asarray(g(params, x), bool) for g in self.guards]
        else:
            out = jnp.asarray(self.mode_fn(params, x))
            if out.dtype != jnp.bool_:
                if out.shape != () or not jnp.issubdtype(out.dtype, jnp.integer):
                    raise ValueError(f"plant {self.name!r}: mode_fn returned {out.dtype} of shape {out.shape}; "
                                     f"return an integer index (a scalar) or ({self.n_regions},) boolean masks")
                return out.astype(jnp.int32)
            if out.shape != (self.n_regions,):
                raise ValueError(f"plant {self.name!r}: mode_fn returned masks of shape "
                                 f"{out.shape}, expected ({self.n_regions},)")
            masks = list(out)
        if not masks:  # a single region
            return jnp.zeros((), jnp.int32)
        return jnp.select(masks, list(range(len(masks))),
                          default=self.n_regions - 1).astype(jnp.int32)

    def masks(self, params: PlantParams, x: Array) -> Array:
        """One-hot region indicator 1_{x in R_i} of eq. (3), shape (n_regions,)."""
        return jax.nn.one_hot(self.mode(params, x), self.n_regions, dtype=bool)

    def _select(self, fns, q, *args):
        outs = [jnp.asarray(fn(*args)) for fn in fns]
        if len(outs) == 1:
            return outs[0]
        return jnp.select([q == i for i in range(len(outs))], outs)

    def f(self, params: PlantParams, x: Array, u: Array, q: Array | None = None) -> Array:
        """Switched vector field f_{q(x)}(x, u) (eq. 3); ``q`` overrides the region."""
        q = self.mode(params, x) if q is None else q
        return self._select(self.vector_fields, q, params, x, u)

    def stage_cost(self, params: PlantParams, x: Array, u: Array,
                   q: Array | None = None) -> Array:
        """Switched stage cost L_{q(x)}(x, u) (eq. 4)."""
        q = self.mode(params, x) if q is None else q
        return self._select(self.stage_costs, q, params, x, u)

    def terminal(self, params: PlantParams, x: Array) -> Array:
        """Terminal cost psi(x)."""
        return jnp.asarray(self.terminal_cost(params, x))

    def clip(self, params: PlantParams, u: Array) -> Array:
        """Project a control onto the box [u_low, u_high]."""
        return jnp.clip(u, params.u_low, params.u_high)

    def euler(self, params: PlantParams, x: Array, u: Array) -> tuple[Array, Array, Array]:
        """One forward-Euler step x + f_q(x, u) dt with q decided before the step.

        Returns (x_next, q, stage cost L_q(x, u) * dt). ``u`` is used as given;
        callers clip it to the bounds.
        """
        q = self.mode(params, x)
        x_next = x + self.f(params, x, u, q) * self.dt
        return x_next, q, self.stage_cost(params, x, u, q) * self.dt

    # -- gymnax-style environment (see env.py) -------------------------------------
    def reset(self, key: Array, params: PlantParams):
        return env.reset(self, key, params)

    def step(self, key: Array, state, action: Array, params: PlantParams):
        return env.step(self, key, state, action, params)

    def __repr__(self):
        return (f"HybridSystem({self.name!r}, n_x={self.n_x}, n_u={self.n_u}, "
                f"regions={self.region_names}, t_f={self.t_f}, dt={self.dt})")


def make_params(x0: Sequence[float], u_low: Sequence[float] | float,
                u_high: Sequence[float] | float, consts: Any = None,
                x0_noise: float = 0.0, n_u: int = 1) -> PlantParams:
    """Build ``PlantParams`` from plain numbers, in JAX's default float dtype.

    The leaves are numpy arrays (JAX takes them as they are): making a plant does not
    start JAX's backend, so it does not fix the CPU device count (``prl_jax.devices``)."""
    dtype = jax.dtypes.canonicalize_dtype(np.float64)
    as_vec = lambda v, n: np.broadcast_to(np.asarray(v, dtype), (n,)).copy()
    consts = jax.tree.map(lambda c: np.asarray(c, dtype), consts or {})
    x0 = np.atleast_1d(np.asarray(x0, dtype))
    return PlantParams(x0=x0, u_low=as_vec(u_low, n_u), u_high=as_vec(u_high, n_u),
                       consts=consts, x0_noise=np.asarray(x0_noise, dtype))


def validate_params(system: HybridSystem, params: PlantParams) -> PlantParams:
    """Check shapes and finiteness of concrete parameters; raise a ValueError that says what."""
    if not isinstance(params, PlantParams):
        raise TypeError(f"plant {system.name!r}: params must be PlantParams, got {type(params).__name__}")
    x0 = np.asarray(params.x0)
    for nm, a in (("x0", x0), ("u_low", np.asarray(params.u_low)), ("u_high", np.asarray(params.u_high))):
        if not np.issubdtype(a.dtype, np.floating):
            raise ValueError(f"plant {system.name!r}: {nm} must be a float array, got dtype {a.dtype} "
                             f"(write 2.0, not 2)")
    if x0.shape != (system.n_x,):
        raise ValueError(f"plant {system.name!r}: x0 has shape {x0.shape}, expected ({system.n_x},)")
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"plant {system.name!r}: x0 is not finite: {x0.tolist()}")
    lo, hi = np.asarray(params.u_low), np.asarray(params.u_high)
    for nm, b in (("u_low", lo), ("u_high", hi)):
        if b.shape != (system.n_u,):
            raise ValueError(f"plant {system.name!r}: {nm} has shape {b.shape}, expected ({system.n_u},)")
        if not np.all(np.isfinite(b)):
            raise ValueError(f"plant {system.name!r}: {nm} is not finite: {b.tolist()}")
    if not np.all(lo < hi):
        raise ValueError(f"plant {system.name!r}: need u_low < u_high, got {lo.tolist()} and {hi.tolist()}")
    noise = np.asarray(params.x0_noise)
    if noise.shape not in ((), (system.n_x,)) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
        raise ValueError(f"plant {system.name!r}: x0_noise must be finite and >= 0, a scalar or ({system.n_x},), "
                         f"got {noise.tolist()}")
    for path, leaf in jax.tree_util.tree_leaves_with_path(params.consts):
        if not np.all(np.isfinite(np.asarray(leaf))):
            raise ValueError(f"plant {system.name!r}: constant {jax.tree_util.keystr(path)} is not finite")
    return params
