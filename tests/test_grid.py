"""The sweep grid: any Config field as an axis (flags, --set, [grid] in a sweep file), its
grouping into compiled programs, and the axes in the records, curves.csv and summary.md."""

import csv
import json

import numpy as np
import pytest

from prl_jax import presets, results, sweep
from prl_jax.sweep import runner

GRID_ARGS = ["--actor", "rl", "--n-step", "1,3", "--tau", "0.005,0.01", "--rule", "ddpg,td3"]


def _sweep(argv):
    parser = sweep.build_parser()
    return sweep.sweep_from_args(parser.parse_args(argv), parser)[0]


def test_a_grid_on_the_command_line_splits_static_axes_and_stacks_traced_ones():
    specs = presets.expand(_sweep(GRID_ARGS + ["--seeds", "2"]))
    # quick's one plant and setting; RL ignores T: 2 n_step x 2 tau x 2 rule x 2 seeds
    assert len(specs) == 16
    assert [s.axis_values() for s in specs[:4:2]] == [
        {"plant": "fo", "actor": "rl", "setting": [2, 64, 64], "temperature": None,
         "n_step": 1, "tau": 0.005, "rule": "ddpg"},
        {"plant": "fo", "actor": "rl", "setting": [2, 64, 64], "temperature": None,
         "n_step": 1, "tau": 0.005, "rule": "td3"}]
    groups = runner.group_runs(specs)
    # n_step and rule are static (a program each), tau is traced (stacked in the program)
    assert len(groups) == 4
    assert sorted((g.configs[0].n_step, g.configs[0].rule) for g in groups) == [
        (1, "ddpg"), (1, "td3"), (3, "ddpg"), (3, "td3")]
    assert all(sorted(c.tau for c in g.configs) == [0.005, 0.01] for g in groups)
    assert groups[0].label() == "fo RL (2,64,64) n_step=1 tau=0.005,0.01 rule=ddpg x2 seeds"


def test_a_grid_in_a_sweep_file_adds_axes_to_the_presets(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text('seeds = 1\n[grid]\nactor = ["prl"]\nsigma = [0.05, 0.1]\n'
                    'critic = [{c_l = 1, c_hid = 32}, {c_l = 2, c_hid = 64}]\n')
    sw = presets.load_sweep_file(path)
    assert list(sw["grid"]) == ["plant", "actor", "setting", "temperature", "sigma", "critic"]
    specs = presets.expand(sw)
    assert [(s.config.sigma, s.config.c_l, s.config.c_hid) for s in specs] == [
        (0.05, 1, 32), (0.05, 2, 64), (0.1, 1, 32), (0.1, 2, 64)]
    assert specs[1].axis_values()["critic"] == {"c_l": 2, "c_hid": 64}
    groups = runner.group_runs(specs)
    assert len(groups) == 2 and [len(g.configs) for g in groups] == [2, 2]  # critic static, sigma traced
    assert groups[0].label() == 'fo PRL (2,64,64) sigma=0.05,0.1 critic={"c_hid":32,"c_l":1} T=0.01 x1 seeds'
    # a flag replaces the file's axis of its field: one value sets it
    sw2 = presets.validate_sweep({**sw, "grid": {k: v for k, v in sw["grid"].items() if k != "sigma"},
                                  "config": {"sigma": 0.2}})
    assert {s.config.sigma for s in presets.expand(sw2)} == {0.2}


def test_set_with_a_json_list_is_an_axis_and_one_value_is_not():
    sw = _sweep(["--set", "n_step=[1,2]", "--set", "gamma=0.99"])
    assert sw["grid"]["n_step"] == [1, 2] and sw["config"]["gamma"] == 0.99 and "gamma" not in sw["grid"]


@pytest.mark.parametrize("change,message", [
    ({"grid": {"n_stp": [1, 2]}}, "grid.n_stp: unknown Config field"),
    ({"grid": {"n_step": [1, 2.5]}}, "grid.n_step: must be an integer, got 2.5"),
    ({"grid": {"tau": [0.01, 0.01]}}, "grid.tau (--tau): 0.01 given more than once"),
    ({"grid": {"tau": []}}, "grid.tau: need a non-empty list of values"),
    ({"grid": {"a_hid": [32, 64]}}, "grid.a_hid: sets a_hid, which the sweep's 'setting' axis sets"),
    ({"grid": {"episodes": [10, 20]}}, "grid.episodes: sets episodes, which the sweep's 'episodes' sets"),
    ({"grid": {"tau": [0.01, 0.02]}, "config": {"tau": 0.01}}, "config.tau: also an axis of the grid (tau)"),
    ({"grid": {"net": [{"c_l": 1}, {"c_hid": 8}]}}, "grid.net: every table sets the same fields"),
    ({"grid": {"net": [{"c_l": 0}]}}, "grid.net.c_l: must be >= 1, got 0"),
    ({"grid": {"rule": ["ddpg", "nope"]}}, "grid.rule: unknown learning rule 'nope'"),
    ({"grid": {"c_l": [1, 2], "net": [{"c_l": 1}]}}, "grid.net: sets c_l, which the sweep's 'c_l' axis sets"),
])
def test_bad_grids_are_refused_naming_the_axis(change, message):
    sw = json.loads(json.dumps(presets.PRESETS["quick"]))
    sw["grid"].update(change.pop("grid"))
    with pytest.raises(ValueError) as e:
        presets.expand({**sw, **change})
    assert message in str(e.value)


def _record(seed, n_step, rule, J, cost):
    return dict(plant="fo", actor="rl", rule=rule, options="paper", temperature=None, seed=seed,
                setting=dict(a_l=2, a_hid=64, bs=64), train_J=list(J), diverged=False, final_cost=cost,
                final_J=-cost, best_cost=cost, optimal_cost=None, critic_bias=None,
                selector=dict(regions_visited=[0], agreement=None),
                eval=dict(episodes=[0, 2], C=[9.0, cost]),
                # as read back from disk: keys sorted, their declared order beside them
                axes={"actor": "rl", "n_step": n_step, "plant": "fo", "rule": rule, "setting": [2, 64, 64],
                      "temperature": None},
                axis_names=["plant", "actor", "setting", "temperature", "rule", "n_step"])


def test_summary_and_curves_group_by_the_declared_axes(tmp_path):
    runs = results.with_gaps([_record(s, n, r, [-5.0 - n, -4.0 - n], 4.0 + n + (r == "td3"))
                              for n in (1, 3) for r in ("ddpg", "td3") for s in range(2)], {"fo": None})
    groups = results.curve_groups(runs)
    assert len(groups) == 4 and all(len(rs) == 2 for rs in groups.values())  # not 8 seeds of one row
    results.write_summary(tmp_path, runs, "grid")
    table = [line for line in (tmp_path / "summary.md").read_text().splitlines() if line.startswith("| RL")]
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in table]
    head = next(line for line in (tmp_path / "summary.md").read_text().splitlines() if line.startswith("| actor"))
    assert [c.strip() for c in head.split("|")[1:5]] == ["actor", "(a_l, a_hid, bs)", "rule", "n_step"]
    assert [(c[2], c[3], c[4], c[5]) for c in cells] == [
        ("ddpg", "1", "2", "-5.0000 ± 0.0000"), ("td3", "1", "2", "-6.0000 ± 0.0000"),
        ("ddpg", "3", "2", "-7.0000 ± 0.0000"), ("td3", "3", "2", "-8.0000 ± 0.0000")]
    results.write_curves(tmp_path, runs)
    rows = list(csv.DictReader((tmp_path / "curves.csv").open()))
    assert list(rows[0])[:11] == ["run", "plant", "actor", "rule", "options", "a_l", "a_hid", "bs",
                                  "temperature", "n_step", "seed"]  # rule has its column already
    assert [(r["n_step"], r["rule"], r["episode"], r["train_J"]) for r in rows[:3]] == [
        ("1", "ddpg", "0", ""), ("1", "ddpg", "1", "-6.0"), ("1", "ddpg", "2", "-5.0")]
    assert {(r["n_step"], r["rule"]) for r in rows} == {("1", "ddpg"), ("1", "td3"), ("3", "ddpg"), ("3", "td3")}


