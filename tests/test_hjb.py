"""prl_jax.hjb: residuals of exact (Riccati) and wrong value functions, the discrete Bellman
residual, critic- and DP-based values, the interface jump (Theorem III.1), statistics and
the heat map."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from prl_jax import hjb
from prl_jax import systems as S
from prl_jax.plots.hjb import interfaces_1d, residual_map

# its tests share expensive module/session fixtures: one xdist worker runs them all
pytestmark = pytest.mark.xdist_group("hjb")

A, B, Q, R, S_T, X0 = 0.5, 1.0, 1.0, 0.5, 2.0, 1.5


def lq_plant(dt=0.01):
    """dx/dt = a x + b u, L = (q x^2 + r u^2)/2, psi = s x^2/2; bounds wide enough never to
    bind on the points used here."""
    return helpers.lq_plant(a=A, b=B, q=Q, r=R, s=S_T, x0=X0, bound=100.0, dt=dt)


def riccati_p(t):
    """Closed form of -P' = 2aP + q - (b^2/r) P^2, P(1) = s: with y = 1/(P - P+),
    y' = -k - k (P+ - P-) y is linear (k = b^2/r, P+- the roots)."""
    k = B * B / R
    root = np.sqrt(A * A + k * Q)
    p_plus, p_minus = (A + root) / k, (A - root) / k
    d = p_plus - p_minus
    y = -1.0 / d + (1.0 / (S_T - p_plus) + 1.0 / d) * jnp.exp(k * d * (1.0 - t))
    return p_plus + 1.0 / y


def riccati_v(x, t):
    return 0.5 * riccati_p(t) * x @ x


def riccati_mu(obs):
    return -riccati_p(obs[-1]) * B / R * obs[:1]


@pytest.fixture(scope="module")
def lq():
    """The plant in float64, shared so that checks of the same V compile once."""
    with jax.enable_x64(True):
        return lq_plant()


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def grid_points():
    xs = jnp.repeat(jnp.linspace(-2.0, 2.0, 9), 11)[:, None]
    ts = jnp.tile(jnp.linspace(0.0, 1.0, 11), 9)
    return xs, ts


def test_riccati_value_solves_hjb_and_wrong_values_do_not(x64, lq):
    system, params = lq
    xs, ts = grid_points()
    # the closed form satisfies its ODE (finite differences), so V is the exact value
    t = jnp.linspace(0.05, 0.95, 7)
    dp = (riccati_p(t + 1e-6) - riccati_p(t - 1e-6)) / 2e-6
    np.testing.assert_allclose(-dp, 2 * A * riccati_p(t) + Q - B * B / R * riccati_p(t) ** 2, rtol=1e-7)
    for method in ("auto", "search"):   # closed form (+ search), and search alone
        r = hjb.residual(riccati_v, system, params, xs, ts, method=method)
        assert r.shape == (99,) and float(jnp.max(jnp.abs(r))) < 1e-9
    terms = hjb.hjb_terms(riccati_v, system, params, xs, ts)
    np.testing.assert_allclose(terms.u[:, 0], -riccati_p(ts) * B / R * xs[:, 0], rtol=1e-9, atol=1e-9)
    # 20 % too high: by hand R = x^2 (1.2 P' + q + 2.4 a P - 1.44 k P^2) / 2
    wrong = lambda x, t: 1.2 * riccati_v(x, t)
    r = hjb.residual(wrong, system, params, xs, ts)
    p = riccati_p(ts)
    dp = -(2 * A * p + Q - B * B / R * p ** 2)
    by_hand = 0.5 * xs[:, 0] ** 2 * (1.2 * dp + Q + 2.4 * A * p - 1.44 * B * B / R * p ** 2)
    np.testing.assert_allclose(r, by_hand, rtol=1e-9, atol=1e-9)
    assert float(jnp.max(jnp.abs(r))) > 1.0
    # psi as the value at every t: R = x^2 (q + 2 a s - k s^2) / 2 = -2.5 x^2
    frozen = lambda x, t: riccati_v(x, 1.0)
    r = hjb.residual(frozen, system, params, xs, ts)
    np.testing.assert_allclose(r, -2.5 * xs[:, 0] ** 2, rtol=1e-12)


