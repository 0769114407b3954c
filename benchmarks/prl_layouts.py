"""Other layouts of the PRL actor, for the ``prl_layout`` section of ``speed.py``, instead
of n_d + 1 separate MLPs:

- ``StackedPiecewiseActor``: the n_d sub-policies and the selector as one stacked network
  (their first layers as one matmul, the later layers as one batched ``einsum`` over the
  stacked kernels);
- ``WidePiecewiseActor``, one-layer networks only: the n_d + 1 first layers as one wide
  ``networks.dense`` (its weight gradient in YNNPACK, as ``networks.Dense``), the
  sub-policies' one-output heads as one elementwise product and sum, and the selector's
  head as a ``dense``: fewer, larger kernels a step;
- ``WideParamsPiecewiseActor``: the same computation over parameters stored in that wide
  layout (no concatenation of the parameters a step, nor its gradient's split); another
  parameter tree and initialisation, so its outputs differ and only its speed compares.

The first two read the parameter tree of ``prl_jax.networks.PiecewiseActor``: the same
function, to rounding; only the speed differs.
"""

from __future__ import annotations

import re

import flax.linen as nn
import jax
import jax.numpy as jnp

from prl_jax.networks import PiecewiseActor, dense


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


def _heads(h, w, b):
    """The n_d sub-policies' heads over their hidden units h (..., K, hid): (..., K, n_u);
    a one-output head is an elementwise product and sum rather than K matrix-vector products."""
    if w.shape[-1] == 1:
        return jnp.sum(h * w[..., 0], axis=-1, keepdims=True) + b
    return jnp.einsum("...kh,khu->...ku", h, w) + b


class WidePiecewiseActor(PiecewiseActor):
    """``PiecewiseActor`` (one hidden layer) with its n_d + 1 first layers as one wide matmul."""

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        if self.is_initializing():
            return super().__call__(obs, key, temperature)
        if self.a_l != 1:
            raise ValueError(f"WidePiecewiseActor: one hidden layer only, got a_l={self.a_l}")
        params = self.variables["params"]
        nets = [params[f"policy_{k}"] for k in range(self.n_d)] + [params["selector"]]
        w1 = jnp.concatenate([n["Dense_0"]["kernel"] for n in nets], axis=1)  # (d, (K + 1) hid)
        b1 = jnp.concatenate([n["Dense_0"]["bias"] for n in nets])
        h = jax.nn.relu(dense(obs, w1, b1))
        k, hid = self.n_d, self.a_hid
        z = _heads(h[..., :k * hid].reshape(h.shape[:-1] + (k, hid)),
                   jnp.stack([n["Dense_1"]["kernel"] for n in nets[:-1]]),
                   jnp.stack([n["Dense_1"]["bias"] for n in nets[:-1]]))
        logits = dense(h[..., k * hid:], nets[-1]["Dense_1"]["kernel"], nets[-1]["Dense_1"]["bias"])
        return self.combine(z, logits, key, temperature)


class WideParamsPiecewiseActor(PiecewiseActor):
    """``WidePiecewiseActor``'s computation over parameters kept in its wide layout."""

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        if self.a_l != 1:
            raise ValueError(f"WideParamsPiecewiseActor: one hidden layer only, got a_l={self.a_l}")
        k, hid, n_in = self.n_d, self.a_hid, obs.shape[-1]
        init, zeros = nn.initializers.lecun_normal(), nn.initializers.zeros
        w1 = self.param("w1", init, (n_in, (k + 1) * hid))
        b1 = self.param("b1", zeros, ((k + 1) * hid,))
        w2 = self.param("w2", init, (k, hid, self.n_u))
        b2 = self.param("b2", zeros, (k, self.n_u))
        ws = self.param("ws", init, (hid, k))
        bs = self.param("bs", zeros, (k,))
        h = jax.nn.relu(dense(obs, w1, b1))
        z = _heads(h[..., :k * hid].reshape(h.shape[:-1] + (k, hid)), w2, b2)
        return self.combine(z, dense(h[..., k * hid:], ws, bs), key, temperature)


def loop_instructions(hlo_text: str) -> int:
    """Instructions of the largest unfused computation in an optimised HLO module other than
    its entry (a scan's loop body), less the loop's bookkeeping (parameters, tuples and their
    elements): about the kernels a step runs (a fusion is one; a loop inside the step, such
    as JAX's own threefry lowering, is one too)."""
    comps = re.split(r"\n(?=\S)", hlo_text)
    body = max((c for c in comps if not c.startswith(("%fused", "%wrapped", "ENTRY"))), key=len)
    skip = ("parameter(", "get-tuple-element(", " tuple(")
    return sum(1 for line in body.split("\n")[1:] if " = " in line and not any(k in line for k in skip))
