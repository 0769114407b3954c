"""Launchers: array tasks (--group), --assemble, submitit's local executor and a local Ray
give the same records as a local sweep; their bad input is one line."""

import importlib.util
import json

import pytest
from helpers import records

from prl_jax import sweep
from prl_jax.sweep import launchers
from prl_jax.sweep.cli import key_values

# two groups (RL, PRL), small enough to compile and train in seconds (the programs of the
# divergence test in test_reliability: its learning rates are traced, the rest is the same)
ARGS = ["--plant", "fo", "--actor", "rl,prl", "--seeds", "2", "--episodes", "10", "--set", "eval_every=10",
        "--setting", "1,8,16", "--c-hid", "16", "--buffer-size", "500", "--no-reference", "--no-figures", "--quiet"]
def _fails(args, capsys, message):
    with pytest.raises(SystemExit) as e:
        sweep.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("extra,message", [
    (["--launcher-opt", "timeout"], "--launcher-opt 'timeout': give KEY=VALUE"),
    (["--set", "eval_every"], "--set 'eval_every': give KEY=VALUE, e.g. eval_every=10"),
    (["--launcher", "slurm"], "argument --launcher: invalid choice"),
    (["--group", "0", "--assemble"], "--group and --assemble"),
    (["--group", "2"], "--group 2: this sweep has 2 group(s), numbered 0 to 1"),
    (["--checkpoint-every", "-1"], "--checkpoint-every -1"),
    (["--launcher-opt", "timeout_min=5"], "--launcher-opt timeout_min=5: an option of a cluster launcher, and "
                                          "--launcher is local"),
])
def test_launcher_flags_are_checked_before_work(tmp_path, capsys, extra, message):
    _fails([*ARGS, "--out", str(tmp_path / "out"), *extra], capsys, message)
    assert not (tmp_path / "out").exists()


def test_a_launcher_needs_an_explicit_out(capsys):
    _fails([*ARGS, "--launcher", "ray"], capsys, "--launcher ray: give --out")


def test_a_missing_engine_is_one_line(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "submitit" else real(name, *a))
    _fails([*ARGS, "--out", str(tmp_path), "--launcher", "submitit"], capsys,
           "--launcher submitit: the submitit package is not installed")


def test_a_job_trains_on_the_slot_a_local_sweep_gives_its_group():
    from types import SimpleNamespace

    from prl_jax.sweep import runner
    groups = [SimpleNamespace(work=w) for w in (5, 10, 10, 1)]
    assert runner.launch_order(groups) == [1, 2, 0, 3]  # largest first, ties in order
    # two slots: 1 -> d0, 2 -> d1, then the first to free (the least work so far, the
    # first of a tie): 0 -> d0 (10 + 5), 3 -> d1 (10 + 1)
    assert [runner.job_slot(groups, i, [["d0"], ["d1"]]) for i in range(4)] == [["d0"], ["d0"], ["d1"], ["d1"]]
    # three: 1, 2, 0 -> d0, d1, d2; group 0 (5) ends first, so 3 -> d2
    assert [runner.job_slot(groups, i, [["d0"], ["d1"], ["d2"]]) for i in range(4)] == [["d2"], ["d0"], ["d1"], ["d2"]]
    assert all(runner.job_slot(groups, i, [["d0", "d1"]]) == ["d0", "d1"] for i in range(4))  # one slot: sharded
    with pytest.raises(ValueError, match="job_slot: group 4 of a sweep of 4 group"):
        runner.job_slot(groups, 4, [["d0"]])


def test_launcher_options_are_read_as_json_where_they_parse():
    assert key_values(["timeout_min=60", "slurm_partition=gpu", "cluster=local"], "--launcher-opt", "") == {
        "timeout_min": 60, "slurm_partition": "gpu", "cluster": "local"}
    # later flags win, so a job's own --launcher/--group/--out override the submitted command's
    assert launchers.job_argv(["--launcher", "ray", "--out", "x"], "/tmp/o", 3)[-7:] == [
        "--out", "/tmp/o", "--launcher", "local", "--group", "3", "--no-figures"]


