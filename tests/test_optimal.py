"""optimal.solve: discrete optima against an independent DP, the paper's continuous
values, Riccati, constant-control baselines, and the float32 replay of what it returns."""

import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import lq_plant

from prl_jax import systems as S
from prl_jax.optimal import Solution, solve, solver
from prl_jax.optimal import __main__ as cli
from prl_jax.optimal.solver import _neighbours, check_dp_budget, dp_bytes

# its tests share expensive module/session fixtures: one xdist worker runs them all
pytestmark = pytest.mark.xdist_group("optimal")

PAPER = {"ex1": (0.4694, 1.0209), "fo": (0.3132, 6.5274)}  # (tau, C), paper Fig. 1


@pytest.fixture(scope="session")
def solved():
    """Each plant solved once at dt = 0.01 (default float32 params, as a user calls it)."""
    cache = {}

    def get(name):
        if name not in cache:
            system, params = S.make(name)
            cache[name] = (system, params, solve(system, params))
        return cache[name]
    return get


@pytest.fixture(scope="session")
def fine(solved):
    """fo and ex1 at dt = 0.001, continued from the dt = 0.01 optimum."""
    cache = {}

    def get(name):
        if name not in cache:
            system, params, coarse = solved(name)
            cache[name] = solve(system.replace(dt=0.001), params, init=coarse.controls,
                                dp=False, constants=False, n_random=0)
        return cache[name]
    return get


# ---- an independent dynamic programme for the 1-D plants (numpy, float64) -------------------

FIELDS = {"fo": lambda x, u: np.where(x > 1.0, 2.0 * x + u, -x + u),
          "ex1": lambda x, u: np.where(x > 1.0, 2.0 * u, u)}


def numpy_dp(name, dt=0.01, n_x=4001, n_u=401):
    """Backward DP on x in [-1, 15] with np.interp, then the greedy policy replayed with
    the true dynamics; returns (C of that replay, its switching step)."""
    f = FIELDS[name]
    cost = lambda x, u: 0.5 * (x * x + u * u)
    n = int(round(1.0 / dt))
    xs, us = np.linspace(-1.0, 15.0, n_x), np.linspace(-10.0, 10.0, n_u)
    X, U = np.meshgrid(xs, us, indexing="ij")
    nxt, stage = X + f(X, U) * dt, cost(X, U) * dt
    values = [np.zeros(n_x)]
    for _ in range(n):
        values.append((stage + np.interp(nxt, xs, values[-1])).min(axis=1))
    values = values[::-1]
    fine_u = np.linspace(-10.0, 10.0, 8001)
    x, c, first_r2 = 2.0, 0.0, None
    for k in range(n):
        q = cost(x, fine_u) * dt + np.interp(x + f(x, fine_u) * dt, xs, values[k + 1])
        u = fine_u[np.argmin(q)]
        if first_r2 is None and x <= 1.0:
            first_r2 = k
        c += cost(x, u) * dt
        x = x + f(x, u) * dt
    return c, first_r2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fo", "ex1"])
def test_discrete_optimum_matches_independent_dp(solved, name):
    system, params, sol = solved(name)
    c_dp, k_dp = numpy_dp(name)
    assert abs(sol.cost - c_dp) / c_dp < 0.005
    assert sol.cost <= c_dp * (1 + 1e-5)  # the DP policy is feasible, so it cannot be better
    (t, a, b), = sol.switch_times  # one switch, R1 -> R2, at the DP's step (+-1)
    assert (a, b) == (0, 1) and abs(round(t / system.dt) - k_dp) <= 1


