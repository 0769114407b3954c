"""A plant checker in the spirit of Gymnasium's ``check_env``: run a (user's) plant
through jit, vmap and grad on sampled states and controls, and say what breaks."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .core import HybridSystem, PlantParams, validate_params
from .rollout import rollout


@dataclasses.dataclass
class CheckReport:
    plant: str
    problems: list[str]
    passed: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self):
        head = f"plant {self.plant!r}: " + ("all checks passed" if self.ok
                                            else f"{len(self.problems)} problem(s)")
        return "\n".join([head] + [f"  - {p}" for p in self.problems])


_TRACED_BRANCH = (jax.errors.TracerBoolConversionError, jax.errors.ConcretizationTypeError,
                  jax.errors.TracerArrayConversionError, jax.errors.TracerIntegerConversionError)


def _try(label, fn, problems):
    try:
        return fn()
    except _TRACED_BRANCH as e:
        problems.append(f"{label}: Python branching or conversion on a traced value "
                        f"(use jnp.where / jnp.select instead): {type(e).__name__}")
    except Exception as e:  # noqa: BLE001 -- the point is to report anything
        problems.append(f"{label}: raised {type(e).__name__}: {str(e).splitlines()[0][:200]}")
    return None


def _check_output(label, out, shape, problems):
    out = np.asarray(out)
    if out.shape[1:] != shape:
        problems.append(f"{label}: returns shape {out.shape[1:]} per point, expected {shape}")
        return False
    if not np.issubdtype(out.dtype, np.floating):
        problems.append(f"{label}: returns dtype {out.dtype}, expected a float")
        return False
    if not np.all(np.isfinite(out)):
        problems.append(f"{label}: non-finite output at {int(np.sum(~np.isfinite(out)))} "
                        f"of {out.size} sampled values")
        return False
    return True


def check(system: HybridSystem, params: PlantParams, *, n_samples: int = 64,
          state_scale: float = 1.0, seed: int = 0) -> CheckReport:
    """Sample states around x0 (std ``state_scale``) and controls in the bounds, and check
    every guard, vector field and cost under jit + vmap, their gradients, and a rollout."""
    problems: list[str] = []
    passed: list[str] = []
    try:
        validate_params(system, params)
    except (ValueError, TypeError) as e:
        return CheckReport(system.name, [str(e)], passed)
    kx, ku = jax.random.split(jax.random.PRNGKey(seed))
    xs = params.x0 + state_scale * jax.random.normal(kx, (n_samples, system.n_x), params.x0.dtype)
    us = jax.random.uniform(ku, (n_samples, system.n_u), params.x0.dtype,
                            params.u_low, params.u_high)
    vm = lambda fn: jax.jit(jax.vmap(fn))

    for i, g in enumerate(system.guards):
        label = f"guard {i} ({system.region_names[i]})"
        out = _try(label, lambda: vm(lambda x: jnp.asarray(g(params, x)))(xs), problems)
        if out is not None:
            if out.shape != (n_samples,) or out.dtype != jnp.bool_:
                problems.append(f"{label}: must return one boolean per state, got "
                                f"dtype {out.dtype}, shape {out.shape[1:]} per point")
            else:
                passed.append(label)
    for i, (f, L) in enumerate(zip(system.vector_fields, system.stage_costs)):
        r = system.region_names[i]
        out = _try(f"vector field {i} ({r})", lambda: vm(lambda x, u: f(params, x, u))(xs, us), problems)
        if out is not None and _check_output(f"vector field {i} ({r})", out, (system.n_x,), problems):
            passed.append(f"vector field {i}")
        out = _try(f"stage cost {i} ({r})", lambda: vm(lambda x, u: L(params, x, u))(xs, us), problems)
        if out is not None and _check_output(f"stage cost {i} ({r})", out, (), problems):
            passed.append(f"stage cost {i}")
    out = _try("terminal cost", lambda: vm(lambda x: system.terminal(params, x))(xs), problems)
    if out is not None and _check_output("terminal cost", out, (), problems):
        passed.append("terminal cost")
    if problems:
        return CheckReport(system.name, problems, passed)

    q = _try("mode", lambda: vm(lambda x: system.mode(params, x))(xs), problems)
    if q is not None:
        q = np.asarray(q)
        if q.min() < 0 or q.max() >= system.n_regions:
            problems.append(f"mode: index out of range [0, {system.n_regions}): got {q.min()}..{q.max()}")
        else:
            passed.append(f"mode (regions hit by samples: {sorted(set(q.tolist()))})")
        looped = np.array([int(system.mode(params, x)) for x in xs[:8]])
        if not np.array_equal(looped, q[:8]):
            problems.append("mode: vmapped result differs from a Python loop over the same states")

    def step_cost(x, u):
        x_next, _, c = system.euler(params, x, u)
        return c + jnp.sum(x_next) + system.terminal(params, x_next)

    for arg, name in ((1, "control"), (0, "state")):
        gr = _try(f"grad of one step w.r.t. the {name}",
                  lambda: vm(jax.grad(step_cost, argnums=arg))(xs, us), problems)
        if gr is not None:
            if np.all(np.isfinite(np.asarray(gr))):
                passed.append(f"grad w.r.t. {name}")
            else:
                problems.append(f"grad of one step w.r.t. the {name}: non-finite values")

    zeros = jnp.zeros((system.n_steps, system.n_u), params.x0.dtype)
    traj = _try("rollout with u = 0", lambda: jax.jit(lambda c: rollout(system, params, c))(zeros),
                problems)
    if traj is not None:
        if np.isfinite(float(traj.cost)) and np.all(np.isfinite(np.asarray(traj.states))):
            passed.append(f"rollout u=0 (C = {float(traj.cost):.6g})")
        else:
            problems.append("rollout with u = 0 from x0: non-finite states or cost")
    return CheckReport(system.name, problems, passed)
