"""A plant checker in the spirit of Gymnasium's ``check_env``: run a (user's) plant
through jit, vmap and grad on sampled states and controls, and say what breaks."""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import first_line
from .core import HybridSystem, PlantParams, validate_params
from .rollout import rollout


@dataclasses.dataclass
class CheckReport:
    plant: str
    problems: list[str]
    passed: list[str]
    warnings: list[str] = dataclasses.field(default_factory=list)  # e.g. regions never sampled
    regions_sampled: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self):
        head = f"plant {self.plant!r}: " + ("all checks passed" if self.ok
                                            else f"{len(self.problems)} problem(s)")
        if self.regions_sampled:
            head += " (states sampled per region: " + ", ".join(
                f"{k} {v}" for k, v in self.regions_sampled.items()) + ")"
        return "\n".join([head] + [f"  - {p}" for p in self.problems]
                         + [f"  - warning: {w}" for w in self.warnings])


_TRACED_BRANCH = (jax.errors.TracerBoolConversionError, jax.errors.ConcretizationTypeError,
                  jax.errors.TracerArrayConversionError, jax.errors.TracerIntegerConversionError)


def _try(label, fn, problems):
    try:
        return fn()
    except _TRACED_BRANCH as e:
        problems.append(f"{label}: Python branching or conversion on a traced value "
                        f"(use jnp.where / jnp.select instead): {type(e).__name__}")
    except Exception as e:  # noqa: BLE001 -- the point is to report anything
        problems.append(f"{label}: raised {type(e).__name__}: {first_line(e)[:200]}")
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


