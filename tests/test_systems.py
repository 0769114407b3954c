"""Switched-system core: Euler steps, modes, reference costs, rollouts, gradients, errors."""

import dataclasses
import importlib
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import lq_plant

from prl_jax import systems as S

DT = 0.01


def one_step(name, x, u):
    system, params = S.make(name)
    x_next, q, cost = system.euler(params, jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32))
    return np.asarray(x_next), int(q), float(cost)


# (plant, x, u, expected region, expected x_next, expected L*dt) -- all by hand.
HAND_STEPS = [
    ("fo", [2.0], [1.0], 0, [2.0 + (4.0 + 1.0) * DT], 0.5 * (4 + 1) * DT),
    ("fo", [0.5], [1.0], 1, [0.5 + (-0.5 + 1.0) * DT], 0.5 * (0.25 + 1) * DT),
    ("ex1", [2.0], [1.0], 0, [2.0 + 2.0 * DT], 0.5 * (4 + 1) * DT),
    ("ex1", [0.5], [1.0], 1, [0.5 + 1.0 * DT], 0.5 * (0.25 + 1) * DT),
    # MR: A1 x = (-4, 22), + B u = (-3, 23)
    ("mr", [-8.0, -6.0], [1.0], 0, [-8.0 - 3 * DT, -6.0 + 23 * DT], 0.5 * (64 + 36 + 1) * DT),
    # A2 x = (5, -2.5), + B u = (6, -1.5)
    ("mr", [-3.0, -1.0], [1.0], 1, [-3.0 + 6 * DT, -1.0 - 1.5 * DT], 0.5 * (9 + 1 + 1) * DT),
    # A3 x = (20.5, 1), + B u = (21.5, 2)
    ("mr", [-1.0, -4.0], [1.0], 2, [-1.0 + 21.5 * DT, -4.0 + 2 * DT], 0.5 * (1 + 16 + 1) * DT),
    # A4 x = (-1, 1), + B u = (0, 2)
    ("mr", [1.0, 1.0], [1.0], 3, [1.0, 1.0 + 2 * DT], 0.5 * (1 + 1 + 1) * DT),
    # flight: (dz, -g, dL, u)
    ("spring", [1.0, 0.0, 0.75, 0.0], [2.0], 0, [1.0, -9.8 * DT, 0.75, 2 * DT], 4.0 * DT),
    # stance: F = 10 * 0.25 + 0.1 * 1.5 = 2.65, F/m - g = 16.7
    ("spring", [0.5, -1.0, 0.75, 0.5], [0.0], 1, [0.5 - DT, -1.0 + 16.7 * DT, 0.75 + 0.5 * DT, 0.5], 0.0),
]


@pytest.mark.parametrize("name,x,u,q,x_next,cost", HAND_STEPS)
def test_euler_step_by_hand(name, x, u, q, x_next, cost):
    got_x, got_q, got_c = one_step(name, x, u)
    assert got_q == q
    np.testing.assert_allclose(got_x, x_next, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got_c, cost, rtol=1e-6, atol=1e-7)


# Points on both sides of every interface and on it; the region named first wins ties.
INTERFACE_POINTS = [
    ("fo", [1.0 + 1e-4], 0), ("fo", [1.0], 1), ("fo", [1.0 - 1e-4], 1),
    ("ex1", [1.0 + 1e-4], 0), ("ex1", [1.0], 1), ("ex1", [1.0 - 1e-4], 1),
    # m12: x2 = -5 (x1 < -5)
    ("mr", [-6.0, -5.001], 0), ("mr", [-6.0, -5.0], 1), ("mr", [-6.0, -4.999], 1),
    # m13: x1 = -5 (x2 < -5)
    ("mr", [-5.001, -6.0], 0), ("mr", [-5.0, -6.0], 2), ("mr", [-4.999, -6.0], 2),
    # m23: x1 = x2
    ("mr", [-3.0, -2.999], 1), ("mr", [-3.0, -3.0], 1), ("mr", [-3.0, -3.001], 2),
    # m24: x1 = -2 (x2 > x1)
    ("mr", [-2.001, 0.0], 1), ("mr", [-2.0, 0.0], 1), ("mr", [-1.999, 0.0], 3),
    # m34: x2 = -2 (x1 > x2)
    ("mr", [0.0, -2.001], 2), ("mr", [0.0, -2.0], 2), ("mr", [0.0, -1.999], 3),
    # lift-off: z = L
    ("spring", [0.8001, 0.0, 0.8, 0.0], 0), ("spring", [0.8, 0.0, 0.8, 0.0], 1),
    ("spring", [0.7999, 0.0, 0.8, 0.0], 1),
]


