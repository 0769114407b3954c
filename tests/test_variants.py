"""Variants written from the docs alone, outside the package, run from the sweep by
``module:attribute``: a Huber-loss DDPG and a soft-gated actor, each under 30 lines."""

import json

import numpy as np
import pytest

from prl_jax import sweep

HUBER_DDPG = '''
import jax.numpy as jnp
import optax
from prl_jax.rules import ignores
from prl_jax.rules.ddpg import build, pieces


@ignores("target_noise", "target_noise_clip", "alpha_init", "entropy_target", "log_std_init")
def huber_ddpg(ctx):
    """DDPG with the Huber loss (delta 1) in place of the squared error."""
    huber = lambda q, y: jnp.mean(optax.huber_loss(q, y, delta=1.0))
    return build(ctx, pieces(ctx)._replace(critic_loss=huber))
'''

SOFT_GATE = '''
import flax.linen as nn
import jax
import jax.numpy as jnp
from prl_jax.networks import MLP


class SoftGatedActor(nn.Module):
    n_u: int = 1
    n_d: int = 2
    hidden: int = 16

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        experts = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=-2, axis_size=self.n_d)
        z = experts((self.hidden,), self.n_u)(obs)
        gate = jax.nn.softmax(MLP((self.hidden,), self.n_d)(obs[..., :-1]) / temperature)
        return jnp.einsum("...k,...ku->...u", gate, jnp.tanh(z)), jnp.argmax(gate, -1)


def soft_gate(config, system):
    return SoftGatedActor(n_u=system.n_u)
'''


def test_each_variant_is_under_30_lines():
    for source in (HUBER_DDPG, SOFT_GATE):
        assert len([line for line in source.splitlines() if line.strip()]) <= 30


@pytest.mark.slow
def test_a_huber_ddpg_and_a_soft_gated_actor_run_from_the_sweep_by_module_and_attribute(tmp_path, monkeypatch):
    (tmp_path / "huber_rules.py").write_text(HUBER_DDPG)
    (tmp_path / "gated_actors.py").write_text(SOFT_GATE)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "out"
    assert sweep.main(["--actor", "gated_actors:soft_gate", "--rule", "huber_rules:huber_ddpg", "--temperature", "1.0,0.5",
                       "--episodes", "10", "--eval-every", "5", "--setting", "1,8,16", "--c-hid", "16",
                       "--buffer-size", "2000", "--seeds", "2", "--no-reference", "--no-figures", "--quiet",
                       "--out", str(out)]) == 0
    runs = json.loads((out / "results.json").read_text())["runs"]
    # the actor uses T (it declares nothing): both temperatures, stacked in one program
    assert [(r["temperature"], r["seed"]) for r in runs] == [(1.0, 0), (1.0, 1), (0.5, 0), (0.5, 1)]
    assert len({r["group"] for r in runs}) == 1
    assert {(r["actor"], r["rule"], r["n_choices"]) for r in runs} == {("gated_actors:soft_gate", "huber_rules:huber_ddpg", 2)}
    # the records' option set names what the rule ignores only where the set changed them
    assert {r["options"] for r in runs} == {"paper + rule=huber_rules:huber_ddpg"}
    assert all(np.isfinite(r["final_cost"]) and r["eval"]["critic_loss"][-1] > 0 for r in runs)
    # the user's sources are in the group's fingerprint: an edited rule is a new group
    assert all(len(r["fingerprint"].split("+")) == 3 for r in runs)
