"""Trackers: what a run's chunks measured, written live and read back."""

import csv
import importlib.util
import json

import numpy as np
import pytest

from prl_jax import sweep, trackers

needs_tensorboardx = pytest.mark.skipif(importlib.util.find_spec("tensorboardX") is None,
                                        reason="the trackers extra (tensorboardX) is not installed")


@needs_tensorboardx
def test_tensorboard_scalars_read_back_per_run_and_step(tmp_path):
    tb = trackers.make("tensorboard", tmp_path)
    grid_by_seed = np.array([[1.5, 2.5, 3.5], [4.0, 5.0, 6.0]])  # 2 grid values x 3 seeds
    tb(10, {"episodes": 20, "C": grid_by_seed, "critic_loss": grid_by_seed / 10}, run="fo PRL")
    tb(20, {"episodes": 20, "C": grid_by_seed - 1, "critic_loss": grid_by_seed / 20}, run="fo PRL")
    tb.close()
    back = trackers.read_tensorboard(tmp_path)
    assert len(back) == 12 and "episodes" not in str(back)  # 2 metrics x 6 runs; the total is no scalar
    assert back["fo_PRL/C/grid1_seed2"] == [(10, 6.0), (20, 5.0)]
    assert back["fo_PRL/critic_loss/grid0_seed0"] == [(10, pytest.approx(0.15)), (20, pytest.approx(0.075))]
    one = trackers.make("tensorboard", tmp_path / "one")
    one(5, {"C": np.array([2.0])})  # a run without a name, one seed
    one.close()
    assert trackers.read_tensorboard(tmp_path / "one") == {"C/seed0": [(5, 2.0)]}


@pytest.mark.skipif(importlib.util.find_spec("wandb") is None, reason="the trackers extra (wandb) is not installed")
def test_wandb_offline_scalars_read_back_with_each_runs_own_step(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)  # offline is the tracker's own choice
    wb = trackers.make("wandb", tmp_path)
    grid_by_seed = np.array([[1.5, 2.5, 3.5], [4.0, 5.0, 6.0]])
    wb(10, {"episodes": 20, "C": grid_by_seed, "critic_loss": grid_by_seed / 10}, run="fo PRL T=0.01")
    wb(5, {"episodes": 20, "C": np.array([7.0, 8.0])}, run="mr RL")  # another group, earlier in its run
    wb(20, {"episodes": 20, "C": grid_by_seed - 1, "critic_loss": grid_by_seed / 20}, run="fo PRL T=0.01")
    wb.close()
    back = trackers.read_wandb(tmp_path)  # read at once: close() leaves the file complete
    assert len(back) == 14  # 2 metrics x 6 runs, and 2 seeds of the other group
    assert back["fo PRL T=0.01/C/grid1_seed2"] == [(10, 6.0), (20, 5.0)]
    assert back["fo PRL T=0.01/critic_loss/grid0_seed0"] == [(10, pytest.approx(0.15)), (20, pytest.approx(0.075))]
    assert back["mr RL/C/seed1"] == [(5, 8.0)]
    assert list(tmp_path.glob("wandb/offline-run-*"))  # an offline run, for `wandb sync`


def test_a_tracker_that_cannot_run_is_refused_in_one_line(monkeypatch, capsys):
    with pytest.raises(ValueError, match="unknown tracker 'mlflow'; choose from tensorboard, wandb"):
        trackers.make("mlflow", ".")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboardX" else real(name, *a))
    with pytest.raises(SystemExit) as e:
        sweep.main(["--plant", "fo", "--track", "tensorboard", "--no-reference", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "the tensorboardX package is not installed" in err[0]


#: a user's evaluation metric in a module of their own (the docs' example, docs/training.md)
USER_METRIC = '''
import jax.numpy as jnp
from prl_jax import hjb


def hjb_residual(view):
    value = hjb.value_from_critic(view.q_value, view.policy)
    r, _ = hjb.along_trajectory(value, view.system, view.params, view.trajectory.states)
    return {"hjb_rms": jnp.sqrt(jnp.mean(r ** 2))}


hjb_residual.summary = ("hjb_rms",)
'''


@pytest.mark.slow
@needs_tensorboardx
def test_the_sweep_reports_every_chunk_of_every_group_live_with_a_users_metric(tmp_path, monkeypatch):
    (tmp_path / "hjb_metrics.py").write_text(USER_METRIC)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "out"
    assert sweep.main(["--plant", "fo", "--actor", "rl", "--seeds", "2", "--episodes", "20", "--eval-every", "5",
                       "--setting", "1,8,16", "--c-hid", "16", "--buffer-size", "500", "--no-reference",
                       "--no-figures", "--quiet", "--out", str(out), "--track", "tensorboard",
                       "--eval-metrics", "hjb_metrics:hjb_residual"]) == 0
    back = trackers.read_tensorboard(out / "tensorboard")
    runs = json.loads((out / "results.json").read_text())["runs"]
    curves = list(csv.DictReader((out / "curves.csv").open()))
    for i, run in enumerate(runs):
        g, s = run["index_in_group"]  # a sweep's group is a grid of configs x seeds
        assert len(run["eval"]["hjb_rms"]) == len(run["eval"]["episodes"]) == 5
        assert all(v > 0 for v in run["eval"]["hjb_rms"])
        # curves.csv: the metric on the evaluation episodes, empty between
        mine = {int(r["episode"]): r["eval_hjb_rms"] for r in curves if int(r["run"]) == i}
        assert {e: float(mine[e]) for e in run["eval"]["episodes"]} == dict(zip(run["eval"]["episodes"],
                                                                                run["eval"]["hjb_rms"]))
        assert mine[3] == ""
        for key in ("C", "hjb_rms"):
            tag = [t for t in back if t.endswith(f"/{key}/grid{g}_seed{s}")]
            assert len(tag) == 1, back.keys()
            steps, values = zip(*back[tag[0]])
            # one point per chunk, at the episodes done, each the evaluation that ended the chunk
            evals = dict(zip(run["eval"]["episodes"], run["eval"][key]))
            assert len(steps) >= 2 and steps[-1] == 20
            np.testing.assert_allclose(values, [evals[s] for s in steps], rtol=1e-6)
    summary = (out / "summary.md").read_text()
    row = next(line for line in summary.splitlines() if line.startswith("| RL"))
    assert "| hjb_rms |" in summary
    assert float(row.split("|")[-2]) == pytest.approx(np.median([r["eval"]["hjb_rms"][-1] for r in runs]), rel=1e-3)
