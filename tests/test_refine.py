"""Model-based refinement: it crosses an interface that plain descent cannot, reaches the
optimum, and never returns a policy worse than its input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prl_jax import refine as refine_module
from prl_jax import systems
from prl_jax.config import Config
from prl_jax.refine import forced_cost, joint_moves, make_refiner, neighbours, refiner, violation
from prl_jax.train import make_trainer

C_STAR_FO = 6.600004  # prl_jax.optimal's discrete optimum (tests/test_optimal.py)


def test_violation_of_the_first_match_rule():
    system, params = systems.make("mr")
    x = jnp.array([-8.0, -6.0])                  # R1: x2 < -5 and x1 < -5
    assert float(violation(system, params, x, 0, 0.0)) == 0.0
    # claimed to be in R2 (index 1): R1's margin min(-5 - x2, -5 - x1) = 1 must be <= 0,
    # and R2's own min(x2 + 5, -2 - x1, x2 - x1) = -1 must be >= 0
    assert float(violation(system, params, x, 1, 0.0)) == pytest.approx(1.0 + 1.0)
    assert float(violation(system, params, x, 3, 0.1)) == pytest.approx(1.1)  # only R1's rule fails


def test_neighbouring_schedules():
    q = np.array([0] * 10 + [1] * 10)
    cands = neighbours(q, 2, n_inserts=4)
    assert np.array_equal(cands[0], q)
    keys = [c.tobytes() for c in cands]
    assert len(keys) == len(set(keys))
    switch_at = lambda s: list(np.nonzero(np.diff(s))[0] + 1)
    shifted = {tuple(switch_at(c)) for c in cands if len(switch_at(c)) == 1}
    assert {(9,), (11,), (8,), (12,), (6,), (14,), (2,), (18,)} <= shifted   # moved by 1, 2, 4, 8
    assert any(np.all(c == 0) for c in cands)  # the second segment removed


def test_joint_moves_move_two_switches_each_by_its_own_steps():
    q = np.array([0] * 5 + [1] * 7 + [2] * 8)                    # switches at 5 and 12
    switch_at = lambda s: tuple(int(k) for k in np.nonzero(np.diff(s))[0] + 1)
    moves = [switch_at(m) for m in joint_moves(q)]
    assert len(moves) == 16 and len(set(moves)) == 16             # (+-1, +-2) x (+-1, +-2)
    assert {(6, 14), (4, 10), (7, 11), (3, 13)} <= set(moves)
    assert all(abs(a - 5) + abs(b - 12) == 2 for a, b in moves[:4])  # nearest first
    assert all(set(m.tolist()) == {0, 1, 2} for m in joint_moves(q))
    assert joint_moves(np.array([0] * 10 + [1] * 10)) == []        # one switch: no pairs
    tight = np.array([0, 1, 1, 2])                                  # moves that would cross are left out
    assert all(len(switch_at(m)) == 2 for m in joint_moves(tight))


def test_forced_cost_is_the_true_cost_on_the_natural_schedule():
    """Controls forced through the regions they visit anyway cost what they cost, with
    no violation; forced through another schedule they cost something else."""
    system, params = systems.make("mr")
    u = jnp.linspace(-3.0, 3.0, system.n_steps)[:, None]
    traj = systems.rollout(system, params, u)
    assert len(set(np.asarray(traj.modes).tolist())) >= 2
    cost, viol = forced_cost(system, params, lambda k, x: u[k], traj.modes, 1e3, 0.0)
    assert float(viol) == 0.0
    assert float(cost) == pytest.approx(float(traj.cost), rel=1e-6)
    other = jnp.zeros_like(traj.modes)
    cost, viol = forced_cost(system, params, lambda k, x: u[k], other, 0.0, 0.0)
    assert float(viol) > 0 and float(cost) != pytest.approx(float(traj.cost), rel=1e-3)


def test_refiner_settings_are_checked_and_refiners_are_kept():
    trainer = make_trainer(Config(plant="fo", actor="rl", a_hid=16))
    for bad, message in ((dict(rounds=0), "rounds must be an integer >= 1, got 0"),
                         (dict(fit_steps=-1), "fit_steps must be an integer >= 0, got -1"),
                         (dict(schedules=2.5), "schedules must be an integer >= 1, got 2.5"),
                         (dict(linesearch_steps=0), "linesearch_steps must be an integer >= 1, got 0"),
                         # these would leave every policy as it came, reported as nothing better found
                         (dict(lr=float("nan")), r"lr must be a finite number > 0, got nan"),
                         (dict(fit_lr=-1.0), r"fit_lr must be a finite number > 0, got -1.0"),
                         (dict(rho=0.0), r"rho must be a finite number > 0, got 0.0"),
                         (dict(clip_norm=float("inf")), r"clip_norm must be a finite number > 0, got inf"),
                         (dict(tol=-1e-3), r"tol must be a finite number >= 0, got -0.001"),
                         (dict(lr=True), r"lr must be a finite number > 0, got True")):
        with pytest.raises(ValueError, match=message):
            make_refiner(trainer, **bad)
    with pytest.raises(TypeError, match="make_refiner: the first argument must be a Trainer .*got NoneType"):
        make_refiner(None)
    # a batch whose leaves are not this actor's shapes is told which leaf, before any program runs
    one = trainer.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))
    wide = jax.tree.map(lambda a: jnp.zeros((2,) + a.shape[:-1] + (a.shape[-1] + 1,)), one)
    with pytest.raises(ValueError, match=r"refine: \['params'\]\['MLP_0'\]\['Dense_0'\]\['bias'\] has shape "
                                         r"\(2, 17\), expected \(policies,\) \+ \(16,\)"):
        make_refiner(trainer)(wide)
    ragged = jax.tree.map(lambda a: jnp.zeros((2,) + a.shape), one)
    ragged["params"]["MLP_0"]["Dense_0"]["bias"] = jnp.zeros((3, 16))
    with pytest.raises(ValueError, match=r"refine: the actor parameters need one common leading policy axis "
                                         r"\(they have 2 different ones: \[2, 3\]\)"):
        make_refiner(trainer)(ragged)
    assert refiner(trainer) is refiner(trainer)                  # compiled once per trainer
    assert refiner(trainer, rounds=1) is not refiner(trainer)
    assert refiner(make_trainer(Config(plant="fo", actor="rl", a_hid=16))) is not refiner(trainer)


@pytest.mark.slow
def test_a_round_whose_cost_rose_keeps_the_previous_policy_of_that_row():
    from prl_jax.refine import never_worse
    params = {"w": jnp.arange(6.0).reshape(3, 2)}
    previous = (params, np.array([5.0, 4.0, 3.0]), np.zeros((3, 4), int), np.zeros((3, 4, 1)))
    now = ({"w": -params["w"]}, np.array([4.5, 4.2, 3.0]), np.ones((3, 4), int), np.ones((3, 4, 1)))
    p, cost, modes, controls = never_worse(previous, now)
    np.testing.assert_array_equal(cost, [4.5, 4.0, 3.0])            # row 1 rose: its previous cost
    np.testing.assert_array_equal(p["w"], [[-0.0, -1.0], [2.0, 3.0], [-4.0, -5.0]])
    np.testing.assert_array_equal(modes[:, 0], [1, 0, 1]) and np.testing.assert_array_equal(controls[:, 0, 0], [1, 0, 1])
    assert never_worse(previous, previous)[1] is previous[1]          # nothing rose: unchanged


def test_refine_crosses_an_interface_and_is_never_worse(monkeypatch):
    """From u = -4 (x stays at 2, in R1) descent on a fixed schedule can only reach the
    trajectory that hugs x = 1 from above (C ~ 6.96); the schedule moves insert the
    crossing and end near the optimum."""
    trainer = make_trainer(Config(plant="fo", actor="rl", a_hid=16))
    p = trainer.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))
    head = p["params"]["MLP_0"]["Dense_2"]
    head["kernel"] = head["kernel"] * 0.0
    head["bias"] = jnp.array([jnp.arctanh(-0.4)])
    batch = jax.tree.map(lambda a: a[None], p)
    assert float(trainer.evaluate(p).cost) == pytest.approx(10.0, rel=1e-5)

    compiles = []
    real = jax.stages.Lowered.compile
    monkeypatch.setattr(jax.stages.Lowered, "compile", lambda self, *a, **k: compiles.append(1) or real(self, *a, **k))
    monkeypatch.setattr(refine_module, "_PROGRAMS", type(refine_module._PROGRAMS)())   # none in memory
    refine = make_refiner(trainer)
    out = refine(batch)
    assert len(compiles) == 3                   # inspect, search (the polish too), descend: once
    again = refine(jax.device_put(batch, jax.devices()[-1]))   # wherever the policies live
    assert len(compiles) == 3 and np.array_equal(again.cost, out.cost)
    # a refiner that differs only in what steers the loop around the programs (rounds,
    # moves, tol) takes them; with no schedule move, descent stays in the basin
    stuck = make_refiner(trainer, rounds=2, search_rounds=0, tol=1e-3)(batch)
    assert len(compiles) == 3
    assert set(stuck.schedules[0].tolist()) == {0} and stuck.cost[0] > 6.9
    assert set(out.schedules[0].tolist()) == {0, 1}
    assert out.cost[0] < 6.944 and (out.cost[0] - C_STAR_FO) / C_STAR_FO < 0.005
    assert np.all(np.diff(out.history[0]) <= 0) and out.cost[0] <= out.initial_cost[0]
    # the reported cost is the true closed-loop cost of the returned parameters
    theta = jax.tree.map(lambda a: a[0], out.params)
    assert float(trainer.evaluate(theta).cost) == pytest.approx(out.cost[0], rel=1e-6)


@pytest.mark.slow
def test_the_sweep_reports_model_free_and_refined_side_by_side(tmp_path, capsys):
    """``--refine``: every run gets a refined cost no higher than its own, the summary's
    model-based table puts both gaps and the refine time beside each other, and the
    group's line says what the refinement reached."""
    import json

    from prl_jax import sweep
    out = tmp_path / "out"
    code = sweep.main(["--plant", "fo", "--actor", "rl", "--seeds", "2", "--episodes", "10", "--eval-every", "10",
                       "--setting", "1,8,16", "--c-hid", "16", "--buffer-size", "500", "--no-figures",
                       "--refine", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert len(runs) == 2
    for r in runs:
        assert r["refined"]["cost"] <= r["final_cost"] + 1e-6
        assert r["refined"]["gap"] == pytest.approx((r["refined"]["cost"] - r["optimal_cost"]) / r["optimal_cost"])
        assert r["refined"]["seconds"] > 0
    summary = (out / "summary.md").read_text()
    head = next(line for line in summary.splitlines() if "refined gap median" in line)
    assert head.index("model-free gap median") < head.index("refined gap median") and "refine time" in head
    row = next(line for line in summary.splitlines() if line.startswith("| RL + refine"))
    median = lambda key: float(np.median([r[key] if key != "refined" else r["refined"]["gap"] for r in runs]))
    assert f"{100 * median('gap'):.1f} %" in row and f"{100 * median('refined'):.1f} %" in row
    assert "refined (model-based) C median" in err
