"""FO: the first-order switched system of paper §V-A-1 (= Example 2).

dx/dt = 2x + u for x > 1 (R1), -x + u otherwise (R2); L = (x^2 + u^2)/2, x0 = 2, t_f = 1.
"""

from .core import HybridSystem, make_params


def _quadratic(params, x, u):
    return 0.5 * (x @ x + u @ u)


def make():
    system = HybridSystem(
        name="fo", n_x=1, n_u=1, t_f=1.0, dt=0.01,
        guards=(lambda p, x: x[0] > 1.0,), margins=(lambda p, x: x[0] - 1.0,),
        vector_fields=(lambda p, x, u: 2.0 * x + u,
                       lambda p, x, u: -x + u),
        stage_costs=_quadratic,
        region_names=("R1: x>1", "R2: x<=1"), state_names=("x",))
    return system, make_params(x0=[2.0], u_low=-10.0, u_high=10.0)
