"""The sweep CLI end to end on a tiny config: outputs, resume, interruption, bad input."""

import csv
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from prl_jax import presets, sweep, systems
from prl_jax.execution import evaluate
from prl_jax.records import load_policy
from prl_jax.results import episodes_to_within
from prl_jax.sweep import runner

# its tests share expensive module/session fixtures: one xdist worker runs them all
pytestmark = [pytest.mark.xdist_group("sweep"), pytest.mark.slow]

TINY = """
plants = ["fo"]
actors = ["rl", "prl"]
seeds = 2
episodes = 10
temperatures = [0.01, 0.1]
settings = [[1, 8, 16]]

[config]
eval_every = 5
c_hid = 16
buffer_size = 2000
"""
C_STAR = 6.6  # a planted reference optimum, to check the gap arithmetic


def _run(args):
    return sweep.main(args + ["--quiet"])


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    out = root / "out"
    (out / "reference").mkdir(parents=True)
    # a planted optimum for this very plant (its fingerprint), as the sweep caches one
    (out / "reference" / "fo_dt0.01.json").write_text(json.dumps({
        "cost": C_STAR, "states": [[2.0]] * 101, "controls": [[0.0]] * 100, "modes": [0] * 100,
        "fingerprint": systems.fingerprint(*systems.make("fo")), "dt": 0.01, "solver": runner.solver_digest()}))
    assert _run(["--config", str(cfg), "--out", str(out)]) == 0
    return cfg, out


