"""The held-out plant suite: four plants of different kinds that no option was chosen on.

Each is defined as a user would define one (``python -m prl_jax.sweep --plant
experiments.heldout.plants:tri``); none is registered in the library. The options of
``prl_jax.options`` were chosen on the tuning plants (fo, mr, spring, ice) only.

* ``tri``     1-D, three regions in a row, a terminal target beyond both interfaces;
* ``plane``   2-D state, 2-D control, the interface is the line x1 + x2 = 1 of the plane
              and the goal lies across it;
* ``furnace`` 1-D, a cost scale about 15x fo's (C* ~ 100) and a state scale in the tens,
              with asymmetric control bounds [0, 10];
* ``jerk``    3-D (position, velocity, acceleration; jerk control), sand beyond p = 1.
"""

import jax.numpy as jnp

from prl_jax import systems


def tri():
    """x0 = 0, reach x = 3 by t_f = 2: road (x < 1, dx = u), mud (1 <= x < 2,
    dx = 0.6 u - 0.3: sluggish, pushed back), ice (x >= 2, dx = 1.5 u + 0.5 (x - 2):
    it slides away). L = u^2 / 2 + (x - 3)^2 / 10, psi = 10 (x - 3)^2, |u| <= 3."""
    system = systems.HybridSystem(
        name="tri", n_x=1, n_u=1, t_f=2.0, dt=0.01,
        guards=(lambda p, x: x[0] < 1.0, lambda p, x: x[0] < 2.0),
        margins=(lambda p, x: 1.0 - x[0], lambda p, x: 2.0 - x[0]),
        vector_fields=(lambda p, x, u: u,
                       lambda p, x, u: 0.6 * u - 0.3,
                       lambda p, x, u: 1.5 * u + 0.5 * (x - 2.0)),
        stage_costs=lambda p, x, u: 0.5 * u @ u + 0.1 * (x[0] - 3.0) ** 2,
        terminal_cost=lambda p, x: 10.0 * (x[0] - 3.0) ** 2,
        region_names=("road", "mud", "ice"), state_names=("x",))
    return system, systems.make_params(x0=[0.0], u_low=-3.0, u_high=3.0)


_GOAL = (1.5, 1.5)


def _to_goal(x):
    return x - jnp.asarray(_GOAL, x.dtype)


def plane():
    """A point in the plane, velocity control u in [-2, 2]^2, from (-1, 0) to the goal
    (1.5, 1.5). Below the line x1 + x2 = 1 it moves freely (dx = u); above it a current
    pushes it down and the control is halved (dx = u / 2 + (0, -0.5)).
    L = |x - goal|^2 / 2 + |u|^2 / 20, psi = 2 |x - goal|^2, t_f = 2."""
    system = systems.HybridSystem(
        name="plane", n_x=2, n_u=2, t_f=2.0, dt=0.01,
        guards=(lambda p, x: x[0] + x[1] < 1.0,),
        margins=(lambda p, x: (1.0 - x[0] - x[1]) / jnp.sqrt(2.0),),
        vector_fields=(lambda p, x, u: u, lambda p, x, u: 0.5 * u - jnp.asarray([0.0, 0.5], x.dtype)),
        stage_costs=lambda p, x, u: 0.5 * jnp.sum(_to_goal(x) ** 2) + 0.05 * u @ u,
        terminal_cost=lambda p, x: 2.0 * jnp.sum(_to_goal(x) ** 2),
        region_names=("free", "current"), state_names=("x1", "x2"))
    return system, systems.make_params(x0=[-1.0, 0.0], u_low=-2.0, u_high=2.0, n_u=2)


def furnace():
    """Heat a charge from 20 to 80 (degrees) in t_f = 2 with a heater u in [0, 10]: below
    the melting point 50, dx = 8 u - 0.5 (x - 20); while melting (x >= 50) the latent heat
    takes half of it, dx = 4 u - 0.5 (x - 20). L = (x - 80)^2 / 20 + u^2 / 2, no terminal
    cost. Costs and states are far from fo's scale (C* ~ 100, x in the tens)."""
    system = systems.HybridSystem(
        name="furnace", n_x=1, n_u=1, t_f=2.0, dt=0.01,
        guards=(lambda p, x: x[0] < 50.0,),
        margins=(lambda p, x: 50.0 - x[0],),
        vector_fields=(lambda p, x, u: 8.0 * u - 0.5 * (x - 20.0),
                       lambda p, x, u: 4.0 * u - 0.5 * (x - 20.0)),
        stage_costs=lambda p, x, u: 0.05 * (x[0] - 80.0) ** 2 + 0.5 * u @ u,
        region_names=("solid", "melting"), state_names=("T",))
    return system, systems.make_params(x0=[20.0], u_low=0.0, u_high=10.0)


def _jerk_field(friction):
    return lambda p, x, u: jnp.stack([x[1], x[2] - friction * x[1], u[0]])


def jerk():
    """x = (p, v, a), jerk control |u| <= 10: p' = v, v' = a - c v, a' = u, with c = 0.2
    on the road (p < 1) and c = 3 in the sand beyond. From rest at 0 to p = 2 by
    t_f = 2.5: L = (p - 2)^2 / 2 + u^2 / 200, psi = v^2 + a^2 / 10."""
    system = systems.HybridSystem(
        name="jerk", n_x=3, n_u=1, t_f=2.5, dt=0.01,
        guards=(lambda p, x: x[0] < 1.0,),
        margins=(lambda p, x: 1.0 - x[0],),
        vector_fields=(_jerk_field(0.2), _jerk_field(3.0)),
        stage_costs=lambda p, x, u: 0.5 * (x[0] - 2.0) ** 2 + 0.005 * u @ u,
        terminal_cost=lambda p, x: x[1] ** 2 + 0.1 * x[2] ** 2,
        region_names=("road", "sand"), state_names=("p", "v", "a"))
    return system, systems.make_params(x0=[0.0, 0.0, 0.0], u_low=-10.0, u_high=10.0)


#: the suite, in table order
PLANTS = {"tri": tri, "plane": plane, "furnace": furnace, "jerk": jerk}
