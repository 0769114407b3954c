"""Population-based training (prl_jax.population): the step against hand-computed cases,
and a population run against its own records and against independent runs."""

import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import stops_by_hand

from prl_jax import population
from prl_jax.config import Config
from prl_jax.execution import run
from prl_jax.train import RunnerState

BOUNDS = {"actor_lr": (0.0, math.inf), "sigma_decay": (0.0, 1.0)}


def one_of(value, options, rel=1e-6) -> bool:
    return any(float(value) == pytest.approx(float(o), rel=rel) for o in options)


def test_field_bounds_follow_the_declared_checks():
    assert population.field_bounds(Config, "actor_lr") == (0.0, math.inf)
    assert population.field_bounds(Config, "sigma_decay") == (0.0, 1.0)   # unit: [0, 1]
    assert population.field_bounds(Config, "tau") == (0.0, 1.0)           # (0, 1]
    lo, hi = population.field_bounds(Config, "noise_correlation")         # [0, 1): below 1
    assert lo == 0.0 and hi < 1.0
    # no check: a negative value stays as negative as exploring makes it, not clipped to 0
    assert population.field_bounds(Config, "entropy_target") == (-math.inf, math.inf)
    ex = population.exploit_explore(jax.random.PRNGKey(0), jnp.array([1.0, 2.0, 3.0, 4.0]),
                                    {"entropy_target": jnp.full(4, -1.0)}, 4, 0.25, ("entropy_target",), 1.25,
                                    {"entropy_target": population.field_bounds(Config, "entropy_target")})
    assert one_of(ex.hp["entropy_target"][3], [-1.25, -0.8]) and (ex.hp["entropy_target"][:3] == -1.0).all()
    with pytest.raises(ValueError, match="'n_step' is not a traced field"):
        population.field_bounds(Config, "n_step")


def test_select_copies_the_worst_from_the_best_and_keeps_padding():
    # 6 members and 2 padding slots; fraction 1/3 -> 2 copy: member 3 (9.0) and member 4
    # (NaN ranks worst) from the two best, member 1 (1.0) and member 5 (2.0)
    costs = jnp.array([5.0, 1.0, 3.0, 9.0, jnp.nan, 2.0, 0.0, 0.0])
    for seed in range(20):
        src = np.asarray(population.select(jax.random.PRNGKey(seed), costs, 6, 1 / 3))
        np.testing.assert_array_equal(src[[0, 1, 2, 5, 6, 7]], [0, 1, 2, 5, 6, 7])
        assert set(src[[3, 4]]) <= {1, 5}
    # over the seeds both donors are drawn
    drawn = {int(population.select(jax.random.PRNGKey(s), costs, 6, 1 / 3)[3]) for s in range(20)}
    assert drawn == {1, 5}
    # floor(0.29 x 100) = 29 copy, though 0.29 * 100 is 28.999999999999996 in floats
    src = np.asarray(population.select(jax.random.PRNGKey(0), jnp.arange(100.0), 100, 0.29))
    assert (src != np.arange(100)).sum() == 29 and (src[71:] < 29).all()
    # at least one member copies, even when the fraction rounds to zero
    src = np.asarray(population.select(jax.random.PRNGKey(0), jnp.array([2.0, 1.0, 3.0]), 3, 0.25))
    np.testing.assert_array_equal(src, [0, 1, 1])


def test_explore_multiplies_or_divides_the_copiers_only_and_clips():
    hp = {"actor_lr": jnp.array([1e-3, 2e-3, 3e-3]), "sigma_decay": jnp.array([0.9, 0.9, 0.5]),
          "tau": jnp.array([0.1, 0.2, 0.3])}
    replaced = jnp.array([False, True, True])
    out = population.explore(jax.random.PRNGKey(3), hp, replaced, ("actor_lr", "sigma_decay"), 1.2, BOUNDS)
    np.testing.assert_array_equal(out["tau"], hp["tau"])                       # not explored
    np.testing.assert_array_equal(out["actor_lr"][0], hp["actor_lr"][0])       # kept member
    np.testing.assert_array_equal(out["sigma_decay"][0], hp["sigma_decay"][0])
    for i in (1, 2):
        assert one_of(out["actor_lr"][i], [hp["actor_lr"][i] * 1.2, hp["actor_lr"][i] / 1.2])
        up, down = min(float(hp["sigma_decay"][i]) * 1.2, 1.0), float(hp["sigma_decay"][i]) / 1.2
        assert one_of(out["sigma_decay"][i], [up, down])
    # 0.9 * 1.2 = 1.08 is clipped to the unit field's 1.0; over many keys both directions occur
    seen = {round(float(population.explore(jax.random.PRNGKey(k), hp, replaced, ("sigma_decay",), 1.2,
                                           BOUNDS)["sigma_decay"][1]), 6) for k in range(30)}
    assert seen == {1.0, 0.75}


