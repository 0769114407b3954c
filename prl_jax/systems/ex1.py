"""Example 1 of the paper (§III-A): non-differentiable optimal control.

dx/dt = 2u for x > 1 (R1), u otherwise (R2); L = (x^2 + u^2)/2, x0 = 2, t_f = 1.
"""

from .core import HybridSystem, make_params
from .fo import _quadratic


def make():
    system = HybridSystem(
        name="ex1", n_x=1, n_u=1, t_f=1.0, dt=0.01,
        guards=(lambda p, x: x[0] > 1.0,), margins=(lambda p, x: x[0] - 1.0,),
        vector_fields=(lambda p, x, u: 2.0 * u,
                       lambda p, x, u: u),
        stage_costs=_quadratic,
        region_names=("R1: x>1", "R2: x<=1"), state_names=("x",))
    return system, make_params(x0=[2.0], u_low=-10.0, u_high=10.0)
