"""Config: one declaration per field (static or traced), and everything derived from it."""

import dataclasses
import math

import numpy as np
import pytest

from prl_jax import options, presets, sweep
from prl_jax.config import Config, stack_hparams


def test_hparams_are_exactly_the_traced_fields():
    traced = {f.name for f in Config.fields_of("traced")}
    static = {f.name for f in Config.fields_of("static")}
    assert traced and static and not traced & static
    assert traced | static == {f.name for f in dataclasses.fields(Config)}
    hp = Config(sigma=0.3).hparams()
    assert set(hp) == traced and float(hp["sigma"]) == pytest.approx(0.3)
    assert all(isinstance(v, np.ndarray) and v.shape == () and v.dtype == np.float32 for v in hp.values())


def test_static_key_ignores_traced_fields_and_stacking_checks_it():
    a = Config()
    assert a.static_key() == a.replace(sigma=0.5, temperature=1.0, actor_lr_decay=0.5).static_key()
    assert a.static_key() != a.replace(n_step=10).static_key()
    grid = stack_hparams([a, a.replace(sigma=0.5)])
    np.testing.assert_allclose(grid["sigma"], [0.05, 0.5])
    with pytest.raises(ValueError, match="differ in static fields"):
        stack_hparams([a, a.replace(n_envs=4)])


def test_sweep_grouping_follows_the_declaration():
    base = Config(episodes=20, eval_every=10)
    specs = [presets.RunSpec(base.replace(**change), 0) for change in
             ({}, {"sigma": 0.3}, {"sat_guard": 1.0}, {"n_step": 5}, {"n_envs": 2})]
    groups = sweep.group_runs(specs)
    # the three traced variants share one program; each static change needs its own
    assert sorted(len(g.configs) for g in groups) == [1, 1, 3]


def test_every_non_axis_field_has_a_cli_flag_with_its_type():
    flags = {f.name for f in sweep.FIELD_FLAGS}
    assert flags == {f.name for f in Config.fields_of()} - set(presets.AXIS_FIELDS)
    parser = sweep.build_parser()
    args = parser.parse_args(["--n-step", "10", "--sat-guard", "0.5", "--normalize-time", "true",
                              "--n-d", "none"])
    assert (args.n_step, args.sat_guard, args.normalize_time, args.n_d) == ([10], [0.5], [True], [None])
    # a comma-separated list is an axis of the grid; a comma_list field takes its value whole
    args = parser.parse_args(["--n-step", "1,5,10", "--population-fields", "actor_lr,sigma"])
    assert (args.n_step, args.population_fields) == ([1, 5, 10], ["actor_lr,sigma"])
    for bad in (["--n-step", "2.5"], ["--sigma", "abc"], ["--normalize-time", "maybe"], ["--tau", "nan"],
                ["--n-step", "1,2.5"]):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)


@pytest.mark.parametrize("changes,field,message", [
    ({"batch_size": 64.5}, "batch_size", "must be an integer"),
    ({"batch_size": True}, "batch_size", "must be an integer"),
    ({"normalize_time": "maybe"}, "normalize_time", "true or false"),
    ({"sigma": "high"}, "sigma", "must be a number"),
    ({"sigma": None}, "sigma", "must not be None"),
    ({"x0_noise": math.inf}, "x0_noise", "must be finite"),
    ({"n_step": 0}, "n_step", ">= 1"),
    ({"critic_lr_decay": 1.5}, "critic_lr_decay", "[0, 1]"),
    ({"temperature": 0.0}, "temperature", "> 0"),
    ({"n_d": 0}, "n_d", ">= 1"),
    ({"batch_size": 100, "buffer_size": 50}, "batch_size", "buffer_size"),
    ({"plant": "hopper"}, "plant", "unknown plant"),
    ({"episodes": 25}, "episodes", "multiple of eval_every"),
    ({"n_envs": 64, "buffer_size": 32, "batch_size": 16}, "n_envs", "buffer_size"),
])
def test_bad_values_name_the_field(changes, field, message):
    with pytest.raises(ValueError, match=f"Config.{field}: .*{message}".replace("[", r"\[").replace("]", r"\]")):
        Config(**changes)