def test_exploit_explore_inherits_the_donors_values_before_perturbing():
    hp = {"actor_lr": jnp.array([1.0, 2.0, 4.0, 8.0])}
    ex = population.exploit_explore(jax.random.PRNGKey(0), jnp.array([3.0, 0.5, 2.0, 7.0]), hp, 4, 0.25,
                                    ("actor_lr",), 2.0, BOUNDS)
    np.testing.assert_array_equal(ex.source, [0, 1, 2, 1])  # the worst (3) copies the best (1)
    np.testing.assert_array_equal(ex.hp["actor_lr"][:3], [1.0, 2.0, 4.0])
    assert float(ex.hp["actor_lr"][3]) in (1.0, 4.0)      # 2.0 (the donor's) halved or doubled


def test_copy_members_moves_the_learner_and_average_only():
    p = 3
    leaf = lambda base: jnp.arange(p, dtype=jnp.float32)[:, None] * jnp.ones((p, 2)) + base
    state = RunnerState(learner={"w": leaf(0.0)}, average={"w": leaf(10.0)}, buffer={"obs": leaf(20.0)},
                        key=jnp.arange(p * 2, dtype=jnp.uint32).reshape(p, 2), diverged_at=jnp.array([-1, 4, -1]),
                        best_cost=jnp.array([1.0, 2.0, 3.0]), best_episode=jnp.array([10, 20, 30]),
                        best_actor={"w": leaf(30.0)}, since_best=jnp.zeros(p), stopped_at=-jnp.ones(p, jnp.int32))
    out = population.copy_members(state, jnp.array([0, 1, 0]))
    np.testing.assert_array_equal(out.learner["w"][:, 0], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(out.average["w"][:, 0], [10.0, 11.0, 10.0])
    for name in ("buffer", "key", "diverged_at", "best_cost", "best_episode", "best_actor"):
        chex.assert_trees_all_equal(getattr(out, name), getattr(state, name))


@pytest.mark.parametrize("changes, match", [
    (dict(population_every=15), "population_every: must be a multiple of eval_every=10"),
    (dict(population_every=10, population_fields="actor_lr,n_envs"), "population_fields: .*'n_envs' is not a traced"),
    (dict(population_every=10, population_fields="actor_lr,patience"), "'patience' is the population's own"),
    (dict(population_every=10, population_fraction=0.6), r"population_fraction: must be in \(0, 0.5\]"),
    (dict(population_every=10, population_perturb=1.0), "population_perturb: must be > 1"),
])
def test_bad_population_settings_name_the_field(changes, match):
    with pytest.raises(ValueError, match=match):
        Config(episodes=40, **changes)


SMALL = dict(plant="fo", actor="rl", episodes=60, eval_every=10, a_l=1, a_hid=8, c_l=1, c_hid=8, batch_size=16)


@pytest.fixture(scope="module")
def runs():
    """Five small runs (four program sets) the slow tests read; the tests that use it share
    one worker (their xdist group), so the runs are trained once a session, not once per
    worker."""
    base = Config(**SMALL)
    return {"pop": run(base.replace(population_every=10), seeds=4),
            "again": run(base.replace(population_every=10), seeds=4),
            "plain": run(base, seeds=4),
            "no_step": run(base.replace(population_every=60), seeds=4),
            "pop_rule": run(base.replace(population_every=10, patience=20.0, patience_tol=0.5), seeds=4)}


RUNS = pytest.mark.xdist_group("population_runs")


@RUNS
@pytest.mark.slow
def test_population_steps_follow_the_ranking_of_the_evaluations(runs):
    r = runs["pop"]
    src, lr, C = r.population["source"], r.population["actor_lr"], r.eval_C
    chex.assert_shape([src, lr], (4, 6))          # (members, blocks)
    assert np.all(src[:, -1] == -1)                 # no step after the last block
    lr0 = Config().actor_lr
    for b in range(5):                              # the steps after episodes 10, 20, ..., 50
        costs = C[:, b + 1]                         # the evaluation at the end of block b
        worst, best = int(np.argmax(costs)), int(np.argmin(costs))
        expected = np.full(4, -1)
        expected[worst] = best                      # 4 members x 0.25: one copies the best
        np.testing.assert_array_equal(src[:, b], expected)
        before = lr[:, b - 1] if b else np.full(4, lr0, lr.dtype)
        assert one_of(lr[worst, b], [before[best] * 1.2, before[best] / 1.2])
        keep = np.arange(4) != worst
        np.testing.assert_array_equal(lr[keep, b], before[keep])


@RUNS
@pytest.mark.slow
def test_population_is_deterministic_and_a_population_without_steps_is_independent_runs(runs):
    chex.assert_trees_all_equal(runs["pop"].eval_C, runs["again"].eval_C)
    chex.assert_trees_all_equal(runs["pop"].population, runs["again"].population)
    # the first evaluation block runs before any step: identical to independent runs
    np.testing.assert_array_equal(runs["pop"].eval_C[:, :2], runs["plain"].eval_C[:, :2])
    # population_every = episodes: no step at all, bit for bit the independent runs
    np.testing.assert_array_equal(runs["no_step"].eval_C, runs["plain"].eval_C)
    np.testing.assert_array_equal(runs["no_step"].final_cost, runs["plain"].final_cost)
    assert np.all(runs["no_step"].population["source"] == -1)
    assert runs["plain"].population is None


def test_a_population_needs_two_runs_and_one_convergence_rule():
    config = Config(**SMALL, population_every=10)
    with pytest.raises(ValueError, match="needs at least 2 runs"):
        run(config, seeds=1)
    from prl_jax.config import stack_hparams
    grid = stack_hparams([config, config.replace(patience=0.0)])
    grid["patience"] = np.asarray([0.0, 20.0], grid["patience"].dtype)
    with pytest.raises(ValueError, match="share one convergence rule, but the grid gives patience = 0, 20"):
        run(config, seeds=2, grid=grid)


class _Record(NamedTuple):  # the fields of a RunnerState the convergence rule reads and writes
    best_cost: jax.Array
    since_best: jax.Array
    stopped_at: jax.Array


def test_converge_counts_from_the_populations_best_and_stops_every_member_at_once():
    def step(best_cost, since, best_before, patience=20.0, tol=0.1, stopped=(-1, -1, -1, -1)):
        # since_best after the block is each member's own count, which the rule replaces
        state = _Record(jnp.asarray(best_cost), jnp.array([0.0, 40.0, 10.0, 0.0]), jnp.asarray(stopped, jnp.int32))
        return population.converge(state, jnp.float32(best_before), jnp.float32(since), jnp.float32(patience),
                                   jnp.float32(tol), jnp.int32(50), 10, 3)
    # the best of the three members (padding, 0.1, left out; +inf: none finite yet) fell
    # from 2.0 to 1.7: by more than 10 %, so the count restarts, for every member
    out = step([3.0, 1.7, jnp.inf, 0.1], 10.0, 2.0)
    np.testing.assert_array_equal(out.since_best, 0.0)
    np.testing.assert_array_equal(out.stopped_at, -1)
    # the 10 % is of the best before: 1.79 is a gain, 1.81 is not (though 10 % above it is 1.99)
    np.testing.assert_array_equal(step([3.0, 1.79, 5.0, 0.1], 10.0, 2.0).since_best, 0.0)
    np.testing.assert_array_equal(step([3.0, 1.81, 5.0, 0.1], 0.0, 2.0).since_best, 10.0)
    # 2.0 -> 1.9 is under 10 %: one block (10 episodes) more; at 20 every member stops
    np.testing.assert_array_equal(step([3.0, 1.9, 5.0, 0.1], 0.0, 2.0).since_best, 10.0)
    out = step([3.0, 1.9, 5.0, 0.1], 10.0, 2.0)
    np.testing.assert_array_equal(out.since_best, 20.0)
    np.testing.assert_array_equal(out.stopped_at, 50)
    # a member's own new best that is not the population's does not restart the count
    np.testing.assert_array_equal(step([1.0, 1.5, 5.0, 9.0], 10.0, 1.0).stopped_at, 50)
    # the first finite best always counts; none finite is no gain; patience 0 never stops;
    # an earlier stop is kept
    np.testing.assert_array_equal(step([jnp.inf, 4.0, jnp.inf, 0.0], 10.0, jnp.inf).since_best, 0.0)
    np.testing.assert_array_equal(step([jnp.inf, jnp.inf, jnp.inf, 0.0], 10.0, jnp.inf).since_best, 20.0)
    np.testing.assert_array_equal(step([3.0, 1.9, 5.0, 0.1], 10.0, 2.0, patience=0.0).stopped_at, -1)
    np.testing.assert_array_equal(step([3.0, 1.9, 5.0, 0.1], 10.0, 2.0, stopped=(30,) * 4).stopped_at, 30)


@RUNS
@pytest.mark.slow
def test_a_population_with_the_convergence_rule_stops_as_one(runs):
    """patience = two blocks with a 50 % tolerance: every member stops where the rule by hand
    says from the population's best evaluation per block (kept-best of the population is
    the running minimum over members and blocks); until then it is the population without
    the rule, bit for bit; after it no member is copied and the run ends a block later."""
    r, plain = runs["pop_rule"], runs["pop"]
    per = SMALL["eval_every"]
    want = stops_by_hand(np.where(np.isfinite(r.eval_C), r.eval_C, np.inf).min(axis=0)[1:], 20.0, 0.5, per)
    assert 0 < want <= 60 - 2 * per, want  # the case tested: the run ends before its budget
    np.testing.assert_array_equal(r.stopped_at, want)
    assert r.episodes_run == want + per < 60
    k = want // per
    np.testing.assert_array_equal(r.eval_C[:, :k + 1], plain.eval_C[:, :k + 1])
    np.testing.assert_array_equal(r.population["source"][:, :k - 1], plain.population["source"][:, :k - 1])
    assert np.all(r.population["source"][:, k - 1:] == -1)
    np.testing.assert_allclose(r.final_cost, np.min(r.eval_C[:, 1:k + 1], axis=1), rtol=1e-6)  # kept-best
    # so the rule can be read off a run without it, as experiments/stopping.py does for a
    # choice of patience: the same stop, and each member's kept-best cost there
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location("stopping", Path(__file__).parents[1] / "experiments" / "stopping.py")
    stopping = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stopping)
    read = stopping.stopped(stopping.kept_best_steps(plain.eval_C, plain.eval_episodes), 60, per, 20.0, 0.5,
                            chunk_episodes=per, run_s=1.0)
    assert read["stopped_at"] == want and read["episodes_run"] == r.episodes_run
    np.testing.assert_array_equal(np.asarray(read["best_costs"], np.float32), r.best_cost)


