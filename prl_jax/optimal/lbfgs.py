"""A fixed number of optax L-BFGS steps (zoom line search) as one traced loop."""

import jax
import optax


def minimize(fun, x0, n_iter: int):
    """``n_iter`` L-BFGS steps on the scalar ``fun`` from ``x0``; returns the last iterate."""
    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(fun)

    def step(_, carry):
        x, state = carry
        value, grad = value_and_grad(x, state=state)
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(x, updates), state

    x, _ = jax.lax.fori_loop(0, n_iter, step, (x0, opt.init(x0)))
    return x
