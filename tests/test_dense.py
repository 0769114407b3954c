"""networks.Dense: flax's Dense, with the weight gradient over a row-major copy of x^T --
the same parameters and function, and the same derivatives in every mode."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prl_jax import networks
from prl_jax.networks import MLP, Dense, dense


class FlaxMLP(nn.Module):
    """networks.MLP written with flax.linen.Dense: the reference."""

    hidden: tuple
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = nn.initializers.variance_scaling(1.0, "fan_in", "truncated_normal")
        return nn.Dense(self.out, kernel_init=init)(x)


def close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize("shape", [(16, 3), (2, 8, 3), (3,)], ids=["batch", "two batch axes", "one input"])
@pytest.mark.parametrize("out", [1, 4])
def test_mlp_has_flax_dense_parameters_outputs_and_gradients(shape, out):
    x = jax.random.normal(jax.random.PRNGKey(0), shape)
    ours, ref = MLP((8,), out), FlaxMLP((8,), out)
    params = ours.init(jax.random.PRNGKey(1), x)
    # the same names, shapes and initial values: parameters saved by either load in the other
    jax.tree.map(np.testing.assert_array_equal, params, ref.init(jax.random.PRNGKey(1), x))
    np.testing.assert_array_equal(ours.apply(params, x), ref.apply(params, x))
    loss = lambda m: lambda p, x: jnp.sum(jnp.tanh(m.apply(p, x)) ** 2)
    grad = lambda m: jax.jit(jax.grad(loss(m), (0, 1)))   # one program: eager autodiff compiles op by op
    close(grad(ours)(params, x), grad(ref)(params, x))


def test_dense_derivatives_in_every_mode_equal_autodiffs():
    """grad, jacfwd and the hessian of ``dense``, each argument alone and all together, and
    under vmap (the trainer's runs axis) equal to a loop. (Each jitted: eager autodiff
    compiles op by op, 3-4x the time.)"""
    k = jax.random.split(jax.random.PRNGKey(2), 3)
    x, w, b = jax.random.normal(k[0], (12, 3)), jax.random.normal(k[1], (3, 5)), jax.random.normal(k[2], (5,))
    ours = lambda x, w, b: jnp.sum(jnp.sin(dense(x, w, b)) ** 2)
    ref = lambda x, w, b: jnp.sum(jnp.sin(x @ w + b) ** 2)
    for mode in (jax.grad, jax.jacfwd):
        for argnums in ((0,), (1,), (2,), (0, 1, 2)):
            close(jax.jit(mode(ours, argnums))(x, w, b), jax.jit(mode(ref, argnums))(x, w, b))
    for argnums in (0, 1):
        close(jax.jit(jax.hessian(ours, argnums))(x[:4], w, b), jax.jit(jax.hessian(ref, argnums))(x[:4], w, b))
    xs, ws = jnp.stack([x, 2 * x, -x]), jnp.stack([w, w + 1, w])
    gw = jax.jit(jax.grad(ours, 1))
    vmapped = jax.jit(jax.vmap(gw, (0, 0, None)))(xs, ws, b)
    close(vmapped, jnp.stack([gw(xs[i], ws[i], b) for i in range(3)]))
    close(vmapped, jax.jit(jax.vmap(jax.grad(ref, 1), (0, 0, None)))(xs, ws, b))


def copies(fn, *args) -> int:
    """The copies of x^T (their optimisation barriers) in ``fn``'s lowered program."""
    return jax.jit(fn).lower(*args).as_text().count("optimization_barrier")


def test_the_copy_of_x_is_made_only_for_a_weight_gradient():
    """A symbolic-zero tangent adds no term: the gradient w.r.t. the inputs alone (an actor
    step through the critic) makes no copy of x^T; the weight gradient makes one."""
    x, w, b = jnp.ones((8, 3)), jnp.ones((3, 4)), jnp.ones(4)
    f = lambda x, w, b: jnp.sum(dense(x, w, b) ** 2)
    assert copies(jax.grad(f, 0), x, w, b) == 0 and copies(jax.grad(f, 2), x, w, b) == 0
    assert copies(jax.grad(f, 1), x, w, b) == 1 and copies(jax.grad(f, (0, 1, 2)), x, w, b) == 1


def copies_in_weight_gradient(features: int, fan_in: int) -> int:
    x = jnp.ones((8, fan_in))
    layer = Dense(features)
    return copies(jax.grad(lambda p: jnp.sum(layer.apply(p, x) ** 2)), layer.init(jax.random.PRNGKey(0), x))


def test_dense_is_what_mlp_uses_and_takes_its_gradient_only_where_it_was_measured_faster():
    assert networks.Dense is Dense and issubclass(Dense, nn.Dense)
    assert copies_in_weight_gradient(4, 3) == 1                                     # a 64-unit network's layers
    assert copies_in_weight_gradient(networks.COPY_WIDTH, networks.COPY_WIDTH) == 1
    assert copies_in_weight_gradient(1, 64) == 0                                    # a vector gradient: as emitted
    assert copies_in_weight_gradient(networks.COPY_WIDTH + 1, 3) == 0               # wider layers: nn.Dense's
    assert copies_in_weight_gradient(4, networks.COPY_WIDTH + 1) == 0