def test_policy_residual_exceeds_min_by_the_control_gap(x64, lq):
    system, params = lq
    xs, ts = grid_points()
    r_opt = hjb.residual(riccati_v, system, params, xs, ts, policy=riccati_mu)
    assert float(jnp.max(jnp.abs(r_opt))) < 1e-9
    half = lambda obs: 0.5 * riccati_mu(obs)
    r_half = hjb.residual(riccati_v, system, params, xs, ts, policy=half)
    gap = 0.5 * R * (0.5 * riccati_mu(jnp.concatenate([xs, ts[:, None]], 1).T)[0]) ** 2
    np.testing.assert_allclose(r_half, gap, rtol=1e-9, atol=1e-12)  # H(u) - H(u*) = r (u - u*)^2 / 2


def discrete_riccati(dt):
    a_d, b_d, q_d, r_d = 1 + A * dt, B * dt, Q * dt, R * dt
    ps = [S_T]
    for _ in range(int(round(1 / dt))):
        p = ps[-1]
        ps.append(q_d + a_d * a_d * p - (a_d * b_d * p) ** 2 / (r_d + b_d * b_d * p))
    return jnp.asarray(ps[::-1])


@pytest.mark.slow
def test_bellman_residual_of_the_discrete_value(x64, lq):
    system, params = lq
    pk = discrete_riccati(system.dt)
    v_disc = lambda x, t: 0.5 * pk[jnp.clip(jnp.round(t / system.dt).astype(jnp.int32), 0, 100)] * x @ x
    xs, _ = grid_points()
    tk = jnp.tile(jnp.arange(0, 101, 10) * system.dt, 9)   # includes t_f (terminal check)
    assert float(jnp.max(jnp.abs(hjb.bellman_residual(v_disc, system, params, xs, tk)))) < 1e-10
    # the continuous V is O(dt) off the discrete problem, a wrong one much more
    b_cont = hjb.bellman_residual(riccati_v, system, params, xs, tk)
    assert 1e-5 < float(jnp.max(jnp.abs(b_cont))) < 1e-2
    b_wrong = hjb.bellman_residual(lambda x, t: 1.2 * v_disc(x, t), system, params, xs, tk)
    assert float(jnp.max(jnp.abs(b_wrong))) > 0.3
    # the last step backs up psi, not V(., t_f): a value that is exact before t_f and
    # wrong at t_f (a critic, never trained there) has no residual at t_f - dt
    last = jnp.full(9, 1.0 - system.dt)
    off_at_tf = lambda x, t: v_disc(x, t) + jnp.where(t >= 1.0 - system.dt / 2, 5.0, 0.0)
    assert float(jnp.max(jnp.abs(hjb.bellman_residual(off_at_tf, system, params, xs[::11], last)))) < 1e-10
    # along the closed-loop optimal trajectory, both residuals vanish
    traj = S.rollout_policy(system, params, riccati_mu)
    r, modes = hjb.along_trajectory(riccati_v, system, params, traj.states)
    assert r.shape == (100,) and float(jnp.max(jnp.abs(r))) < 1e-9 and set(np.asarray(modes)) == {0}
    r, _ = hjb.along_trajectory(v_disc, system, params, traj.states, kind="bellman")
    assert float(jnp.max(jnp.abs(r))) < 1e-10


def test_value_from_critic_is_minus_q(x64, lq):
    system, params = lq
    seen = []

    def q_fn(obs, u):   # return-to-go in cost units: Q = -(V + extra cost of a worse u)
        seen.append(obs.shape)
        return -(riccati_v(obs[:1], obs[1]) + 3.0 * jnp.sum((u - riccati_mu(obs)) ** 2))

    value_fn = hjb.value_from_critic(q_fn, riccati_mu)
    np.testing.assert_allclose(value_fn(jnp.array([1.5]), 0.3), riccati_v(jnp.array([1.5]), 0.3), rtol=1e-12)
    assert seen[0] == (2,)   # obs = (x, t)
    xs, ts = grid_points()
    assert float(jnp.max(jnp.abs(hjb.residual(value_fn, system, params, xs, ts)))) < 1e-9


@pytest.fixture(scope="module")
def fo_dp():
    """fo's discrete value by grid DP at dt = 0.001, float64."""
    with jax.enable_x64(True):
        system, params = S.make("fo")
        system = system.replace(dt=0.001)
        params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)
        value_fn = hjb.value_from_dp(system, params, [-0.5], [3.0], n_grid=(701,), n_controls=61)
        v0 = float(value_fn(params.x0, 0.0))
    return system, params, value_fn, v0