@pytest.mark.slow
def test_fo_escapes_the_gradient_trap(solved):
    system, params, sol = solved("fo")
    assert abs(sol.cost - 6.600) < 2e-3           # the optimum, crossing x = 1 at t = 0.32
    assert sol.candidates["gradient"] > 6.9       # every gradient start: C ~ 6.94, no crossing
    assert sol.method.startswith("dp") and 1 <= sol.n_agree <= sol.n_starts
    x = sol.states[:-1, 0]
    k = int(np.argmax(x <= 1.0))
    assert sol.switch_times[0][0] == pytest.approx(k * system.dt)
    # the optimum touches the interface; what is returned keeps a margin on the R2 side
    assert 0.0 < 1.0 - x[k] < 1e-3 and 1.0 - x[k] >= 0.5 * sol.margin


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fo", "ex1", "mr"])
def test_returned_controls_reproduce_reported_cost(solved, name):
    system, params, sol = solved(name)
    u = jnp.asarray(sol.controls)
    assert u.dtype == jnp.float32 and sol.controls.shape == (system.n_steps, system.n_u)
    eager = S.rollout(system, params, u)
    jitted = jax.jit(lambda c: S.rollout(system, params, c))(u)
    assert float(eager.cost) == sol.cost
    np.testing.assert_allclose(float(jitted.cost), sol.cost, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(eager.modes), sol.modes)
    np.testing.assert_array_equal(np.asarray(jitted.modes), sol.modes)
    np.testing.assert_allclose(sol.cost, sol.cost64, rtol=2e-6)
    with jax.enable_x64(True):
        s64, p64 = S.make(name)
        tr64 = S.rollout(s64, p64, jnp.asarray(sol.controls, jnp.float64))
        np.testing.assert_array_equal(np.asarray(tr64.modes), sol.modes)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fo", "ex1"])
def test_continuous_limit_matches_paper(solved, fine, name):
    tau, c_paper = PAPER[name]
    coarse, sol = solved(name)[2], fine(name)
    assert sol.dt == 0.001 and len(sol.switch_times) == 1
    assert abs(sol.switch_times[0][0] - tau) <= 2e-3             # within two steps
    assert abs(sol.cost - c_paper) / c_paper < 2e-3
    err_coarse, err_fine = coarse.cost - c_paper, sol.cost - c_paper
    assert err_coarse > 0 and 0.05 < err_fine / err_coarse < 0.2  # first order in dt
    richardson = (10 * sol.cost - coarse.cost) / 9                # Euler: C(dt) = C + a dt + ...
    assert abs(richardson - c_paper) / c_paper < 5e-4
    # the controls, upsampled, are still a valid discrete solution in float32
    system, params, _ = solved(name)
    replay = S.rollout(system.replace(dt=0.001), params, jnp.asarray(sol.controls))
    assert float(replay.cost) == sol.cost


@pytest.mark.slow
def test_mr_beats_constant_controls_with_consistent_modes(solved):
    system, params, sol = solved("mr")
    levels = jnp.linspace(-10.0, 10.0, 201)
    const = jax.vmap(lambda c: S.rollout(system, params, jnp.full((system.n_steps, 1), c)).cost)(levels)
    zero = float(S.rollout(system, params, jnp.zeros((system.n_steps, 1))).cost)
    assert abs(zero - 44.169) < 1e-3
    assert sol.cost < float(jnp.min(const)) and sol.cost < zero
    assert sol.cost < 21.15                      # the prototype's C* ~ 21.1
    modes_of_states = jax.vmap(lambda x: system.mode(params, x))(jnp.asarray(sol.states[:-1]))
    np.testing.assert_array_equal(np.asarray(modes_of_states), sol.modes)
    assert sol.switch_times == S.switch_times(sol.modes, system.dt)
    assert [(a, b) for _, a, b in sol.switch_times] == [(0, 1), (1, 2), (2, 3)]  # R1 R2 R3 R4


def _lq(dt=0.01):
    """One region: dx/dt = a x + b u, L = (q x^2 + r u^2)/2, psi = s x^2 / 2, wide bounds."""
    return lq_plant(a=0.5, b=1.0, q=1.0, r=0.5, s=2.0, x0=1.5, bound=100.0, dt=dt)


