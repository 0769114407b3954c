"""The sweep's figures, drawn from hand-made records: panels, curves and labels checked on
the matplotlib figure itself (the PNG is only its picture)."""

import numpy as np
import pytest

from prl_jax.plots import curves, trajectories


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """Figures handed to ``save_figure``, with the path each went to."""
    out = []
    for module in (curves, trajectories):
        monkeypatch.setattr(module, "save_figure", lambda fig, path: out.append((fig, path)))
    return out


def _run(plant, actor, temperature, seed, J, diverged=False, final_cost=1.0, **extra):
    return dict(plant=plant, actor=actor, temperature=temperature, seed=seed, train_J=list(J),
                diverged=diverged, final_cost=final_cost, setting=dict(a_l=1, a_hid=8, bs=16), **extra)


def test_fig3_panels_are_plant_by_temperature_and_lines_are_seed_medians(drawn, tmp_path):
    rng = np.random.default_rng(0)
    J = {s: rng.normal(-5.0, 1.0, 12) for s in range(3)}
    runs = [_run(p, "prl", T, s, J[s], optimal_cost=4.0, n_choices=2) for p in ("fo", "mr") for T in (0.01, 0.001)
            for s in range(3)]
    runs += [_run(p, "rl", None, s, J[s] - 1, optimal_cost=4.0) for p in ("fo", "mr") for s in range(3)]
    runs += [_run("fo", "rl", None, 3, [np.nan] * 12, diverged=True, optimal_cost=4.0)]
    assert curves.fig3(runs, tmp_path / "fig3.png", smooth=3) == tmp_path / "fig3.png"
    (fig, path), = drawn
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == ["(a) fo, T = 0.01", "(b) mr, T = 0.01",
                                               "(c) fo, T = 0.001", "(d) mr, T = 0.001"]
    want = np.median([np.convolve(J[s], np.ones(3) / 3, mode="valid") for s in range(3)], axis=0)
    prl, rl = (next(li for li in axes[0].get_lines() if li.get_label().startswith(f"({a}"))
               for a in ("PRL", "RL"))
    np.testing.assert_allclose(prl.get_ydata(), want)
    np.testing.assert_array_equal(prl.get_xdata(), np.arange(10) + 3)
    np.testing.assert_allclose(rl.get_ydata(), want - 1)  # the diverged seed is left out ...
    assert rl.get_label() == "(RL, 1, 8, 16), 1 diverged"   # ... and counted
    assert (prl.get_linestyle(), rl.get_linestyle()) == ("-", "--")  # piecewise solid
    assert [li.get_label() for li in axes[1].get_lines()][-1] == "J* = -4.000"
    lo, hi = axes[0].get_ylim()
    assert lo < -4.0 < hi


def test_plant_figure_shows_each_actors_best_seed_against_the_optimum(drawn, tmp_path):
    def traj(x_end, choices):
        states = np.linspace([1.0], [x_end], 5)
        return dict(states=states.tolist(), controls=[[0.5]] * 4, modes=[0, 0, 1, 1], choices=choices)
    runs = [_run("fo", "prl", 0.01, 0, [], final_cost=2.0, trajectory=traj(0.2, [0, 0, 1, 1])),
            _run("fo", "prl", 0.01, 1, [], final_cost=1.5, trajectory=traj(0.1, [1, 1, 0, 0]),
                 selector=dict(agreement=1.0)),
            _run("fo", "rl", None, 0, [], final_cost=1.7, trajectory=traj(0.3, [0, 0, 0, 0])),
            _run("fo", "rl", None, 1, [], diverged=True, final_cost=None, trajectory=traj(0.0, [0] * 4))]
    reference = dict(states=np.linspace([1.0], [0.0], 5).tolist(), controls=[[0.4]] * 4, modes=[0, 1, 1, 1],
                     cost=1.25)
    trajectories.plant_figure(runs, reference, tmp_path / "fo.png", dt=0.1, region_names=("x<1", "x>1"))
    (fig, _), = drawn
    state_ax, u_ax, choice_ax = fig.axes
    labels = [li.get_label() for li in state_ax.get_lines() if not li.get_label().startswith("_")]
    assert labels[:2] == ["PRL (1,8,16) seed 1: C = 1.5000", "RL (1,8,16) seed 0: C = 1.7000"]
    assert "optimal: C* = 1.2500" in labels
    np.testing.assert_allclose(state_ax.get_lines()[0].get_ydata(), np.linspace(1.0, 0.1, 5))
    # seed 1's sub-policies 1, 1, 0, 0 are drawn as the regions 0, 0, 1, 1 they are matched to
    np.testing.assert_array_equal(choice_ax.get_lines()[0].get_ydata(), [0, 0, 1, 1])
    assert "agreement 100 %" in choice_ax.get_lines()[0].get_label()
    assert trajectories.plant_figure([runs[-1]], None, tmp_path / "none.png", dt=0.1, region_names=("a",)) is None
