"""A fixed number of optax L-BFGS steps (zoom line search) as one traced loop."""

import jax
import optax


def minimize(fun, x0, n_iter: int, max_linesearch_steps: int = 20):
    """``n_iter`` L-BFGS steps on the scalar ``fun`` from ``x0``; returns the last iterate.
    ``max_linesearch_steps`` bounds each step's zoom line search (optax's default, 20)."""
    opt = optax.lbfgs(linesearch=optax.scale_by_zoom_linesearch(
        max_linesearch_steps=max_linesearch_steps, initial_guess_strategy="one"))
    value_and_grad = optax.value_and_grad_from_state(fun)

    def step(_, carry):
        x, state = carry
        value, grad = value_and_grad(x, state=state)
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=fun)
        return optax.apply_updates(x, updates), state

    x, _ = jax.lax.fori_loop(0, n_iter, step, (x0, opt.init(x0)))
    return x