@pytest.fixture(scope="module")
def local_records(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    assert sweep.main([*ARGS, "--out", str(out)]) == 0
    return records(out)


pytestmark = pytest.mark.xdist_group("launchers")


def test_assemble_with_no_group_finished_says_so_even_when_quiet(tmp_path, capsys, monkeypatch):
    """--assemble before the array jobs claims --out (docs/sweep.md's first step); after
    jobs that all died, or on a mistyped --out, the same run must not pass in silence: it
    says that nothing has finished, with --quiet too."""
    from prl_jax.sweep import runner
    out = tmp_path / "out"
    assert sweep.main([*ARGS, "--out", str(out), "--assemble"]) == 0      # ARGS has --quiet
    said = capsys.readouterr().err.strip().splitlines()
    assert said == [f"--assemble: none of the 2 group(s) of this sweep has finished in {out}; the directory "
                    "is claimed for the sweep and its summary is empty"]
    assert (out / "sweep.json").is_file() and json.loads((out / "results.json").read_text())["runs"] == []

    def killed(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(runner, "run_groups", killed)   # every job dies before a group ends
    assert sweep.main([*ARGS, "--out", str(out)]) != 0
    monkeypatch.undo()
    capsys.readouterr()
    assert sweep.main([*ARGS, "--out", str(out), "--assemble"]) == 0
    assert "none of the 2 group(s) of this sweep has finished" in capsys.readouterr().err


@pytest.mark.slow
def test_array_tasks_then_assemble_equal_a_local_sweep(tmp_path, local_records, monkeypatch):
    """The SLURM-array path by hand: each task trains its --group, any process assembles.
    Each task trains on the device the local sweep gave its group (``runner.job_slot``;
    the two groups are as large, so they went in order), where this process holds its
    programs already."""
    import jax

    from prl_jax.sweep import runner
    real, placed = runner.launch_group, []
    monkeypatch.setattr(runner, "launch_group",
                        lambda group, devices, *a, **k: placed.append(list(devices)) or real(group, devices, *a, **k))
    out = tmp_path / "out"
    assert sweep.main([*ARGS, "--out", str(out), "--group", "1"]) == 0
    (only,) = (out / "groups").glob("*.json")
    assert json.loads(only.read_text())["programs_from"] == "memory"  # the local sweep's, on its device
    assert list(records(out).values()) == [local_records[k] for k in records(out)]  # that group only
    assert sweep.main([*ARGS, "--out", str(out), "--assemble"]) == 0  # one group missing: a partial summary
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 2  # the 2 seeds of the finished group
    assert sweep.main([*ARGS, "--out", str(out), "--group", "0"]) == 0
    written = {p.name: p.stat().st_mtime_ns for p in (out / "groups").glob("*.json")}
    assert sweep.main([*ARGS, "--out", str(out), "--group", "0"]) == 0  # finished: nothing trained again
    assert {p.name: p.stat().st_mtime_ns for p in (out / "groups").glob("*.json")} == written
    assert sweep.main([*ARGS, "--out", str(out), "--assemble"]) == 0
    assert records(out) == local_records
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 4
    slots = runner.device_slots(2, jax.devices())
    assert placed == [list(slots[1 % len(slots)]), list(slots[0])]


@pytest.mark.slow
@pytest.mark.parametrize("engine,opts", [("submitit", ["--launcher-opt", "cluster=local"]), ("ray", [])])
def test_a_cluster_engine_gives_the_records_of_a_local_sweep(tmp_path, local_records, engine, opts):
    pytest.importorskip(engine)
    out = tmp_path / "out"
    assert sweep.main([*ARGS, "--out", str(out), "--launcher", engine, *opts]) == 0
    assert records(out) == local_records
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 4
    # a rerun (or a local sweep) on the same --out trains nothing: every group is finished
    assert sweep.main([*ARGS, "--out", str(out), "--launcher", engine, *opts]) == 0
    assert records(out) == local_records