@pytest.mark.parametrize("name,x,q", INTERFACE_POINTS)
def test_mode_at_interfaces(name, x, q):
    system, params = S.make(name)
    assert int(system.mode(params, jnp.asarray(x, jnp.float32))) == q


def test_first_matching_guard_wins():
    system = S.HybridSystem(
        name="overlap", n_x=1, n_u=1, t_f=0.1,
        guards=(lambda p, x: x[0] > 0.0, lambda p, x: x[0] > -1.0),
        vector_fields=(lambda p, x, u: u, lambda p, x, u: 2 * u, lambda p, x, u: 3 * u),
        stage_costs=lambda p, x, u: u @ u)
    params = S.make_params([0.0], -1.0, 1.0)
    modes = [int(system.mode(params, jnp.array([v]))) for v in (0.5, 0.0, -0.5, -1.0, -2.0)]
    assert modes == [0, 1, 1, 2, 2]


def test_masks_are_one_hot_of_mode():
    system, params = S.make("mr")
    masks = system.masks(params, jnp.array([-3.0, -1.0]))  # region R2
    np.testing.assert_array_equal(masks, [False, True, False, False])


def test_mode_fn_masks_equal_guards():
    fo, params = S.make("fo")
    masked = fo.replace(guards=(), mode_fn=lambda p, x: jnp.stack([x[0] > 1.0, x[0] <= 1.0]))
    xs = jnp.linspace(0.0, 2.0, 41)[:, None]
    chex.assert_trees_all_equal(jax.vmap(lambda x: fo.mode(params, x))(xs),
                                jax.vmap(lambda x: masked.mode(params, x))(xs))


REFERENCE_U0 = {"fo": 25.488, "ex1": 2.000, "mr": 44.169, "spring": 0.901}


@pytest.mark.parametrize("name", sorted(REFERENCE_U0))
def test_reference_cost_u_zero(name):
    system, params = S.make(name)
    traj = S.rollout(system, params, jnp.zeros((system.n_steps, 1)))
    assert abs(float(traj.cost) - REFERENCE_U0[name]) < 1e-3
    assert float(traj.J) == -float(traj.cost)
    chex.assert_shape(traj.states, (system.n_steps + 1, system.n_x))
    chex.assert_shape(traj.modes, (system.n_steps,))


def test_spring_reference_final_state():
    system, params = S.make("spring")
    traj = S.rollout(system, params, jnp.zeros((system.n_steps, 1)))
    z, dz = np.asarray(traj.states[-1, :2])
    assert abs(z - 0.966) < 1e-3 and abs(dz + 0.949) < 1e-3


def test_mr_region_sequence_u_zero():
    system, params = S.make("mr")
    modes = np.asarray(S.rollout(system, params, jnp.zeros((system.n_steps, 1))).modes)
    runs = [int(modes[0])] + [int(m) for a, m in zip(modes[:-1], modes[1:]) if m != a]
    assert runs == [0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 2, 3]
    first_r3 = int(np.argmax(modes == 2))
    assert first_r3 >= 29  # chatters along x2 = -5 until then
    with jax.enable_x64(True):
        system64, params64 = S.make("mr")
        modes64 = S.rollout(system64, params64, jnp.zeros((system64.n_steps, 1))).modes
        assert params64.x0.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(modes64), modes)