def test_a_grid_value_is_one_program_and_interpolates_by_hand():
    """V from a ValueGrid, called eagerly, compiles one program (about 50 small ones
    before, op by op, in every fresh process) and none for other points and times; its
    values are linear in x and t between grid points (values[k, i] = 7 k + i here)."""
    from prl_jax.optimal.dp import ValueGrid
    grid = ValueGrid(np.zeros(1, np.float32), np.ones(1, np.float32), np.arange(35, dtype=np.float32).reshape(5, 7),
                     0.1)  # a shape no other test uses: the program is this test's own
    V, sixth = hjb.value_from_grid(grid), jnp.asarray([1.0 / 6.0])
    with helpers.xla_compiles() as first:
        assert float(V(np.array([0.5], np.float32), 0.15)) == pytest.approx(13.5)  # (10 + 17) / 2
    with helpers.xla_compiles() as again:
        assert float(V([0.25], 0.3)) == pytest.approx(22.5)  # t = 3 dt: values[3] at 1.5 cells
        assert float(V(sixth, 0.05)) == pytest.approx(4.5, rel=1e-5)  # (1 + 8) / 2, from a JAX array
    assert (len(first), len(again)) == (1, 0)
    grad_x = jax.grad(lambda x: V(x, 0.15))(jnp.asarray([0.5]))   # traced through: dV/dx = 6 per unit
    np.testing.assert_allclose(np.asarray(grad_x), [6.0], rtol=1e-5)


