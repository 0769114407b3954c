"""prl_jax.threefry: threefry's CPU lowering without its loop draws the same bits."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prl_jax import threefry


def _draws(key):
    k1, k2 = jax.random.split(key)
    return (jax.random.normal(k1, (3, 5)), jax.random.uniform(k2, (7,)), jax.random.gumbel(key, (2, 4)),
            jax.random.split(key, 3), jax.random.fold_in(key, 11))


def _lowered(fn, *args) -> str:
    return jax.jit(fn).lower(*args).as_text()


@pytest.fixture
def unrolled_lowering(monkeypatch):
    """The unrolled lowering in this test; afterwards the session's own choice again (the
    session keeps JAX's loop, tests/conftest.py, unless PRL_JAX_THREEFRY names one)."""
    from jax._src.interpreters import mlir
    from jax._src.random import threefry2x32 as tf
    before = dict(threefry._state)
    monkeypatch.setenv("PRL_JAX_THREEFRY", "unrolled")
    monkeypatch.setattr(threefry, "_state", {"done": False, "unrolled": False})
    assert threefry.use_unrolled_threefry() is True and threefry.lowering() == "unrolled"
    yield lambda: mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_cpu_lowering_rule, platform="cpu")
    if before["unrolled"]:
        threefry._state.update(done=False)
        threefry.use_unrolled_threefry()
    else:  # JAX's own rule back
        mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_cpu_lowering_rule, platform="cpu")
    monkeypatch.setattr(threefry, "_state", before)


def test_unrolled_lowering_draws_the_bits_of_jaxs_loop_and_the_published_vector(unrolled_lowering):
    use_jaxs_loop = unrolled_lowering
    from jax._src.random import threefry2x32 as tf
    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1, 12345)])
    # a fresh function each time: jit caches what it lowered by the function, not the rule
    got = jax.jit(lambda k: jax.vmap(_draws)(k))(keys)
    text = _lowered(lambda k: _draws(k), keys[0])
    # a constant key: behind the barrier, not folded by XLA at compile time
    text_constant = _lowered(lambda: jax.random.normal(jax.random.PRNGKey(3), (4,)))
    # Threefry-2x32 with 20 rounds, the known-answer vector of Salmon et al. (Random123)
    vector = jax.jit(lambda k, c: jnp.stack(tf.threefry_2x32(k, c)))(
        np.uint32([0x13198A2E, 0x03707344]), np.uint32([0x243F6A88, 0x85A308D3]))
    use_jaxs_loop()  # for the comparison
    want = jax.jit(lambda k: jax.vmap(_draws)(k))(keys)
    text_loop = _lowered(lambda k: _draws(k), keys[0])
    assert "stablehlo.while" in text_loop and "stablehlo.while" not in text
    assert "optimization_barrier" in text_constant
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [int(v) for v in np.asarray(vector).ravel()] == [0xC4923A9C, 0x483DF7A0]


def test_rolled_keeps_jaxs_lowering_and_a_bad_choice_is_named(monkeypatch):
    monkeypatch.setattr(threefry, "_state", {"done": False, "unrolled": False})
    monkeypatch.setattr(threefry, "_internals", lambda: pytest.fail("rolled must not touch JAX's rules"))
    monkeypatch.setenv("PRL_JAX_THREEFRY", "rolled")
    assert threefry.use_unrolled_threefry() is False and threefry.lowering() == "rolled"
    monkeypatch.setattr(threefry, "_state", {"done": False, "unrolled": False})
    monkeypatch.setenv("PRL_JAX_THREEFRY", "fast")
    with pytest.raises(ValueError, match="PRL_JAX_THREEFRY='fast'.*'unrolled'.*'rolled'"):
        threefry.use_unrolled_threefry()


def test_a_jax_without_the_internals_changes_nothing(monkeypatch):
    monkeypatch.setattr(threefry, "_state", {"done": False, "unrolled": False})
    monkeypatch.setattr(threefry, "_internals", lambda: None)
    monkeypatch.delenv("PRL_JAX_THREEFRY", raising=False)
    assert threefry.use_unrolled_threefry() is False and threefry.lowering() == "rolled"
