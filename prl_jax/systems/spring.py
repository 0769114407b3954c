"""Spring: the actuated spring-mass hopper of paper §V-A-3.

x = (z, dz, L, dL); flight (z - L > 0): ddz = -g; stance: ddz = F/m - g with
F = K (L - z) + D (dL - dz); the leg length is driven by dL' = u. Cost
int u^2 dt + (z(t_f) - z(0))^2 + dz(t_f)^2, t_f = 1.8. Constants K = 10, D = 0.1, g = 9.8
and m = 0.1 (the paper gives no mass; 0.1 is that of the authors' earlier hopper code and
gives a physical hop: static compression mg/K ~ 0.1) live in ``params.consts``.
"""

import jax.numpy as jnp

from .core import HybridSystem, make_params


def _flight(p, x, u):
    return jnp.stack([x[1], -p.consts["g"] + 0.0 * x[0], x[3], u[0]])


def _stance(p, x, u):
    c = p.consts
    force = c["K"] * (x[2] - x[0]) + c["D"] * (x[3] - x[1])
    return jnp.stack([x[1], force / c["m"] - c["g"], x[3], u[0]])


def _effort(p, x, u):
    return u @ u


def _landing_error(p, x):
    return (x[0] - p.x0[0]) ** 2 + x[1] ** 2


def make():
    system = HybridSystem(
        name="spring", n_x=4, n_u=1, t_f=1.8, dt=0.01,
        guards=(lambda p, x: x[0] - x[2] > 0.0,), margins=(lambda p, x: x[0] - x[2],),
        vector_fields=(_flight, _stance), stage_costs=_effort,
        terminal_cost=_landing_error,
        region_names=("flight", "stance"), state_names=("z", "dz", "L", "dL"))
    params = make_params(x0=[1.0, 0.0, 0.75, 0.0], u_low=-10.0, u_high=10.0,
                         consts={"K": 10.0, "D": 0.1, "g": 9.8, "m": 0.1})
    return system, params