def test_from_dict_round_trips_and_names_unknown_fields():
    c = Config(actor="rl", n_step=5, sigma=0.2)
    assert Config.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match=r"unknown fields \['warp'\]"):
        Config.from_dict({**c.to_dict(), "warp": 1})


def test_option_sets():
    paper = Config().with_options("paper")
    assert paper == Config() and paper.option_set == "paper"
    base = Config(plant="mr", actor="rl", a_hid=128)
    tuned = base.with_options("tuned")
    assert tuned.option_set == "tuned"
    # an option set leaves the plant, the actor and the shapes alone, and changes the options
    assert (tuned.plant, tuned.actor, tuned.a_hid) == ("mr", "rl", 128)
    assert tuned.static_key() != base.static_key()
    assert any(tuned.hparams()[k] != v for k, v in base.hparams().items())
    assert {name: getattr(tuned, name) for name in options.values("tuned", Config)} == options.values("tuned", Config)
    assert tuned.replace(sigma=0.2).option_set == "tuned + sigma=0.2"
    with pytest.raises(ValueError, match="unknown option set 'best'"):
        Config().with_options("best")
    # the paper set is the declared defaults, field by field
    for name, value in options.values("paper", Config).items():
        assert value == Config.__dataclass_fields__[name].default
    # the scaled set is tuned in the plant's own units, and names itself
    scaled = base.with_options("scaled")
    assert scaled.option_set == "scaled" and tuned.replace(x0_noise=0.1).option_set == "tuned + x0_noise=0.1"
    assert {k for k in options.OPTION_FIELDS if getattr(scaled, k) != getattr(tuned, k)} == {
        "scaled_obs", "scaled_reward", "scaled_x0_noise", "x0_noise"}
    # an option changed before the set, which the set would replace, is refused by name (it
    # is not trained silently without it); switching between sets, a value the set agrees
    # with, and the same field given again as an override all pass
    with pytest.raises(ValueError, match=r"option set 'tuned' would replace population_every=50, which the "
                                         r"config set before it; pass it after the set: "
                                         r"with_options\('tuned', population_every=50\)"):
        Config(population_every=50).with_options("tuned")
    with pytest.raises(ValueError, match=r"replace sigma=0.1, x0_noise=0.3, .*pass them after"):
        tuned.replace(sigma=0.1, x0_noise=0.3).with_options("paper")
    assert Config(population_every=50).with_options("tuned", population_every=50).population_every == 50
    assert scaled.with_options("tuned") == tuned and Config(n_step=10).with_options("tuned") == Config().with_options("tuned")
    # the set and the overrides are one replace: only the result is checked (tuned's 4
    # rollouts alone would not fit a 2-transition buffer)
    assert Config(buffer_size=2, batch_size=2).with_options("tuned", n_envs=1).n_envs == 1
    with pytest.raises(ValueError, match=r"n_envs: must not exceed buffer_size=2"):
        Config(buffer_size=2, batch_size=2).with_options("tuned")
    # without a history, values that the closest set gives count as that set's (documented)
    by_hand = Config(**{k: v for k, v in options.OPTION_SETS["tuned"].items() if k != "sat_guard"})
    assert by_hand.option_set == "tuned + sat_guard=0.0" and by_hand.with_options("paper") == Config()


def test_cli_options_flag_and_config_table_axes():
    args = sweep.build_parser().parse_args(["--options", "tuned", "--sigma", "0.2"])
    sw, _ = sweep.sweep_from_args(args, sweep.build_parser())
    specs = presets.expand(sw)
    assert all(s.config.option_set == "tuned + sigma=0.2" for s in specs)
    with pytest.raises(ValueError, match="config.a_l: set by the sweep's own 'settings'"):
        presets.expand({**presets.PRESETS["quick"], "config": {"a_l": 3}})