def test_lq_solver_equals_discrete_lqr(monkeypatch):
    from prl_jax.compilation_cache import cache_dir
    from prl_jax.optimal import solver
    turned_on, real_on = [], solver.use_compilation_cache
    monkeypatch.setattr(solver, "use_compilation_cache", lambda: turned_on.append(1) or real_on())
    checked, real_check = [], solver.require_ok
    monkeypatch.setattr(solver, "require_ok", lambda *a: checked.append(a[2:]) or real_check(*a))
    system, params = _lq()
    dt, (a, b, q, r, s) = system.dt, (0.5, 1.0, 1.0, 0.5, 2.0)
    A, B, Q, R = 1 + a * dt, b * dt, q * dt, r * dt
    P = s
    for _ in range(system.n_steps):  # discrete Riccati recursion, by hand
        P = Q + A * A * P - (A * B * P) ** 2 / (R + B * B * P)
    sol = solve(system, params, init=np.zeros((10, 1)), dp=False, constants=False, n_random=0)
    assert turned_on  # JAX's persistent cache, as run turns it on: a later process's solve compiles less
    assert checked == [(cache_dir(),)]   # and a plant that passed is remembered there
    np.testing.assert_allclose(sol.cost, 0.5 * P * 1.5 ** 2, rtol=1e-5)
    assert sol.switch_times == [] and set(sol.modes.tolist()) == {0}


@pytest.mark.slow
def test_verbose_logs_the_stages_of_that_call_only(capsys):
    from prl_jax.optimal.solver import logger
    system, params = _lq()
    quiet = dict(init=np.zeros((10, 1)), dp=False, constants=False, n_random=0)
    solve(system, params, verbose=True, **quiet)
    assert "C = " in capsys.readouterr().err
    assert not logger.handlers
    solve(system, params, **quiet)
    assert capsys.readouterr().err == ""


def _hand_solution() -> Solution:
    """A Solution as ``solve`` returns one for fo (a switch R1 -> R2 at t = 0.32), made by
    hand: the tests of what reads a Solution need no solve."""
    modes = np.array([0] * 32 + [1] * 68, np.int32)
    return Solution(cost=6.6, controls=np.linspace(-1.0, 0.0, 100, dtype=np.float32)[:, None],
                    states=np.linspace(2.0, 0.5, 101, dtype=np.float32)[:, None], modes=modes,
                    switch_times=S.switch_times(modes, 0.01), method="dp", n_agree=3, n_starts=4, cost64=6.6000001,
                    margin=0.01, plant="fo", dt=0.01, seconds=1.5, candidates={"dp": 6.6, "gradient": float("inf")})


def test_solution_json_round_trip():
    sol = _hand_solution()
    d = json.loads(json.dumps(sol.to_dict()))
    assert d["candidates"] == {"dp": 6.6, "gradient": None}  # strict JSON: no Infinity
    back = Solution.from_dict(d)
    assert back.cost == sol.cost and back.method == sol.method and back.n_agree == sol.n_agree
    np.testing.assert_array_equal(back.controls, sol.controls)
    assert back.controls.dtype == np.float32
    np.testing.assert_array_equal(back.modes, sol.modes)
    assert back.switch_times == sol.switch_times == [(pytest.approx(0.32), 0, 1)]
    assert back.candidates["dp"] == 6.6 and np.isnan(back.candidates["gradient"])
    with pytest.raises(ValueError, match="missing keys"):
        Solution.from_dict({"cost": 1.0})


def test_neighbour_moves():
    s = np.array([0, 0, 0, 0, 1, 1, 0, 1, 1, 1, 1, 1], np.int32)
    nb = {tuple(x) for x in _neighbours(s, shifts=(1,))}
    assert (0, 0, 0, 0, 0, 1, 0, 1, 1, 1, 1, 1) in nb       # switch at 4 one step later
    assert (0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1) in nb       # the one-step run merged
    assert (0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1) in nb       # cluster 4..7 -> one switch at 5
    assert tuple(s) not in nb and all(x[0] == 0 for x in nb)