def test_the_sweep_refuses_a_population_whose_members_differ_in_their_convergence_rule(tmp_path, capsys):
    from prl_jax import sweep
    with pytest.raises(SystemExit) as e:  # patience is traced: the two values would share a group
        sweep.main(["--plant", "fo", "--actor", "rl", "--episodes", "20", "--eval-every", "10", "--seeds", "2",
                    "--population-every", "10", "--patience", "10,20", "--quiet", "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and "--patience: group" in err[-1] and "share one convergence rule; got 10, 20" in err[-1]
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
def test_the_sweep_records_each_members_population_history(tmp_path, capsys):
    from prl_jax import sweep
    flags = ["--plant", "fo", "--actor", "rl", "--episodes", "20", "--eval-every", "10", "--setting", "1,8,16",
             "--c-hid", "16", "--buffer-size", "500", "--no-figures", "--quiet", "--no-reference",
             "--population-every", "10"]
    with pytest.raises(SystemExit) as e:  # one run is no population: refused before --out exists
        sweep.main(flags + ["--seeds", "1", "--out", str(tmp_path / "one")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "a population needs at least 2" in err[0]
    assert not (tmp_path / "one").exists()

    assert sweep.main(flags + ["--seeds", "2", "--out", str(tmp_path / "two")]) == 0
    import json
    runs = json.loads((tmp_path / "two" / "results.json").read_text())["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all("population_every=10" in r["options"] for r in runs)
    sources = [r["population"]["source"] for r in runs]
    # two members: after block 0 the worse one copies the better; no step after the last block
    worse = int(np.argmax([r["eval"]["C"][1] for r in runs]))
    assert sources[worse] == [1 - worse, -1] and sources[1 - worse] == [-1, -1]
    assert len(runs[worse]["population"]["actor_lr"]) == 2