USER_ACTORS = '''
import flax.linen as nn
import jax.numpy as jnp


class Silent(nn.Module):
    """One policy, declaring nothing: taken to use the temperature."""

    @nn.compact
    def __call__(self, obs, key=None, temperature=1.0):
        return jnp.tanh(nn.Dense(1)(obs)), jnp.zeros(obs.shape[:-1], jnp.int32)


class Fixed(Silent):
    """The same policy, saying that it ignores the temperature."""
    uses_temperature = False


class Wrong(Silent):
    n_choices = 0


fixed, silent, wrong = Fixed(), Silent(), Wrong()
'''


def test_an_actor_that_declares_no_temperature_is_trained_once_per_setting(tmp_path, monkeypatch):
    from prl_jax.networks import ActorInfo, PiecewiseActor, RLActor, actor_info, config_actor_info
    (tmp_path / "my_actors.py").write_text(USER_ACTORS)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert actor_info(RLActor(n_u=1)) == ActorInfo(False, 1)
    assert actor_info(PiecewiseActor(n_u=1, n_d=3)) == ActorInfo(True, 3)
    assert config_actor_info(Config(actor="prl", plant="mr")) == ActorInfo(True, 4)  # mr's 4 regions
    assert config_actor_info(Config(actor="my_actors:fixed")) == ActorInfo(False, 1)
    assert config_actor_info(Config(actor="my_actors:silent")) == ActorInfo(True, 1)
    with pytest.raises(ValueError, match="n_choices an integer >= 1, got True and 0"):
        config_actor_info(Config(actor="my_actors:wrong"))
    sw = {**presets.PRESETS["quick"], "actors": ["my_actors:fixed", "my_actors:silent", "prl"], "seeds": 2,
          "temperatures": [0.01, 0.001]}
    specs = presets.expand(sw)
    count = lambda a: sum(s.config.actor == a for s in specs)
    assert (count("my_actors:fixed"), count("my_actors:silent"), count("prl")) == (2, 4, 4)
    assert {s.temperature for s in specs if s.config.actor == "my_actors:fixed"} == {None}
    assert {s.temperature for s in specs if s.config.actor == "prl"} == {0.01, 0.001}


def test_option_set_names_what_the_rule_ignores(tmp_path, monkeypatch):
    assert Config().with_options("tuned").option_set == "tuned"
    assert Config().with_options("tuned", rule="td3").option_set == "tuned + rule=td3"
    # SAC explores by sampling its policy: tuned's correlated noise never ran
    assert (Config().with_options("tuned", rule="sac").option_set
            == "tuned + rule=sac (noise_correlation ignored by rule sac)")
    assert Config(rule="sac", sigma=0.1).option_set == "paper + rule=sac, sigma=0.1 (sigma ignored by rule sac)"
    (tmp_path / "my_rules.py").write_text(
        "from prl_jax.rules import ignores\nfrom prl_jax.rules.ddpg import make as ddpg\n\n\n"
        "@ignores('tau')\ndef hard_targets(ctx):\n    return ddpg(ctx)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert (Config(rule="my_rules:hard_targets", tau=0.01).option_set
            == "paper + rule=my_rules:hard_targets, tau=0.01 (tau ignored by rule my_rules:hard_targets)")