def test_dp_value_at_a_step_time_takes_the_step_that_starts_there():
    """t = k dt in float32 divides to just under k for some k: V(x, t_k) is values[k] and
    dV/dt the forward difference at every step time, not the backward one at some."""
    from prl_jax.optimal.dp import ValueGrid, value
    n, dt = 100, 0.01
    vals = jnp.asarray((np.arange(n + 1) ** 2)[:, None] * np.ones((1, 3)), jnp.float32)  # V_k = k^2, flat in x
    grid = ValueGrid(jnp.zeros(1), jnp.ones(1), vals, dt)
    ks = np.arange(n)
    ts = jnp.asarray(ks, jnp.float32) * jnp.float32(dt)
    v = jax.vmap(lambda t: value(grid, jnp.array([0.5]), t))(ts)
    dv = jax.vmap(jax.grad(lambda t: value(grid, jnp.array([0.5]), t)))(ts)
    np.testing.assert_allclose(v, ks ** 2, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(dv, (2 * ks + 1) / dt, rtol=1e-5)  # ((k+1)^2 - k^2) / dt


def test_dp_value_is_continuous_across_the_interface(fo_dp):
    system, params, value_fn, v0 = fo_dp
    assert abs(v0 - 6.5348) / 6.5348 < 5e-3   # the discrete optimum at dt = 0.001
    with jax.enable_x64(True):
        ts = jnp.linspace(0.0, 0.6, 7)
        on = hjb.interface_points(system, params, jnp.full((7, 1), 0.5), jnp.full((7, 1), 1.5))
        np.testing.assert_allclose(on[:, 0], 1.0, atol=1e-12)
        jump = hjb.interface_jump(value_fn, system, params, on, ts, eps=0.01)
        assert bool(jnp.all(jump.crosses))
        assert float(jnp.max(jnp.abs(jump.jump))) < 2e-3       # Theorem III.1 (up to O(dt))
        assert float(jnp.min(jump.slope_jump)) > 1.0           # ... but with a kink
        planted = lambda x, t: value_fn(x, t) + 0.5 * (x[0] > 1.0)
        bad = hjb.interface_jump(planted, system, params, on, ts, eps=0.01)
        np.testing.assert_allclose(bad.jump, 0.5, atol=5e-3)
        np.testing.assert_allclose(bad.slope_jump, jump.slope_jump, atol=1e-9)


def test_heat_map_and_grid_stats(fo_dp, tmp_path):
    system, params, value_fn, _ = fo_dp
    with jax.enable_x64(True):
        assert interfaces_1d(system, params, 0.0, 2.5) == pytest.approx([1.0], abs=1e-9)
        traj = {"u = 0": np.asarray(S.rollout(system, params, jnp.zeros((system.n_steps, 1))).states)}
        path = residual_map(value_fn, system, params, tmp_path / "fo_hjb.png", x_range=(0.0, 2.5),
                            n_x=41, n_t=21, trajectories=traj)
        g = hjb.on_grid(value_fn, system, params, [0.0], [2.5], n_points=41, n_t=21)
    assert path.endswith("fo_hjb.png") and (tmp_path / "fo_hjb.png").stat().st_size > 10_000
    assert g.residual.shape == (21, 41) and g.xs.shape == (21, 41, 1)
    stats = hjb.region_stats(g.residual, g.mode, system)
    assert stats["R1: x>1"]["count"] + stats["R2: x<=1"]["count"] == stats["all"]["count"] == 861
    assert stats["all"]["mean_abs"] < 1.0   # a grid DP value: O(h + dt) off eq. 5 on average
    with pytest.raises(ValueError, match="needs n_x = 1"):
        residual_map(value_fn, *S.make("mr"), tmp_path / "x.png", x_range=(0, 1))


def test_region_stats_by_hand():
    system, _ = S.make("fo")
    st = hjb.region_stats([1.0, -2.0, 3.0, np.nan], [0, 1, 0, 1], system)
    assert st["R1: x>1"] == {"count": 2, "mean_abs": 2.0, "rms": pytest.approx(np.sqrt(5.0)), "max_abs": 3.0}
    assert st["R2: x<=1"]["count"] == 1 and st["all"]["max_abs"] == 3.0


def test_bad_input():
    system, params = S.make("mr")
    v = lambda x, t: x @ x
    with pytest.raises(ValueError, match=r"xs must have shape \(P, n_x\) = \(P, 2\)"):
        hjb.residual(v, system, params, jnp.zeros((4, 3)), 0.0)
    with pytest.raises(ValueError, match="ts must be a scalar or have shape"):
        hjb.residual(v, system, params, jnp.zeros((4, 2)), jnp.zeros(3))
    with pytest.raises(ValueError, match="method must be one of"):
        hjb.residual(v, system, params, jnp.zeros((4, 2)), 0.0, method="exact")
    # a non-finite state or time is named (the residuals were NaN, silently)
    with pytest.raises(ValueError, match=r"plant 'mr': xs holds non-finite states \(at \[2\]\)"):
        hjb.residual(v, system, params, jnp.zeros((4, 2)).at[2, 1].set(jnp.nan), 0.0)
    with pytest.raises(ValueError, match=r"ts holds non-finite times \(at \[0\]\)"):
        hjb.bellman_residual(v, system, params, jnp.zeros((2, 2)), jnp.array([jnp.inf, 0.0]))
    with pytest.raises(ValueError, match="direction must be finite and nonzero"):
        hjb.interface_jump(v, system, params, jnp.ones((2, 2)), 0.0, direction=jnp.zeros(2))
    with pytest.raises(ValueError, match=r"direction must have shape \(n_x,\) = \(2,\)"):
        hjb.interface_jump(v, system, params, jnp.ones((2, 2)), 0.0, direction=jnp.ones(3))
    with pytest.raises(ValueError, match="need finite lo < hi"):
        hjb.on_grid(v, system, params, [1.0, 1.0], [0.0, 2.0])
    with pytest.raises(ValueError, match="n_points must be an int >= 2"):
        hjb.on_grid(v, system, params, [0.0, 0.0], [1.0, 1.0], n_points=0)
    with pytest.raises(ValueError, match="minimize_box: need u_low < u_high"):
        hjb.minimize_box(lambda u: u @ u, jnp.ones(1), -jnp.ones(1))
    with pytest.raises(ValueError, match=r"value_fn\(x, t\) must return a scalar, got shape \(2,\)"):
        hjb.residual(lambda x, t: x, system, params, jnp.zeros((4, 2)), 0.0)
    with pytest.raises(ValueError, match=r"policy\(obs\) must return \(1,\) actions, got shape \(3,\)"):
        hjb.bellman_residual(v, system, params, jnp.zeros((4, 2)), 0.0, policy=lambda obs: jnp.ones(3))
    with pytest.raises(ValueError, match="n_search must be an int >= 2, got 0"):
        hjb.residual(v, system, params, jnp.zeros((4, 2)), 0.0, method="search", n_search=0)
    with pytest.raises(ValueError, match="same region"):
        hjb.interface_points(system, params, jnp.array([[1.0, 1.0]]), jnp.array([[2.0, 2.0]]))
    with pytest.raises(ValueError, match="kind must be"):
        hjb.along_trajectory(v, system, params, jnp.zeros((5, 2)), kind="pde")
