"""benchmarks/dot_floor.py's census of an update's products: the matmuls it times are
the ones a program runs, as often as it runs them, with the FLOPs they do."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import dot_floor  # noqa: E402


def census(fn, *args):
    return dot_floor.products(jax.make_jaxpr(fn)(*args).jaxpr)


def test_a_two_layer_networks_gradient_has_its_five_products_and_their_flops():
    def loss(w1, w2, x):
        return jnp.sum(jnp.tanh(x @ w1) @ w2)
    x, w1, w2 = jnp.ones((8, 3)), jnp.ones((3, 5)), jnp.ones((5, 2))
    found = census(jax.grad(loss, (0, 1)), w1, w2, x)
    # forward x w1, h w2; backward: dW2 = h^T g, dh = g W2^T, dW1 = x^T dh (no input gradient)
    assert sum(found.values()) == 5
    assert sum(p.flops * n for p, n in found.items()) == 2 * (8 * 3 * 5 + 8 * 5 * 2) * 2 + 2 * 8 * 5 * 2


def test_a_scan_body_counts_once_a_step_and_a_batch_dimension_multiplies_the_flops():
    def steps(h, w):
        return jax.lax.scan(lambda h, _: (jnp.einsum("rbi,rij->rbj", h, w), None), h, None, length=7)[0]
    h, w = jnp.ones((4, 6, 5)), jnp.ones((4, 5, 5))
    found = census(steps, h, w)
    (p, n), = found.items()
    assert n == 7 and p.flops == 2 * 4 * 6 * 5 * 5


def test_a_transposed_operand_is_folded_and_a_swapped_product_does_the_same_flops():
    x, y = jnp.ones((3, 8)), jnp.ones((8, 5))
    (p, n), = census(lambda x, y: x.T.T @ y, x, y).items()  # two transposes of x: x itself
    assert (p.lhs, p.rhs, p.dims) == ((3, 8), (8, 5), (((1,), (0,)), ((), ())))
    (q, _), = census(lambda x, y: jnp.einsum("ki,kj->ij", x.T, y), x, y).items()  # (x^T)^T contracted
    assert q.lhs == (3, 8) and q.dims[0] == ((1,), (0,))
    s = p.swapped()
    assert (s.lhs, s.rhs, s.dims) == ((8, 5), (3, 8), (((0,), (1,)), ((), ())))
    assert s.flops == p.flops == 2 * 3 * 8 * 5


def test_a_while_loop_is_refused_by_name():
    def loop(x):
        return jax.lax.while_loop(lambda c: c[0] < 3, lambda c: (c[0] + 1, c[1] @ c[1]), (0, x))[1]
    with pytest.raises(ValueError, match="while loop"):
        census(loop, jnp.ones((2, 2)))
