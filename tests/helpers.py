"""Shared test fixtures: the single-region linear-quadratic plant, a small config, a
sweep's records read back without their timings, the convergence rule by hand and the
XLA compiles of a block."""

import contextlib
import json

import numpy as np

from prl_jax import systems as S

#: a small, fast training config for tests (fo by default)
SMALL = dict(plant="fo", episodes=20, eval_every=10, a_l=1, a_hid=16, c_l=1, c_hid=32, batch_size=16,
             buffer_size=2000)


def lq_plant(a=1.0, b=1.0, q=1.0, r=1.0, s=0.0, x0=1.0, bound=10.0, t_f=1.0, dt=0.01):
    """One region: dx/dt = a x + b u, L = (q x^2 + r u^2)/2, psi = s x^2 / 2, |u| <= bound.
    Built in JAX's current default float (call it under ``jax.enable_x64`` for float64)."""
    system = S.HybridSystem(
        name="lq", n_x=1, n_u=1, t_f=t_f, dt=dt, guards=(),
        vector_fields=(lambda p, x, u: p.consts["a"] * x + p.consts["b"] * u,),
        stage_costs=lambda p, x, u: 0.5 * (p.consts["q"] * x @ x + p.consts["r"] * u @ u),
        terminal_cost=lambda p, x: 0.5 * p.consts["s"] * x @ x)
    params = S.make_params([x0], -bound, bound, consts=dict(a=a, b=b, q=q, r=r, s=s))
    return system, params


def records(out) -> dict:
    """A sweep's group records in ``out``, by file name, without their timings and where
    their programs came from (the things that differ between two runs of the same work)."""
    strip = lambda r: {k: v for k, v in r.items() if k not in ("compile_s", "run_s", "programs_from")}
    return {p.name: {**strip(r), "runs": [strip(x) for x in r["runs"]]}
            for p in sorted((out / "groups").glob("*.json")) for r in [json.loads(p.read_text())]}


#: a user's Config subclass with fields of its own, and a rule that reads them, as a
#: researcher writes them in a module of their own (``write_user_config(dir)``)
USER_CONFIG = '''
import dataclasses

import jax.numpy as jnp

from prl_jax import config as C
from prl_jax.rules import LearningRule
from prl_jax.rules.ddpg import make as ddpg


@dataclasses.dataclass(frozen=True)
class MyConfig(C.Config):
    huber_delta: float = C.traced(1.0, "a traced field of the user's own")
    label: str = C.static("plain", str, "a static field of the user's own")


def rule(ctx):
    """DDPG that reports the traced field and the static one as metrics."""
    base = ddpg(ctx)

    def update(state, batch, key, hp):
        state, m = base.update(state, batch, key, hp)
        return state, {**m, "delta": hp["huber_delta"], "label_len": jnp.float32(len(ctx.config.label))}

    return base._replace(update=update)


class NotAConfig:
    pass
'''


def write_user_config(directory) -> str:
    """Write ``USER_CONFIG`` as ``my_config.py`` in ``directory``; returns its module name."""
    (directory / "my_config.py").write_text(USER_CONFIG)
    return "my_config"


def stops_by_hand(eval_C, patience, tol, per_block):
    """The convergence rule by hand: the episode at which a run stops learning, -1 if never."""
    best, since = np.inf, 0.0
    for b, c in enumerate(eval_C):
        gained = np.isfinite(c) and c < best and (not np.isfinite(best) or c < best - tol * abs(best))
        best = min(best, c) if np.isfinite(c) else best
        since = 0.0 if gained else since + per_block
        if patience > 0 and since >= patience:
            return (b + 1) * per_block
    return -1


@contextlib.contextmanager
def xla_compiles():
    """The XLA compiles (``jax.monitoring``'s backend-compile events, answered by JAX's
    persistent cache or not) made inside the block, as a list that grows while it runs."""
    import jax
    seen = []
    listen = lambda event, seconds, **kw: seen.append(event) if event.endswith("backend_compile_duration") else None
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
