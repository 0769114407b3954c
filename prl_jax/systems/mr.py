"""MR: the four-region linear system of paper §V-A-2 (regions from the authors' code).

dx/dt = A_q x + B u, L = (x'x + u^2)/2, x0 = (-8, -6), t_f = 2. ``consts["A"]`` has
shape (4, 2, 2) and ``consts["B"]`` shape (2,), so both can be changed or vmapped.
"""

import jax.numpy as jnp
import numpy as np

from .core import HybridSystem, make_params
from .fo import _quadratic

A = [[[-1.0, 2.0], [-2.0, -1.0]],
     [[-1.0, -2.0], [1.0, -0.5]],
     [[-0.5, -5.0], [1.0, -0.5]],
     [[-1.0, 0.0], [2.0, -1.0]]]
B = [1.0, 1.0]


def _linear(i):
    return lambda p, x, u: p.consts["A"][i] @ x + p.consts["B"] * u[0]


def make():
    guards = (
        lambda p, x: (x[1] < -5.0) & (x[0] < -5.0),
        lambda p, x: (x[1] >= -5.0) & (x[0] <= -2.0) & (x[0] - x[1] <= 0.0),
        lambda p, x: (x[0] >= -5.0) & (x[0] - x[1] > 0.0) & (x[1] <= -2.0),
    )
    # smooth surrogates (for prl_jax.refine): each guard's conditions as one min of margins
    margins = (
        lambda p, x: jnp.minimum(-5.0 - x[1], -5.0 - x[0]),
        lambda p, x: jnp.minimum(jnp.minimum(x[1] + 5.0, -2.0 - x[0]), x[1] - x[0]),
        lambda p, x: jnp.minimum(jnp.minimum(x[0] + 5.0, x[0] - x[1]), -2.0 - x[1]),
    )
    system = HybridSystem(
        name="mr", n_x=2, n_u=1, t_f=2.0, dt=0.01,
        guards=guards, margins=margins, vector_fields=tuple(_linear(i) for i in range(4)),
        stage_costs=_quadratic,
        region_names=("R1", "R2", "R3", "R4"), state_names=("x1", "x2"))
    params = make_params(x0=[-8.0, -6.0], u_low=-10.0, u_high=10.0,
                         consts={"A": np.asarray(A), "B": np.asarray(B)})
    return system, params