def _reachable_states(system, params, rng: np.random.Generator, n_rollouts: int) -> np.ndarray:
    """States along rollouts from x0 under random controls: constant at the bounds and in
    between, and piecewise constant random ones (what a policy can reach)."""
    dtype = params.x0.dtype
    lo, hi = np.asarray(params.u_low), np.asarray(params.u_high)
    n, N = n_rollouts, system.n_steps
    const = lo + (hi - lo) * np.linspace(0.0, 1.0, max(n // 2, 2))[:, None]
    levels = rng.uniform(lo, hi, (n - len(const), 8, system.n_u))
    hold = np.repeat(levels, -(-N // 8), axis=1)[:, :N]
    controls = np.concatenate([np.repeat(const[:, None], N, axis=1), hold]).astype(dtype)
    states = jax.jit(jax.vmap(lambda c: rollout(system, params, c).states))(controls)
    states = np.asarray(states).reshape(-1, system.n_x)
    return states[np.all(np.isfinite(states), axis=1)]


def sample_states(system, params, n_samples: int, state_scale: float, seed: int) -> np.ndarray:
    """States to check the plant at: ``n_samples`` Gaussian ones around x0 (a third with
    std ``state_scale``, a sixth 3 times, the rest 10 times as wide) and up to
    ``n_samples // 3`` more along random-control rollouts from x0 -- so that regions away
    from x0 are reached, not only the one x0 is in. Drawn with numpy (JAX's samplers
    would compile a program each, about a second of a check)."""
    dtype = params.x0.dtype
    rng = np.random.default_rng(seed)
    third = max(n_samples // 3, 1)
    scales = np.concatenate([np.full(third, 1.0), np.full(third // 2, 3.0),
                             np.full(n_samples - third - third // 2, 10.0)])[:, None] * state_scale
    near = np.asarray(params.x0) + scales * rng.standard_normal((len(scales), system.n_x))
    along = _reachable_states(system, params, rng, 8)
    pick = rng.choice(len(along), min(third, len(along)), replace=False) if len(along) else np.zeros(0, int)
    return np.concatenate([near, along[pick]]).astype(dtype)


def _step_cost(system, params):
    """One Euler step's cost and where it lands, as one number: what the gradient checks
    differentiate."""
    def step_cost(x, u):
        x_next, _, c = system.euler(params, x, u)
        return c + jnp.sum(x_next) + system.terminal(params, x_next)
    return step_cost


def _all_outputs(system, params, xs, us) -> dict | None:
    """Every function ``check`` judges, at the sampled states and controls, from one
    jitted program: the guards, the region, each region's vector field and stage cost, the
    terminal cost, the margins, one step's gradients and the rollout with u = 0 (a program
    per function takes 1.4-1.6x as long on the paper's plants, ``benchmarks/plant_check.py``).
    None where anything raises: the check then runs each function on its own, to say which."""
    step_cost = _step_cost(system, params)
    margins = system.margins if system.margins is not None and system.mode_fn is None else ()

    def at(x, u):
        out = {f"guard {i}": jnp.asarray(g(params, x)) for i, g in enumerate(system.guards)}
        out["mode"] = system.mode(params, x)
        for i, (f, L) in enumerate(zip(system.vector_fields, system.stage_costs)):
            out[f"field {i}"], out[f"cost {i}"] = f(params, x, u), L(params, x, u)
        out["terminal"] = system.terminal(params, x)
        out.update({f"margin {i}": jnp.asarray(m(params, x)) for i, m in enumerate(margins)})
        out["grad 1"], out["grad 0"] = jax.grad(step_cost, 1)(x, u), jax.grad(step_cost, 0)(x, u)
        return out

    def everything(xs, us):
        out = jax.vmap(at)(xs, us)
        out["rollout"] = rollout(system, params, jnp.zeros((system.n_steps, system.n_u), params.x0.dtype))
        return out

    try:
        return jax.jit(everything)(xs, us)
    except Exception:  # noqa: BLE001 -- each function on its own says what
        return None


def check(system: HybridSystem, params: PlantParams, *, n_samples: int = 96,
          state_scale: float = 1.0, seed: int = 0) -> CheckReport:
    """Sample states (near x0, far from it, and along rollouts; ``sample_states``) and
    controls in the bounds, and check every guard, vector field and cost under
    jit + vmap, their gradients, the margins' signs, and a rollout. The report says how
    many states fell in each region and warns about regions none reached."""
    if not isinstance(system, HybridSystem):
        raise TypeError(f"check: system must be a HybridSystem (systems.make(name)[0]), got {type(system).__name__}")
    if not (isinstance(n_samples, int) and not isinstance(n_samples, bool) and n_samples >= 8):
        raise ValueError(f"check: n_samples must be an int >= 8, got {n_samples!r}")
    if not (isinstance(state_scale, (int, float)) and state_scale > 0):
        raise ValueError(f"check: state_scale must be > 0, got {state_scale!r}")
    problems: list[str] = []
    passed: list[str] = []
    try:
        validate_params(system, params)
    except (ValueError, TypeError) as e:
        return CheckReport(system.name, [str(e)], passed)
    vm = lambda fn: jax.jit(jax.vmap(fn))
    try:
        xs = jnp.asarray(sample_states(system, params, n_samples, state_scale, seed))
    except Exception:  # a plant that cannot even roll out: sample near x0 only
        near = np.random.default_rng(seed).standard_normal((n_samples, system.n_x))
        xs = jnp.asarray(np.asarray(params.x0) + state_scale * near, params.x0.dtype)
    n_samples = len(xs)
    us = jnp.asarray(np.random.default_rng(seed + 1).uniform(
        np.asarray(params.u_low), np.asarray(params.u_high), (n_samples, system.n_u)), params.x0.dtype)
    # every function at once, in one program; where that raises, each on its own (``_try``)
    # says which one and why
    outputs = _all_outputs(system, params, xs, us)

    def evaluate(label, key, fn):
        return outputs[key] if outputs is not None else _try(label, fn, problems)

    for i, g in enumerate(system.guards):
        label = f"guard {i} ({system.region_names[i]})"
        out = evaluate(label, f"guard {i}", lambda: vm(lambda x: jnp.asarray(g(params, x)))(xs))
        if out is not None:
            if out.shape != (n_samples,) or out.dtype != jnp.bool_:
                problems.append(f"{label}: must return one boolean per state, got "
                                f"dtype {out.dtype}, shape {out.shape[1:]} per point")
            else:
                passed.append(label)
    # each region's functions are judged at the sampled states in that region
    try:
        regions = np.asarray(outputs["mode"] if outputs is not None else vm(lambda x: system.mode(params, x))(xs))
    except Exception:  # reported by the mode check below
        regions = None
    counts = ({} if regions is None else
              {name: int(np.sum(regions == i)) for i, name in enumerate(system.region_names)})
    for i, (f, L) in enumerate(zip(system.vector_fields, system.stage_costs)):
        r = system.region_names[i]
        inside = (lambda o: o) if regions is None or system.n_regions == 1 else (lambda o: np.asarray(o)[regions == i])
        out = evaluate(f"vector field {i} ({r})", f"field {i}", lambda: vm(lambda x, u: f(params, x, u))(xs, us))
        if out is not None and _check_output(f"vector field {i} ({r})", inside(out), (system.n_x,), problems):
            passed.append(f"vector field {i}")
        out = evaluate(f"stage cost {i} ({r})", f"cost {i}", lambda: vm(lambda x, u: L(params, x, u))(xs, us))
        if out is not None and _check_output(f"stage cost {i} ({r})", inside(out), (), problems):
            passed.append(f"stage cost {i}")
    out = evaluate("terminal cost", "terminal", lambda: vm(lambda x: system.terminal(params, x))(xs))
    if out is not None and _check_output("terminal cost", out, (), problems):
        passed.append("terminal cost")
    if problems:
        return CheckReport(system.name, problems, passed, [], counts)

    warnings = []
    q = evaluate("mode", "mode", lambda: vm(lambda x: system.mode(params, x))(xs))
    if q is not None:
        q = np.asarray(q)
        if q.min() < 0 or q.max() >= system.n_regions:
            problems.append(f"mode: index out of range [0, {system.n_regions}): got {q.min()}..{q.max()}")
        else:
            passed.append(f"mode (regions hit by samples: {sorted(set(q.tolist()))})")
            missed = [name for name, c in counts.items() if c == 0]
            if missed:
                warnings.append(f"no sampled state fell in region(s) {', '.join(missed)}: their "
                                f"functions were not evaluated there (pass a larger state_scale)")
        one = jax.jit(lambda x: system.mode(params, x))   # unbatched: one program, called per state
        looped = np.array([int(one(x)) for x in xs[:8]])
        if not np.array_equal(looped, q[:8]):
            problems.append("mode: vmapped result differs from a Python loop over the same states")
    if system.margins is not None and system.mode_fn is None:
        for i, (g, m) in enumerate(zip(system.guards, system.margins)):
            held = evaluate(f"margin {i}", f"guard {i}", lambda: np.asarray(vm(lambda x: jnp.asarray(g(params, x)))(xs)))
            val = evaluate(f"margin {i}", f"margin {i}", lambda: np.asarray(vm(lambda x: jnp.asarray(m(params, x)))(xs)))
            if held is None or val is None:
                continue
            clear = np.abs(val) > 1e-6
            bad = clear & ((val > 0) != held.astype(bool))
            if bad.any():
                problems.append(f"margin {i} ({system.region_names[i]}): its sign disagrees with guard {i} "
                                f"at {int(bad.sum())} of {int(clear.sum())} sampled states (margin > 0 "
                                f"must mean the guard holds)")
            else:
                passed.append(f"margin {i} sign")

    step_cost = _step_cost(system, params)
    for arg, name in ((1, "control"), (0, "state")):
        gr = evaluate(f"grad of one step w.r.t. the {name}", f"grad {arg}",
                      lambda: vm(jax.grad(step_cost, argnums=arg))(xs, us))
        if gr is not None:
            if np.all(np.isfinite(np.asarray(gr))):
                passed.append(f"grad w.r.t. {name}")
            else:
                problems.append(f"grad of one step w.r.t. the {name}: non-finite values")

    zeros = jnp.zeros((system.n_steps, system.n_u), params.x0.dtype)
    traj = evaluate("rollout with u = 0", "rollout", lambda: jax.jit(lambda c: rollout(system, params, c))(zeros))
    if traj is not None:
        if np.isfinite(float(traj.cost)) and np.all(np.isfinite(np.asarray(traj.states))):
            passed.append(f"rollout u=0 (C = {float(traj.cost):.6g})")
        else:
            problems.append("rollout with u = 0 from x0: non-finite states or cost")
    return CheckReport(system.name, problems, passed, warnings, counts)


_PASSED: set[str] = set()


@functools.cache
def checker_digest() -> str:
    """A digest of the checker's code (this module, and the rollout and parameter checks it
    runs): a plant remembered as passing is checked again by an edited checker."""
    from ..attributes import digest_files
    here = Path(__file__).parent
    return digest_files([here / "check.py", here / "core.py", here / "rollout.py"])


def require_ok(system: HybridSystem, params: PlantParams, cache_dir: str | None = None) -> list[str]:
    """Run ``check`` once per plant (by fingerprint) and raise a ValueError naming the
    first problem, before a trainer or solver spends compute on a broken plant. A plant
    that passed is remembered for the process and, with ``cache_dir``, on disk (a marker
    file per fingerprint, ``checker_digest`` and JAX version), so later processes skip the
    check. Returns the warnings of a check that ran ([] for a remembered plant)."""
    import jax

    from .fingerprint import fingerprint
    try:
        key = f"{fingerprint(system, params)}-check{checker_digest()}-jax{jax.__version__}"
    except Exception:  # cannot even be traced: let check say why
        key = None
    marker = None if key is None or cache_dir is None else os.path.join(cache_dir, "checked", key)
    if key is not None and (key in _PASSED or (marker is not None and os.path.exists(marker))):
        _PASSED.add(key)
        return []
    report = check(system, params)
    if not report.ok:
        more = f" (and {len(report.problems) - 1} more: run systems.check)" if len(report.problems) > 1 else ""
        raise ValueError(f"plant {system.name!r} failed its check: {report.problems[0]}{more}")
    if key is not None:
        _PASSED.add(key)
        if marker is not None:
            try:
                os.makedirs(os.path.dirname(marker), exist_ok=True)
                open(marker, "w").close()
            except OSError:
                pass
    return list(report.warnings)
