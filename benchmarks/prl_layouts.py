"""Another layout of the PRL actor, for the ``prl_layout`` section of ``speed.py``: the
n_d sub-policies and the selector computed as one stacked network (their first layers
as one matmul, the later layers as one batched ``einsum`` over the stacked kernels)
instead of n_d + 1 separate MLPs. Same parameters, same function (it reads the
parameter tree of ``prl_jax.networks.PiecewiseActor``); only the speed differs.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from prl_jax.networks import PiecewiseActor


def _stacked_dense(layers, x, stacked_input: bool):
    """K Dense layers at once: x (..., d) -> (..., K, h), or (..., K, d) -> (..., K, h)."""
    w = jnp.stack([p["kernel"] for p in layers])  # (K, d, h)
    b = jnp.stack([p["bias"] for p in layers])    # (K, h)
    if stacked_input:
        return jnp.einsum("...kd,kdh->...kh", x, w) + b
    k, d, h = w.shape
    flat = jnp.transpose(w, (1, 0, 2)).reshape(d, k * h)
    return (x @ flat + b.reshape(-1)).reshape(x.shape[:-1] + (k, h))


class StackedPiecewiseActor(PiecewiseActor):
    """``PiecewiseActor`` with its n_d + 1 MLPs evaluated as one stacked network."""

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        if self.is_initializing():  # create the parameters exactly as PiecewiseActor does
            return super().__call__(obs, key, temperature)
        params = self.variables["params"]
        nets = [params[f"policy_{k}"] for k in range(self.n_d)] + [params["selector"]]
        h = jax.nn.relu(_stacked_dense([n["Dense_0"] for n in nets], obs, False))
        for i in range(1, self.a_l):
            h = jax.nn.relu(_stacked_dense([n[f"Dense_{i}"] for n in nets], h, True))
        out = f"Dense_{self.a_l}"
        z = _stacked_dense([n[out] for n in nets[:-1]], h[..., :-1, :], True)  # (..., n_d, n_u)
        logits = h[..., -1, :] @ nets[-1][out]["kernel"] + nets[-1][out]["bias"]
        return self.combine(z, logits, key, temperature)