@pytest.mark.parametrize("name", ["fo", "mr", "spring"])
def test_vmapped_rollouts_equal_loop_and_jit_equals_eager(name):
    system, params = S.make(name)
    controls = jax.random.uniform(jax.random.PRNGKey(1), (4, system.n_steps, 1),
                                  minval=-3.0, maxval=3.0)
    batched = jax.jit(jax.vmap(lambda c: S.rollout(system, params, c)))(controls)
    for i in range(4):
        eager = S.rollout(system, params, controls[i])
        np.testing.assert_allclose(batched.states[i], eager.states, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(batched.modes[i], eager.modes)
        np.testing.assert_allclose(batched.cost[i], eager.cost, rtol=1e-5)


def test_vmap_over_params():
    system, params = S.make("spring")
    masses = jnp.array([0.1, 0.2, 0.3])
    batch = jax.vmap(lambda m: params.replace(consts={**params.consts, "m": m}))(masses)
    zeros = jnp.zeros((system.n_steps, 1))
    costs = jax.vmap(lambda p: S.rollout(system, p, zeros).cost)(batch)
    for m, c in zip(masses, costs):
        single = params.replace(consts={**params.consts, "m": m})
        np.testing.assert_allclose(c, S.rollout(system, single, zeros).cost, rtol=1e-6)
    assert len(set(np.round(np.asarray(costs), 4))) == 3


@pytest.mark.parametrize("name", ["fo", pytest.param("mr", marks=pytest.mark.slow),
                                  pytest.param("spring", marks=pytest.mark.slow)])
def test_grad_matches_finite_differences(name):
    with jax.enable_x64(True):
        system, params = S.make(name)
        u = jax.random.uniform(jax.random.PRNGKey(0), (system.n_steps, 1), jnp.float64, -1.0, 1.0)
        roll = jax.jit(lambda c: S.rollout(system, params, c))   # one program for the 21 rollouts
        grad = np.asarray(jax.jit(jax.grad(lambda c: roll(c).cost))(u))
        base_modes = np.asarray(roll(u).modes)
        eps = 1e-6
        checked = 0
        for k in range(0, system.n_steps, max(1, system.n_steps // 10)):
            e = jnp.zeros_like(u).at[k, 0].set(eps)
            up, um = roll(u + e), roll(u - e)
            if not (np.array_equal(up.modes, base_modes) and np.array_equal(um.modes, base_modes)):
                continue  # the perturbation crosses an interface: C is not smooth there
            fd = (float(up.cost) - float(um.cost)) / (2 * eps)
            np.testing.assert_allclose(grad[k, 0], fd, rtol=1e-5, atol=1e-8)
            checked += 1
        assert checked >= 5


def test_env_reset_step_and_rewards_sum_to_minus_cost():
    system, params = S.make("spring")
    key = jax.random.PRNGKey(0)
    obs, state = system.reset(key, params)
    np.testing.assert_allclose(obs, [1.0, 0.0, 0.75, 0.0, 0.0])
    controls = 0.5 * jnp.sin(jnp.arange(system.n_steps))[:, None]
    rewards, dones, modes = [], [], []
    step = jax.jit(system.step)
    for k in range(system.n_steps):
        obs, state, r, d, info = step(key, state, controls[k], params)
        rewards.append(float(r))
        dones.append(bool(d))
        modes.append(int(info["mode"]))
    traj = S.rollout(system, params, controls)
    np.testing.assert_allclose(sum(rewards), -float(traj.cost), rtol=1e-5)
    assert dones == [False] * (system.n_steps - 1) + [True]
    assert modes == np.asarray(traj.modes).tolist()
    np.testing.assert_allclose(obs[-1], system.t_f, rtol=1e-6)


def test_env_clips_actions_and_perturbs_x0():
    system, params = S.make("fo")
    _, state = system.reset(jax.random.PRNGKey(0), params)
    _, s1, r, _, info = system.step(None, state, jnp.array([100.0]), params)
    assert float(info["u"][0]) == 10.0
    np.testing.assert_allclose(s1.x, [2.0 + (4.0 + 10.0) * DT], rtol=1e-6)
    noisy = params.replace(x0_noise=jnp.asarray(0.1))
    x0s = jax.vmap(lambda k: system.reset(k, noisy)[1].x)(jax.random.split(jax.random.PRNGKey(1), 500))
    assert 0.08 < float(jnp.std(x0s)) < 0.12 and abs(float(jnp.mean(x0s)) - 2.0) < 0.02


def test_closed_loop_rollout_equals_open_loop_replay():
    system, params = S.make("mr")
    policy = lambda obs: jnp.tanh(obs[:1] + obs[1:2]) * 3.0 - obs[2:]
    closed = S.rollout_policy(system, params, policy)
    replay = S.rollout(system, params, closed.controls)
    np.testing.assert_allclose(closed.cost, replay.cost, rtol=1e-6)
    np.testing.assert_array_equal(closed.modes, replay.modes)


def test_switch_times():
    assert S.switch_times([0, 0, 1, 1, 1, 0], 0.01) == [(0.02, 0, 1), (0.05, 1, 0)]
    assert S.switch_times([1, 1, 1], 0.01) == []


# ---- bad input ---------------------------------------------------------------------

def test_unknown_plant_lists_known_ones():
    with pytest.raises(ValueError, match="unknown plant 'hopper'.*ex1, fo, mr, spring"):
        S.make("hopper")


def test_module_attribute_paths():
    system, _ = S.make("prl_jax.systems.fo:make")
    assert system.name == "fo"
    with pytest.raises(ValueError, match="cannot import module"):
        S.make("no_such_module_xyz:plant")
    with pytest.raises(ValueError, match="has no attribute 'nope'"):
        S.make("prl_jax.systems.fo:nope")


def test_wrong_control_shape():
    system, params = S.make("fo")
    with pytest.raises(ValueError, match=r"controls have shape \(50, 1\), expected \(N, n_u\) = \(100, 1\)"):
        S.rollout(system, params, jnp.zeros((50, 1)))


@pytest.mark.parametrize("changes,msg", [
    ({"dt": 0.0}, "dt must be > 0"), ({"dt": -0.01}, "dt must be > 0"),
    ({"t_f": 1.005}, "not a multiple of dt"), ({"t_f": 0.0}, "t_f must be > 0"),
])
def test_bad_horizon(changes, msg):
    system, _ = S.make("fo")
    with pytest.raises(ValueError, match=msg):
        system.replace(**changes)


@pytest.mark.parametrize("x0,msg", [([float("nan")], "x0 is not finite"),
                                    ([1.0, 2.0], r"x0 has shape \(2,\), expected \(1,\)")])
def test_bad_params(x0, msg):
    system, params = S.make("fo")
    with pytest.raises(ValueError, match=msg):
        S.validate_params(system, params.replace(x0=jnp.asarray(x0)))


@pytest.mark.parametrize("noise", [float("nan"), -1.0, [0.1, 0.2, 0.3]])
def test_a_bad_x0_noise_is_refused_by_name(noise):
    system, params = S.make("fo")
    with pytest.raises(ValueError, match=r"plant 'fo': x0_noise must be finite and >= 0, a scalar or \(1,\)"):
        S.validate_params(system, params.replace(x0_noise=jnp.asarray(noise)))
    S.validate_params(system, params.replace(x0_noise=jnp.asarray([0.2])))  # per coordinate: fine


def test_int_parameters_and_a_policy_of_the_wrong_shape_are_named():
    system, params = S.make("fo")
    with pytest.raises(ValueError, match=r"x0 must be a float array, got dtype int32 \(write 2.0, not 2\)"):
        S.validate_params(system, params.replace(x0=jnp.asarray([2], jnp.int32)))
    with pytest.raises(ValueError, match=r"the policy returned shape \(3,\); expected \(1,\) actions"):
        S.rollout_policy(system, params, lambda obs: jnp.ones(3))
    assert float(S.rollout_policy(system, params, lambda obs: jnp.zeros(())).cost) == pytest.approx(25.4876, abs=1e-3)


def test_check_refuses_what_it_cannot_sample_from():
    system, params = S.make("fo")
    with pytest.raises(ValueError, match="check: n_samples must be an int >= 8, got 0"):
        S.check(system, params, n_samples=0)
    with pytest.raises(TypeError, match=r"check: system must be a HybridSystem \(systems.make\(name\)\[0\]\), got str"):
        S.check("fo", params)


def test_bad_structure():
    with pytest.raises(ValueError, match="3 guards for 2 regions"):
        S.HybridSystem(name="bad", n_x=1, n_u=1, guards=(None,) * 3,
                       vector_fields=(None, None), stage_costs=None)
    # each named before the plant check runs (they were accepted, or failed deep inside)
    f, L, g = (lambda p, x, u: u), (lambda p, x, u: 0.0), (lambda p, x: x[0] > 0)
    base = dict(name="bad", n_x=1, n_u=1, guards=(g,), vector_fields=(f, f), stage_costs=L)
    for changes, error, says in [({"dt": "0.01"}, TypeError, "dt must be a number, got '0.01'"),
                                 ({"guards": None}, TypeError, "guards must be a tuple of functions, got NoneType"),
                                 ({"vector_fields": (f, 3)}, TypeError, "vector_fields[1] is not a function, got int"),
                                 ({"region_names": "ab"}, TypeError, "region_names must be a tuple of names"),
                                 ({"n_x": True}, ValueError, "n_x and n_u must be positive ints"),
                                 ({"name": 7}, TypeError, "name must be a str, got 7")]:
        with pytest.raises(error, match=re.escape(says)):
            S.HybridSystem(**{**base, **changes})


@pytest.mark.slow
def test_check_passes_paper_plants():
    for name in S.names():
        report = S.check(*S.make(name))
        assert report.ok, str(report)


def test_a_passed_plant_is_remembered_on_disk_until_the_checker_is_edited(tmp_path, monkeypatch):
    checker = importlib.import_module("prl_jax.systems.check")   # the package's `check` is the function
    runs, real = [], checker.check
    monkeypatch.setattr(checker, "check", lambda *a: runs.append(a) or real(*a))
    plant = lq_plant()
    for fresh_process, digest, ran in ((1, "a", 1), (1, "a", 1), (0, "a", 1), (1, "b", 2)):
        if fresh_process:
            monkeypatch.setattr(checker, "_PASSED", set())
        monkeypatch.setattr(checker, "checker_digest", lambda: digest)
        assert checker.require_ok(*plant, str(tmp_path)) == []
        assert len(runs) == ran
    assert len(list((tmp_path / "checked").iterdir())) == 2   # a marker per checker
    assert checker.require_ok(*plant, None) == [] and len(runs) == 2   # the process remembers it too


def test_check_reports_python_branching_and_bad_outputs():
    def branching_guard(p, x):
        if x[0] > 1.0:  # Python branching on a traced value
            return True
        return False

    base = dict(name="user", n_x=1, n_u=1, t_f=0.1, stage_costs=lambda p, x, u: u @ u)
    params = S.make_params([0.5], -1.0, 1.0)
    report = S.check(S.HybridSystem(guards=(branching_guard,),
                                    vector_fields=(lambda p, x, u: u, lambda p, x, u: -u), **base), params)
    assert not report.ok and "Python branching" in str(report) and "guard 0" in str(report)

    report = S.check(S.HybridSystem(guards=(), vector_fields=(lambda p, x, u: jnp.ones(2),),
                                    **base), params)
    assert "vector field 0" in str(report) and "shape (2,)" in str(report)

    report = S.check(S.HybridSystem(guards=(), vector_fields=(lambda p, x, u: jnp.log(x - 10.0),),
                                    **base), params)
    assert "non-finite output" in str(report)

    report = S.check(S.HybridSystem(guards=(), mode_fn=lambda p, x: jnp.int32(3),
                                    vector_fields=(lambda p, x, u: u, lambda p, x, u: -u),
                                    **base), params)
    assert "index out of range [0, 2)" in str(report)
    # an index vector, or a fractional "index", is refused by name (it used to crash the
    # check with a numpy IndexError, or to be truncated to an int)
    for bad, says in ((lambda p, x: jnp.array([0, 1]), "int32 of shape (2,)"),
                      (lambda p, x: jnp.clip(x[0] * 0.4, 0.0, 1.9), "float32 of shape ()")):
        report = S.check(S.HybridSystem(guards=(), mode_fn=bad, vector_fields=(lambda p, x, u: u, lambda p, x, u: -u),
                                        **base), params)
        assert not report.ok and f"mode_fn returned {says}; return an integer index" in str(report), str(report)


@pytest.mark.parametrize("name", ["mr", pytest.param("fo", marks=pytest.mark.slow),
                                  pytest.param("spring", marks=pytest.mark.slow)])
def test_check_judges_a_good_plant_in_one_program_as_each_function_alone(name, monkeypatch):
    """``check`` runs every function in one program; only where that raises does it try
    each on its own (``_try``), to say which. Both ways give the same report."""
    check_module = importlib.import_module("prl_jax.systems.check")   # the package's `check` is the function
    system, params = S.make(name)
    tried, real = [], check_module._try
    monkeypatch.setattr(check_module, "_try", lambda *a: tried.append(a[0]) or real(*a))
    one = S.check(system, params)
    assert one.ok and tried == []
    monkeypatch.setattr(check_module, "_all_outputs", lambda *a: None)
    alone = S.check(system, params)
    assert len(tried) > 5 and str(alone) == str(one)
    assert (alone.passed, alone.warnings, alone.regions_sampled) == (one.passed, one.warnings, one.regions_sampled)


def test_check_reports_a_bad_plant_that_raises_nothing_alike_in_one_program_and_function_by_function(monkeypatch):
    """A NaN vector field and a margin of the wrong sign raise nothing, so the one program
    runs to the end: its report names them as each function on its own does."""
    check_module = importlib.import_module("prl_jax.systems.check")
    system, params = S.make("fo")
    nan_field = system.replace(vector_fields=(system.vector_fields[0], lambda p, x, u: jnp.log(x - 10.0)))
    wrong_margin = system.replace(margins=(lambda p, x: 1.0 - x[0],))
    real = check_module._all_outputs
    for plant, says in ((nan_field, "vector field 1 (R2: x<=1): non-finite output"),
                        (wrong_margin, "margin 0 (R1: x>1): its sign disagrees")):
        monkeypatch.setattr(check_module, "_all_outputs", real)
        one = S.check(plant, params)
        monkeypatch.setattr(check_module, "_all_outputs", lambda *a: None)
        alone = S.check(plant, params)
        assert not one.ok and says in str(one), str(one)
        assert (one.problems, one.passed, one.regions_sampled) == (alone.problems, alone.passed, alone.regions_sampled)


def test_register_rejects_duplicates_and_accepts_user_plants():
    with pytest.raises(ValueError, match="already registered"):
        S.register("fo", S.fo.make)
    S.register("fo-copy-for-test", S.fo.make(), overwrite=True)
    assert "fo-copy-for-test" in S.names()
    system, _ = S.make("fo-copy-for-test")
    assert system.name == "fo"


def test_single_region_plant():
    lq, params = lq_plant(t_f=0.05)
    traj = S.rollout(lq, params, jnp.zeros((5, 1)))
    xs = 1.01 ** np.arange(6)
    np.testing.assert_allclose(traj.states[:, 0], xs, rtol=1e-6)
    np.testing.assert_allclose(traj.cost, 0.5 * np.sum(xs[:5] ** 2) * 0.01, rtol=1e-6)
    np.testing.assert_array_equal(traj.modes, 0)
    assert S.check(lq, params).ok


@pytest.mark.slow
def test_check_reaches_regions_far_from_x0():
    """x0 = 2 and a region below x = -1, 3 units away, whose vector field is NaN: the check
    samples there and says so."""
    far = S.HybridSystem(name="far", n_x=1, n_u=1, t_f=1.0, guards=(lambda p, x: x[0] > -1.0,),
                         vector_fields=(lambda p, x, u: -x + u, lambda p, x, u: jnp.sqrt(x - 10.0)),
                         stage_costs=lambda p, x, u: x @ x)
    report = S.check(far, S.make_params([2.0], -1.0, 1.0))
    assert not report.ok and "vector field 1 (R2): non-finite output" in str(report)
    assert report.regions_sampled["R2"] > 0
    for name in S.names():  # every region of the paper's plants is sampled
        report = S.check(*S.make(name))
        assert all(v > 0 for v in report.regions_sampled.values()), str(report)


def test_check_reports_unreached_regions_and_margin_signs():
    unreachable = S.HybridSystem(name="u", n_x=1, n_u=1, t_f=0.1, guards=(lambda p, x: x[0] > 1e6,),
                                 vector_fields=(lambda p, x, u: u, lambda p, x, u: u),
                                 stage_costs=lambda p, x, u: u @ u)
    report = S.check(unreachable, S.make_params([0.0], -1.0, 1.0))
    assert report.ok and "no sampled state fell in region(s) R1" in str(report)
    system, params = S.make("fo")
    wrong = system.replace(margins=(lambda p, x: 1.0 - x[0],))  # sign flipped
    report = S.check(wrong, params)
    assert not report.ok and "margin 0 (R1: x>1): its sign disagrees" in str(report)


# ---- margins derived from guards (S.margins) ------------------------------------------

@pytest.mark.parametrize("name", ["fo", "mr", "spring"])
def test_margins_derived_from_the_guards_are_the_hand_written_ones(name):
    """fo, mr and spring give margins by hand; derived from their guards alone (comparisons
    joined by &) they are the same numbers, so a plant without them refines alike."""
    system, params = S.make(name)
    bare = dataclasses.replace(system, margins=None)
    derived = S.with_margins(bare, params)
    assert S.with_margins(system, params) is system          # its own margins are kept
    xs = 6.0 * jax.random.normal(jax.random.PRNGKey(0), (400, system.n_x))
    for own, new in zip(system.margins, derived.margins, strict=True):
        a = jax.vmap(lambda x: own(params, x))(xs)
        b = jax.jit(jax.vmap(lambda x: new(params, x)))(xs)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_derived_margins_follow_and_or_not_all_and_nested_functions():
    system, params = S.make("fo")
    x = jnp.array([3.0, 2.0, 1.5])
    margin = lambda g: float(S.derive_margin(g, params, 3)(params, x))
    assert margin(lambda p, x: (x[0] > 1.0) & (x[1] <= 2.5)) == pytest.approx(min(2.0, 0.5))
    assert margin(lambda p, x: (x[0] < 1.0) | ~(x[2] > 2.0)) == pytest.approx(max(-2.0, 0.5))
    assert margin(lambda p, x: jnp.all(x > 1.0)) == pytest.approx(0.5)
    assert margin(lambda p, x: jnp.any(x >= 2.5)) == pytest.approx(0.5)
    assert margin(jax.jit(lambda p, x: x[0] - x[1] > p.x0[0])) == pytest.approx(1.0 - float(params.x0[0]))


@pytest.mark.parametrize("guard, why", [
    (lambda p, x: x[0] == 1.0, "`eq`"),
    (lambda p, x: (x[0] > 0).astype(jnp.float32) > 0.5, "`convert_element_type`"),
    (lambda p, x: jnp.where(x[0] > 0, x[1], 0.0) > 1.0, "`select_n`"),
])
def test_a_guard_without_a_margin_is_refused_naming_what_it_decides_through(guard, why):
    system, params = S.make("fo")
    bare = dataclasses.replace(system, guards=(guard,), margins=None)
    with pytest.raises(ValueError, match=f"plant 'fo' gives no margins and guard 0 \\(R1: x>1\\) has none to derive: "
                                         f"its result comes through {why}, which has no margin"):
        S.with_margins(bare, params)
    with pytest.raises(ValueError, match="it returns float32\\[\\], not one boolean"):
        S.with_margins(dataclasses.replace(system, guards=(lambda p, x: x[0],), margins=None), params)
    by_mode = dataclasses.replace(system, guards=(), mode_fn=lambda p, x: x[0] > 1.0, margins=None)
    with pytest.raises(ValueError, match="its regions come from mode_fn, not guards"):
        S.with_margins(by_mode, params)
