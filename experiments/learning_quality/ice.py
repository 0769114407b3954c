"""A plant of our own, not in the paper: a cart crossing an ice patch.

x = (p, v). On the road (p <= 0.5 or p >= 1.5) the wheels grip: dv/dt = u - 0.5 v; on
the ice (0.5 < p < 1.5) they barely do: dv/dt = 0.2 u - 0.05 v. The cart starts at rest
at p = 0 and should reach p = 2 soon and stand still there at t_f = 3:
L = (p - 2)^2 / 2 + u^2 / 20, psi = 2 v^2, |u| <= 3. The optimal control accelerates hard
before the ice (where it still grips), coasts across, and brakes on the far road: a
switched problem whose regions the cart must cross in order.

    python -m prl_jax.sweep --plant experiments.learning_quality.ice:plant --options tuned
"""

import jax.numpy as jnp

from prl_jax import systems

ICE = (0.5, 1.5)


def _road(p, x, u):
    return jnp.stack([x[1], u[0] - 0.5 * x[1]])


def _ice(p, x, u):
    return jnp.stack([x[1], 0.2 * u[0] - 0.05 * x[1]])


def plant():
    system = systems.HybridSystem(
        name="ice", n_x=2, n_u=1, t_f=3.0, dt=0.01,
        guards=(lambda p, x: (x[0] > ICE[0]) & (x[0] < ICE[1]),),
        margins=(lambda p, x: jnp.minimum(x[0] - ICE[0], ICE[1] - x[0]),),
        vector_fields=(_ice, _road),
        stage_costs=lambda p, x, u: 0.5 * (x[0] - 2.0) ** 2 + 0.05 * u @ u,
        terminal_cost=lambda p, x: 2.0 * x[1] ** 2,
        region_names=("ice", "road"), state_names=("p", "v"))
    return system, systems.make_params(x0=[0.0, 0.0], u_low=-3.0, u_high=3.0)