def test_a_config_subclass_of_the_users_reaches_the_sweeps_runs(tmp_path, monkeypatch):
    from helpers import write_user_config
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = write_user_config(tmp_path)
    sw = {**presets.PRESETS["quick"], "config_class": f"{mod}:MyConfig",
          "config": {"huber_delta": 0.5, "label": "huber", "rule": f"{mod}:rule"}}
    specs = presets.expand(sw)
    assert {type(s.config).__name__ for s in specs} == {"MyConfig"}
    assert {(s.config.huber_delta, s.config.label) for s in specs} == {(0.5, "huber")}
    assert specs[0].config.hparams()["huber_delta"] == 0.5  # traced: a value of the program
    assert ("label", "huber") in specs[0].config.static_key()
    assert presets.config_class(presets.class_name(type(specs[0].config))) is type(specs[0].config)
    assert presets.config_class(None) is Config
    with pytest.raises(ValueError, match=r"unknown Config fields \['huber_delta', 'label'\] \(a field of your own: give "
                                         r"config_class"):
        presets.expand({**sw, "config_class": None})
    with pytest.raises(ValueError, match="config_class 'my_config:NotAConfig': not a subclass"):
        presets.expand({**sw, "config_class": f"{mod}:NotAConfig"})


def test_one_registry_names_plants_actors_and_rules(tmp_path, monkeypatch):
    from prl_jax import registry
    from prl_jax.rules import ignored_options, ignores
    from prl_jax.rules.ddpg import make as ddpg
    (tmp_path / "my_actors.py").write_text(USER_ACTORS)
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_actors
    # the built-ins first (a test or docs block of this process may have registered more)
    assert registry.names("plant")[:4] == ["fo", "ex1", "mr", "spring"]
    assert (registry.names("actor")[:2], registry.names("rule")[:3]) == (["rl", "prl"], ["ddpg", "td3", "sac"])
    careful = ignores("sigma")(lambda ctx: ddpg(ctx))
    registry.register("actor", "fixed", my_actors.fixed)
    registry.register("rule", "careful", careful)
    try:
        with pytest.raises(ValueError, match="actor 'fixed' is already registered"):
            registry.register("actor", "fixed", my_actors.silent)
        with pytest.raises(ValueError, match="unknown kind 'critic'; choose from plant, actor, rule"):
            registry.register("critic", "c", None)
        with pytest.raises(ValueError, match="unknown actor 'ppo'; choose from fixed, .*prl, rl, or give"):
            registry.resolve("actor", "ppo")
        # a registered name works like a built-in: the sweep validates it, its declarations count
        specs = presets.expand({**presets.PRESETS["quick"], "actors": ["fixed", "prl"], "seeds": 1,
                                "temperatures": [0.01, 0.001], "config": {"rule": "careful", "sigma": 0.1}})
        assert [s.config.actor for s in specs] == ["fixed", "prl", "prl"]
        assert ignored_options("careful") == ("sigma",) and specs[0].config.option_set.endswith(
            "(sigma ignored by rule careful)")
        assert registry.user_module("actor", "fixed") == "my_actors"  # its source goes into group ids
        # a registered factory of the user's is called as module:attr ones are: its error is one line
        from prl_jax.networks import Critic
        from prl_jax.networks import RLActor as _RL
        from prl_jax.rules import RuleContext, make_rule

        def boom(ctx):
            raise KeyError("no such buffer")
        registry.register("rule", "boom", boom)
        with pytest.raises(ValueError, match="rule 'boom': calling it raised KeyError: 'no such buffer'"):
            make_rule(RuleContext(Config(rule="boom"), _RL(n_u=1), Critic(), 2, 1, 10))
        assert registry.user_module("actor", "prl") is None and registry.user_module("plant", "fo") is None
    finally:
        registry._ENTRIES["actor"].pop("fixed")
        registry._ENTRIES["rule"].pop("careful")
        registry._ENTRIES["rule"].pop("boom", None)


def test_numpy_scalars_are_taken_as_the_python_values_they_hold():
    # a value read from an array (np.int64(10)) was refused as "must be an integer"
    c = Config(episodes=np.int64(20), eval_every=np.int32(10), temperature=np.float32(0.5), scaled_obs=np.bool_(True))
    assert (type(c.episodes), type(c.temperature), type(c.scaled_obs)) == (int, float, bool)
    assert c == Config(episodes=20, eval_every=10, temperature=0.5, scaled_obs=True)
    with pytest.raises(ValueError, match="Config.episodes: must be an integer, got 10.0"):
        Config(episodes=np.float32(10))