def test_outputs_exist_and_agree(tiny_sweep):
    _, out = tiny_sweep
    for name in ("results.json", "curves.csv", "summary.md", "fig3.png", "trajectories_fo.png"):
        assert (out / name).is_file(), name
    runs = json.loads((out / "results.json").read_text())["runs"]
    # RL once (T-independent), PRL at two temperatures; 2 seeds each
    assert [(r["actor"], r["temperature"], r["seed"]) for r in runs] == [
        ("rl", None, 0), ("rl", None, 1), ("prl", 0.01, 0), ("prl", 0.01, 1), ("prl", 0.1, 0), ("prl", 0.1, 1)]
    from prl_jax.records import RunRecord
    for r in runs:
        # the record's keys are the declared ones (results.json leaves out key and trajectory)
        assert set(r) == set(RunRecord.__annotations__) - {"key", "trajectory", "refined"}
        assert len(r["train_J"]) == 10 and r["eval"]["episodes"] == [0, 5, 10]
        assert r["setting"] == {"a_l": 1, "a_hid": 8, "bs": 16}
        assert r["final_cost"] == r["eval"]["C"][-1] == -r["final_J"]
        assert r["gap"] == pytest.approx((r["final_cost"] - C_STAR) / C_STAR)
        assert r["config"]["episodes"] == 10 and not r["diverged"]
        assert r["options"] == "paper" and r["rule"] == "ddpg"
        # the metrics of every evaluation: C, the critic's V(x0, 0), the rule's losses
        assert len(r["eval"]["V_pred"]) == len(r["eval"]["critic_loss"]) == 3
        assert r["eval"]["critic_loss"][0] is None and r["eval"]["critic_loss"][1] > 0
        assert r["critic_bias"] == pytest.approx(r["eval"]["V_pred"][-1] - r["final_cost"], rel=1e-6, abs=1e-5)
        assert r["best_cost"] == min(r["eval"]["C"][1:])
        assert "trajectory" not in r  # kept in the group files
        sel = r["selector"]
        assert (sel["agreement"] is None) == (len(sel["regions_visited"]) < 2)
    # both PRL temperatures ran in one compiled group
    assert len({r["group"] for r in runs if r["actor"] == "prl"}) == 1

    with open(out / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 * (10 + 1)  # episode 0: the evaluation before training
    assert {int(r["run"]) for r in rows} == set(range(6))
    for r in rows:
        run = runs[int(r["run"])]
        ep = int(r["episode"])
        assert (r["train_J"] == "") if ep == 0 else float(r["train_J"]) == run["train_J"][ep - 1]
        assert int(r["seed"]) == run["seed"]

    assert [float(r["eval_V_pred"]) for r in rows if r["eval_V_pred"]] == \
        [v for run in runs for v in run["eval"]["V_pred"]]

    summary = (out / "summary.md").read_text()
    for algo, T in (("rl", 0.01), ("prl", 0.01), ("prl", 0.1)):
        sel = [r for r in runs if r["actor"] == algo and r["temperature"] in (None, T)]
        fj = np.array([r["final_J"] for r in sel])
        gaps = [r["gap"] for r in sel]
        curve = np.mean([r["train_J"] for r in sel], axis=0)
        line = (f"| {algo.upper()} | (1, 8, 16) | 2 | {fj.mean():.4f} ± {fj.std():.4f} | "
                f"{100 * np.median(gaps):.1f} % | {100 * np.max(gaps):.1f} % | "
                f"{100 * np.median([r['best_gap'] for r in sel]):.1f} % | "
                f"{100 * np.max([r['best_gap'] for r in sel]):.1f} % |")
        section = summary.split(f"## fo, T = {T:g}")[1].split("##")[0]
        assert line in section, (line, section)
        assert f"| {episodes_to_within(curve)} | 0 |" in section.split(line)[1].splitlines()[0]


def test_saved_params_replay_the_reported_cost(tiny_sweep):
    _, out = tiny_sweep
    runs = json.loads((out / "results.json").read_text())["runs"]
    for r in (runs[1], runs[4]):
        trainer, actor, _ = load_policy(out, r)
        assert evaluate(trainer, actor)["cost"] == pytest.approx(r["final_cost"], rel=1e-5)
        _, best, _ = load_policy(out, r, kept_best=True)
        assert evaluate(trainer, best)["cost"] == pytest.approx(r["best_cost"], rel=1e-5)
    assert any(r["best_cost"] < r["final_cost"] for r in runs)  # so the two are not the same actor


def test_resume_does_no_training_and_rewrites_identical_files(tiny_sweep, tmp_path, monkeypatch):
    cfg, out = tiny_sweep
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    before = {n: (copy / n).read_bytes() for n in ("results.json", "curves.csv", "summary.md")}

    def no_training(*a, **k):
        raise AssertionError("a finished group was trained again")

    monkeypatch.setattr(runner, "launch_group", no_training)
    assert _run(["--config", str(cfg), "--out", str(copy)]) == 0
    for n, data in before.items():
        assert (copy / n).read_bytes() == data, n


def test_kill_after_one_group_keeps_it(tiny_sweep, tmp_path, monkeypatch):
    cfg, out = tiny_sweep
    real = runner.launch_group
    calls = []

    def interrupted_second(group, devices, *checkpointing, **kw):
        calls.append(group.id)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(group, devices, *checkpointing, **kw)

    # one group at a time (the sweep's own layout puts each group on a device of its own,
    # so the numbers are those of the full run): the first finishes, the second is cut
    monkeypatch.setattr(runner, "launch_group", interrupted_second)
    slots = runner.device_slots
    monkeypatch.setattr(runner, "device_slots", lambda n, devices: slots(n, devices)[:1])
    part = tmp_path / "part"
    assert _run(["--config", str(cfg), "--out", str(part), "--no-reference", "--no-figures"]) == 130
    kept = json.loads((part / "results.json").read_text())["runs"]
    full = json.loads((out / "results.json").read_text())["runs"]
    assert [r["actor"] for r in kept] == ["prl"] * 4  # the largest group goes first
    assert [r["train_J"] for r in kept] == [r["train_J"] for r in full[2:]]

    monkeypatch.setattr(runner, "launch_group", real)
    monkeypatch.setattr(runner, "device_slots", slots)
    assert _run(["--config", str(cfg), "--out", str(part), "--no-reference", "--no-figures"]) == 0
    resumed = json.loads((part / "results.json").read_text())["runs"]
    assert [r["train_J"] for r in resumed] == [r["train_J"] for r in full]


def test_group_failure_does_not_stop_the_others(tiny_sweep, tmp_path, monkeypatch, capsys):
    cfg, _ = tiny_sweep
    real = runner.launch_group

    def rl_breaks(group, devices, *checkpointing, **kw):
        if group.configs[0].actor == "rl":
            raise FloatingPointError("boom")
        return real(group, devices, *checkpointing, **kw)

    monkeypatch.setattr(runner, "launch_group", rl_breaks)
    out = tmp_path / "o"
    assert _run(["--config", str(cfg), "--out", str(out), "--no-reference", "--no-figures"]) == 1
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert {r["actor"] for r in runs} == {"prl"} and len(runs) == 4
    assert "failed: FloatingPointError: boom" in capsys.readouterr().err  # printed with --quiet


def test_groups_run_on_devices_of_their_own():
    devices = ["d0", "d1"]
    assert runner.device_slots(5, devices) == [["d0"], ["d1"]]
    assert runner.device_slots(1, devices) == [["d0", "d1"]]   # one group: sharded


def test_grouping_by_shape():
    specs = presets.expand(presets.PRESETS["fig3"])
    groups = sweep.group_runs(specs)
    # per plant: 3 RL settings + 3 PRL settings (both temperatures vmapped together)
    assert len(specs) == 3 * (3 + 3 * 2) * 5 and len(groups) == 3 * 6
    for g in groups:
        assert len({sweep.shape_key(c) for c in g.configs}) == 1
        assert len(g.configs) == (1 if g.configs[0].actor == "rl" else 2)


def test_fig3_preset_matches_experiments_file():
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "experiments" / "fig3.toml"
    assert presets.expand(presets.load_sweep_file(path)) == presets.expand(presets.PRESETS["fig3"])


def test_a_config_file_is_based_on_its_own_preset_or_the_one_preset_names(tmp_path, capsys):
    path = tmp_path / "two.toml"
    path.write_text("seeds = 2\n")
    fig3 = presets.load_sweep_file(path, "fig3")
    assert fig3 == {**presets.PRESETS["fig3"], "seeds": 2}
    assert presets.load_sweep_file(path) == {**presets.PRESETS["quick"], "seeds": 2}
    path.write_text('preset = "quick"\nseeds = 2\n')
    with pytest.raises(SystemExit) as e:
        sweep.main(["--config", str(path), "--preset", "fig3"])
    assert e.value.code == 2 and "based on preset 'quick' and --preset names 'fig3'" in capsys.readouterr().err


def test_diverged_runs_give_valid_json_and_are_left_out_of_statistics(tmp_path):
    from prl_jax import results

    runs = [{"plant": "fo", "actor": "rl", "temperature": None, "seed": s, "best_gap": None,
             "rule": "ddpg", "options": "paper",
             "critic_bias": None, "selector": {"regions_visited": [0], "agreement": None},
             "setting": {"a_l": 1, "a_hid": 8, "bs": 16}, "diverged": s == 1,
             "train_J": [-9.0, -8.0] if s != 1 else [-9.0, None],
             "eval": {"episodes": [0, 2], "J": [-10.0, -8.0 - s], "C": [10.0, 8.0 + s]},
             "final_cost": None if s == 1 else 8.0 + s, "final_J": None if s == 1 else -8.0 - s,
             "gap": None, "optimal_cost": None} for s in range(3)]
    results.write_results(tmp_path, runs)
    json.loads((tmp_path / "results.json").read_text())  # strict JSON: no NaN
    assert "NaN" not in (tmp_path / "results.json").read_text()
    results.write_curves(tmp_path, runs)
    assert "NaN" not in (tmp_path / "curves.csv").read_text()
    row, = results.summary_rows(runs)
    assert row["seeds"] == 3 and row["diverged"] == 1
    assert row["final_J_mean"] == pytest.approx(-9.0) and row["final_J_std"] == pytest.approx(1.0)



@pytest.mark.parametrize("text,message", [
    ("plants = [fo\n", "is malformed"),
    ('preset = "fig4"\n', "unknown preset 'fig4'"),
    ("warp = 3\n", "unknown keys ['warp']"),
])
def test_bad_config_file(tmp_path, capsys, text, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(SystemExit) as e:
        sweep.main(["--config", str(bad)])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_cli_process_gives_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "prl_jax.sweep", "--plant", "hopper"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown plant 'hopper'" in proc.stderr and "Traceback" not in proc.stderr