@pytest.mark.slow
def test_a_grid_of_a_static_and_a_traced_axis_runs_in_one_command(tmp_path):
    # rule is static (a program each), tau traced (stacked in it): two groups of two runs
    # (the grouping of n_step, tau and rule together is checked above without training);
    # the DDPG group's programs are those of test_sweep's RL group (its shapes and config)
    out = tmp_path / "out"
    small = ["--episodes", "10", "--eval-every", "5", "--setting", "1,8,16", "--c-hid", "16",
             "--buffer-size", "2000", "--seeds", "1", "--no-reference", "--no-figures", "--quiet"]
    axes = ["--actor", "rl", "--tau", "0.005,0.01", "--rule", "ddpg,td3"]
    assert sweep.main(axes + small + ["--out", str(out)]) == 0
    assert len(list((out / "groups").glob("*.json"))) == 2
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert len(runs) == 4
    points = [(r["axes"]["tau"], r["axes"]["rule"]) for r in runs]
    assert sorted(set(points)) == [(t, r) for t in (0.005, 0.01) for r in ("ddpg", "td3")]
    assert all(r["config"]["tau"] == r["axes"]["tau"] and r["rule"] == r["axes"]["rule"] for r in runs)
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert {"tau", "rule"} <= set(rows[0])
    # the curves' axis cells are each run's own values
    by_run = {int(r["run"]): (float(r["tau"]), r["rule"]) for r in rows}
    assert [by_run[i] for i in range(4)] == points
    summary = (out / "summary.md").read_text()
    assert "| actor | (a_l, a_hid, bs) | tau | rule | seeds |" in summary
    assert sum(line.startswith("| RL") for line in summary.splitlines()) == 4
    assert np.all(np.isfinite([r["final_cost"] for r in runs]))


def test_the_docs_grid_file_expands_as_described(tmp_path):
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "docs" / "sweep.md").read_text()
    (tmp_path / "grid.toml").write_text(text.split("```toml\n")[1].split("```")[0])
    specs = presets.expand(presets.load_sweep_file(tmp_path / "grid.toml"))
    groups = runner.group_runs(specs)
    # PRL x n_step 3 x sigma 2 x critic 2, 5 seeds; n_step and critic static, sigma stacked
    assert len(specs) == 3 * 2 * 2 * 5 and len(groups) == 6 and all(len(g.configs) == 2 for g in groups)


def test_the_figure_draws_a_line_per_point_of_the_grid(monkeypatch, tmp_path):
    from prl_jax.plots import curves
    drawn = []
    monkeypatch.setattr(curves, "save_figure", lambda fig, path: drawn.append(fig))
    runs = [_record(s, n, r, [-5.0 - n, -4.0 - n], 4.0) for n in (1, 3) for r in ("ddpg", "td3") for s in range(2)]
    curves.fig3(runs, tmp_path / "fig3.png", smooth=1)
    (fig,) = drawn
    lines = {li.get_label(): li.get_ydata() for li in fig.axes[0].get_lines()}
    assert sorted(lines) == sorted(f"(RL, 2, 64, 64), rule={r}, n_step={n}" for n in (1, 3) for r in ("ddpg", "td3"))
    np.testing.assert_allclose(lines["(RL, 2, 64, 64), rule=td3, n_step=3"], [-8.0, -7.0])
