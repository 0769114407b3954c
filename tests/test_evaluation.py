"""Evaluation metrics of a user's own (``prl_jax.evaluation``): checked keys, the trainer's
evaluations, and the summary column; the sweep's outputs are in test_trackers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

from prl_jax import evaluation, registry, results
from prl_jax.config import Config
from prl_jax.train import make_trainer


def _view():
    params = type("P", (), {"x0": jnp.zeros(1, jnp.float32)})()
    return evaluation.EvalView(None, None, None, None, None, None, params, None, {})


def _metric(out, summary=()):
    fn = lambda view: out
    fn.summary = summary
    return fn


@pytest.mark.parametrize("out,summary,message", [
    ({"C": 1.0}, (), "key 'C' is taken"),
    ({"J": 1.0}, (), "key 'J' is taken"),
    ({"x": jnp.ones(3)}, (), "'x' must be a numeric scalar, got shape (3,)"),
    ([1.0], (), "returned list, need a dict"),
    ({"x": 1.0}, ("y",), "its summary names ['y'], which it does not return"),
])
def test_a_metric_whose_keys_cannot_travel_is_refused_naming_it(out, summary, message):
    with pytest.raises(ValueError) as e:
        evaluation.compute((("mine", _metric(out, summary)),), _view())
    assert "metric 'mine'" in str(e.value) and message in str(e.value)


def test_two_metrics_may_not_share_a_key_and_values_come_back_in_the_plants_float():
    a, b = _metric({"x": 1}), _metric({"x": 2.0})
    got = evaluation.compute((("a", a),), _view())
    assert got == {"x": 1.0} and got["x"].dtype == jnp.float32
    with pytest.raises(ValueError, match="metric 'b': key 'x' is taken"):
        evaluation.compute((("a", a), ("b", b)), _view())


def test_metrics_are_named_in_the_config_and_resolved_through_the_registry():
    registry.register("metric", "test_gap", _metric({"g": 0.5}, ("g",)), overwrite=True)
    config = Config(eval_metrics="test_gap, test_gap")
    assert evaluation.names(config) == ("test_gap", "test_gap") and evaluation.names(Config()) == ()
    assert evaluation.summary_keys(evaluation.resolve(Config(eval_metrics="test_gap"))) == ("g",)
    with pytest.raises(ValueError, match="unknown metric 'nope'"):
        evaluation.resolve(Config(eval_metrics="nope"))


def _traced_evaluations(config, rule=None):
    """The evaluations' keys and shapes, traced (nothing is compiled)."""
    trainer = make_trainer(config, rule=rule)
    key, hp = jax.random.PRNGKey(0), config.hparams()
    state, ev0 = jax.eval_shape(trainer.start, key, hp)
    _, (_, ev) = jax.eval_shape(lambda s: trainer.blocks(s, hp, 0, 1), state)
    return ev0, ev


def test_the_trainers_evaluations_carry_a_metrics_keys_and_a_clash_with_the_rule_is_refused():
    registry.register("metric", "test_ctrl", lambda v: {"u_max": jnp.max(jnp.abs(v.trajectory.controls))},
                      overwrite=True)
    ev0, ev = _traced_evaluations(Config(actor="rl", eval_metrics="test_ctrl", **SMALL))
    assert set(ev0) == {"C", "V_pred", "u_max"} and set(ev) == {"C", "V_pred", "u_max", "stopped"}
    registry.register("metric", "test_clash", lambda v: {"critic_loss": 0.0}, overwrite=True)
    with pytest.raises(ValueError, match=r"key\(s\) \['critic_loss'\] are also metrics of rule 'ddpg'"):
        _traced_evaluations(Config(actor="rl", eval_metrics="test_clash", **SMALL))


def test_summary_shows_a_metrics_summary_keys_as_medians_of_the_final_evaluation(tmp_path):
    def run(seed, value):
        return dict(plant="fo", actor="rl", rule="ddpg", options="paper", temperature=None, seed=seed,
                    setting=dict(a_l=2, a_hid=64, bs=64), train_J=[-5.0, -4.0], diverged=False, final_cost=4.0,
                    final_J=-4.0, best_cost=4.0, optimal_cost=None, critic_bias=None,
                    selector=dict(regions_visited=[0], agreement=None), summary_metrics=["hjb_rms"],
                    eval=dict(episodes=[0, 2], C=[9.0, 4.0], hjb_rms=[100.0, value]))
    runs = results.with_gaps([run(0, 1.0), run(1, 3.0), run(2, 8.0)], {"fo": None})
    results.write_summary(tmp_path, runs, "metrics")
    lines = (tmp_path / "summary.md").read_text().splitlines()
    head = next(line for line in lines if line.startswith("| actor"))
    row = next(line for line in lines if line.startswith("| RL"))
    assert head.split("|")[-2].strip() == "hjb_rms" and row.split("|")[-2].strip() == "3"
    assert "summary keys" in lines[2]
    results.write_summary(tmp_path, [{**r, "summary_metrics": []} for r in runs], "plain")
    assert "hjb_rms" not in (tmp_path / "summary.md").read_text()
    np.testing.assert_equal(results.summary_rows(runs)[0]["metrics"], {"hjb_rms": 3.0})


def test_gaps_are_relative_to_the_optimums_size_and_positive_when_worse_whatever_its_sign():
    def run(seed, cost):
        return dict(plant="p", seed=seed, final_cost=cost, best_cost=cost, diverged=False)
    neg = results.with_gaps([run(0, -0.5), run(1, -0.9)], {"p": -1.0})  # C* < 0: -0.5 is the worse
    assert [r["gap"] for r in neg] == [pytest.approx(0.5), pytest.approx(0.1)]
    assert [r["gap"] for r in results.with_gaps([run(0, 0.3)], {"p": 0.0})] == [None]  # no relative gap
    assert results.with_gaps([run(0, 3.0)], {"p": 2.0})[0]["best_gap"] == pytest.approx(0.5)


def _ddpg_reporting(name):
    """DDPG whose update also reports a metric called ``name``."""
    from prl_jax.rules.ddpg import make as ddpg

    def rule(ctx):
        base = ddpg(ctx)

        def update(state, batch, key, hp):
            state, m = base.update(state, batch, key, hp)
            return state, {**m, name: jnp.float32(0.0)}
        return base._replace(update=update)
    return rule


@pytest.mark.parametrize("name,message", [
    ("train_J", r"rule 'ddpg': its metric 'train_J' is the trainer's own"),
    ("C", r"rule 'ddpg': key\(s\) \['C'\] are the trainer's own"),
])
def test_a_rule_metric_named_like_the_trainers_own_is_refused_naming_the_rule(name, message):
    with pytest.raises(ValueError, match=message):
        _traced_evaluations(Config(actor="rl", **SMALL), rule=_ddpg_reporting(name))


def test_an_unknown_name_of_a_kind_with_nothing_registered_says_how_to_register(monkeypatch):
    # it said "choose from , or give ..." (an empty list)
    monkeypatch.setattr(registry, "_kind", lambda kind: {})
    with pytest.raises(ValueError, match=r"unknown metric 'nope'; none is registered \(prl_jax.registry.register"
                                         r"\('metric', name, obj\)\); give 'package.module:attribute'"):
        registry.resolve("metric", "nope")