def test_bad_input():
    system, params = S.make("fo")
    with pytest.raises(ValueError, match="dp must be"):
        solve(system, params, dp="yes")
    with pytest.raises(ValueError, match="margin must be > 0"):
        solve(system, params, margin=0.0)
    with pytest.raises(ValueError, match="no starts"):
        solve(system, params, dp=False, constants=False, n_random=0)
    with pytest.raises(ValueError, match=r"x0 has shape"):
        solve(system, params.replace(x0=jnp.zeros(2)))
    # options out of range and a non-finite start, named (they were accepted silently)
    for kw, says in [({"n_random": -1}, "n_random must be an integer >= 0, got -1"),
                     ({"n_polish": 0}, "n_polish must be an integer >= 1, got 0"),
                     ({"init": np.full((10, 1), np.nan)}, "with non-finite values"),
                     ({"init": np.zeros((10, 2))}, "shape (steps, n_u) = (steps, 1), got shape (10, 2)"),
                     # the DP's size, named before any work (these failed deep inside, or ran out
                     # of memory after 19 s)
                     ({"dp_budget": -1}, "dp_budget must be a finite number > 0 (grid points x controls x steps), "
                                         "got -1"),
                     ({"dp_budget": float("nan"), "dp": False}, "dp_budget must be a finite number > 0"),
                     ({"dp_budget": "big"}, "dp_budget must be a finite number > 0"),
                     ({"dp_budget": 1e15}, "solve: dp_budget=1e+15 makes the grid DP of plant 'fo' need about")]:
        with pytest.raises(ValueError, match=re.escape(says)):
            solve(system, params, **kw)
    # fo's grid DP at the default budget: 1411 points x 283 controls of 100 steps, by hand
    points, controls = 5 * int(math.sqrt(4e7 / 100 / 5)) + 1, int(math.sqrt(4e7 / 100 / 5)) | 1
    assert (points, controls) == (1411, 283)
    assert dp_bytes(system, 4e7) == 8 * points * controls * (1 + 3 + 4) + 8 * points * 102
    check_dp_budget(system, 1e11, used=False)        # a budget the solve does not use is not sized
    with pytest.raises(ValueError, match=r"need about 59.7 GB of memory, more than the 10.0 GB available"):
        check_dp_budget(system, 1e11, available=10 * 2 ** 30)


def test_cli_prints_optimum_switches_and_method(monkeypatch, capsys, tmp_path):
    sol = _hand_solution()
    from prl_jax.optimal import solver
    monkeypatch.setattr(solver, "solve", lambda *a, **k: sol)
    out_json = tmp_path / "fo.json"
    assert cli.main(["fo", "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "C* = 6.600000" in out and "method: dp; 3 of 4 starts agree" in out
    assert "0.3200: R1: x>1 -> R2: x<=1" in out
    assert json.loads(out_json.read_text())["fo"]["cost"] == sol.cost
    with pytest.raises(SystemExit) as e:
        cli.main(["no-such-plant"])
    assert e.value.code == 2 and "unknown plant" in capsys.readouterr().err


def test_the_replay_in_the_callers_precision_takes_plants_that_make_their_own_constants():
    """``solve`` works in float64 and replays in the caller's precision: a plant whose
    vector field builds an array (``jnp.array([0.0, -0.5])``, JAX's default float) must get
    float32 there, as in training (it used to get float64 and break the float32 scan)."""
    system = S.HybridSystem(
        name="consts", n_x=2, n_u=1, t_f=0.1, dt=0.01, guards=(),
        vector_fields=(lambda p, x, u: jnp.array([0.0, -0.5]) + u[0],), stage_costs=lambda p, x, u: x @ x)
    params = S.make_params([1.0, 0.0], -1.0, 1.0)
    with jax.enable_x64(True):
        tr, same = solver._replay_user(system, params, np.zeros((10, 1)))
    assert tr.states.dtype == np.float32 and same
    np.testing.assert_allclose(tr.states[-1], [1.0, -0.05], rtol=1e-6)
