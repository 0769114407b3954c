"""Nothing lost, nothing stale, every bad input a one-line answer (exit code 2)."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import SMALL

from prl_jax import sweep, systems
from prl_jax.config import Config
from prl_jax.execution import evaluate, run
from prl_jax.optimal import __main__ as optimal_cli
from prl_jax.presets import RunSpec
from prl_jax.records import load_policy
from prl_jax.sweep import runner

TINY = ["--actor", "rl", "--seeds", "1", "--episodes", "10", "--eval-every", "10", "--setting", "1,8,16",
        "--c-hid", "16", "--buffer-size", "500", "--no-figures", "--quiet"]

USER_PLANT = '''
import jax.numpy as jnp
from prl_jax import systems

WEIGHT = {weight}

def plant():
    system = systems.HybridSystem(
        name="user", n_x=1, n_u=1, t_f=0.2, dt=0.01,
        guards=(lambda p, x: x[0] > 0.5,), vector_fields=(lambda p, x, u: -x + u, lambda p, x, u: u),
        stage_costs=lambda p, x, u: x @ x + 0.1 * u @ u,
        terminal_cost=lambda p, x: WEIGHT * x[0] ** 2)
    return system, systems.make_params([1.0], -1.0, 1.0)
'''


def _main(args, capsys=None):
    code = sweep.main(args)
    return code, (capsys.readouterr().err if capsys else "")


def _fails(args, capsys, message):
    with pytest.raises(SystemExit) as e:
        sweep.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and message in err[0], err
    assert "Traceback" not in "\n".join(err)


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A user's plant module on sys.path; ``write(**kw)`` (re)writes it."""
    monkeypatch.syspath_prepend(str(tmp_path))

    def write(name="user_plant", weight=1.0, text=None):
        (tmp_path / f"{name}.py").write_text(text if text is not None else USER_PLANT.format(weight=weight))
        sys.modules.pop(name, None)
        return f"{name}:plant"
    return write


# ---- crashes and silent wrong results -----------------------------------------------------

@pytest.mark.slow
def test_a_group_whose_seeds_all_diverge_is_reported_and_the_sweep_goes_on(tmp_path, capsys):
    out = tmp_path / "d"
    code, err = _main(["--plant", "fo", "--actor", "rl,prl", "--seeds", "2", "--episodes", "10",
                       "--eval-every", "10", "--setting", "1,8,16", "--c-hid", "16", "--buffer-size", "500",
                       "--actor-lr", "1e6", "--critic-lr", "1e6", "--no-reference", "--no-figures",
                       "--quiet", "--out", str(out)], capsys)
    assert code == 0 and err.count("DIVERGED") == 2  # reported even with --quiet
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert len(runs) == 4 and all(r["diverged"] for r in runs)  # the second group ran too
    summary = (out / "summary.md").read_text()
    assert summary.count("| 2 |\n") == 2 and "n/a" in summary  # diverged counted, no statistics


@pytest.mark.slow
def test_an_edited_user_plant_never_reuses_stale_work(tmp_path, user_module, capsys):
    name = user_module(weight=1.0)
    out = tmp_path / "u"
    assert _main(["--plant", name, "--out", str(out), "--no-reference"] + TINY, capsys)[0] == 0
    before = (out / "results.json").read_text()
    user_module(weight=5.0)  # the terminal weight changes: every cached result is stale
    _fails(["--plant", name, "--out", str(out), "--no-reference"] + TINY, capsys,
           "holds a different sweep")
    assert (out / "results.json").read_text() == before
    # a fresh directory trains the edited plant, whose group id differs
    out2 = tmp_path / "u2"
    assert _main(["--plant", name, "--out", str(out2), "--no-reference"] + TINY, capsys)[0] == 0
    g1 = json.loads(before)["runs"][0]["group"]
    g2 = json.loads((out2 / "results.json").read_text())["runs"][0]["group"]
    assert g1 != g2


def test_an_edited_user_actor_or_rule_changes_the_group_id(user_module):
    from prl_jax.attributes import source_digest
    from prl_jax.config import Config
    name = user_module(name="my_actor", text="def actor(config, system):\n    raise NotImplementedError\n")
    path = name.replace(":plant", ":actor")
    config = Config(actor=path)
    specs = [RunSpec(config, 0)]
    before = runner.group_runs(specs, {"fo": "f", path: source_digest(path)})[0].id
    user_module(name="my_actor", text="def actor(config, system):\n    return None  # edited\n")
    after = runner.group_runs(specs, {"fo": "f", path: source_digest(path)})[0].id
    assert before != after and runner.group_runs(specs, {"fo": "f"})[0].id not in (before, after)


def test_an_edited_helper_module_of_a_user_actor_changes_its_digest(tmp_path, monkeypatch):
    from prl_jax.attributes import source_digest, user_sources
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "actor_helper.py").write_text("SCALE = 1.0\n")
    (tmp_path / "my_pkg").mkdir()
    (tmp_path / "my_pkg" / "__init__.py").write_text("")
    (tmp_path / "my_pkg" / "consts.py").write_text("WIDTH = 8\n")
    (tmp_path / "my_pkg" / "actors.py").write_text(
        "import numpy as np\nimport actor_helper\nfrom . import consts\nfrom .consts import WIDTH\n"
        "def actor(config, system):\n    return actor_helper.SCALE * WIDTH\n")

    def digest():
        for name in ("actor_helper", "my_pkg", "my_pkg.consts", "my_pkg.actors"):
            sys.modules.pop(name, None)
        return source_digest("my_pkg.actors:actor")

    first = digest()
    files = {p.name for p in user_sources(sys.modules["my_pkg.actors"])}
    assert files == {"actors.py", "actor_helper.py", "__init__.py", "consts.py"}  # not numpy's, not prl_jax's
    assert digest() == first                              # nothing edited: the same group id
    (tmp_path / "actor_helper.py").write_text("SCALE = 2.0\n")
    second = digest()
    assert second != first                                # a helper beside it
    (tmp_path / "my_pkg" / "consts.py").write_text("WIDTH = 16\n")
    assert digest() not in (first, second)                # a helper in its package (relative import)


def test_an_edited_config_subclass_changes_the_group_id(tmp_path, monkeypatch):
    """A --config-class's methods and defaults are code a group runs: editing its module
    changes the group's id, so no stale group is reused (the --out of the sweep before the
    edit is refused, as for an edited user actor or rule)."""
    from helpers import write_user_config

    from prl_jax import presets
    from prl_jax.program_cache import user_code
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = write_user_config(tmp_path)

    def group_id():
        sys.modules.pop(mod, None)
        config = presets.config_class(f"{mod}:MyConfig")(plant="fo")
        return runner.group_runs([RunSpec(config, 0)], user_code(config))[0].id
    first = group_id()
    assert group_id() == first
    with open(tmp_path / f"{mod}.py", "a") as f:
        f.write("\n# a method edited\n")
    assert group_id() != first
    sys.modules.pop(mod, None)


@pytest.mark.slow
def test_a_reference_cached_for_another_version_of_the_plant_is_solved_again(tmp_path, monkeypatch):
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path / "cache"))  # not answered by an optimum another test solved
    system, params = systems.make("fo")
    specs = [RunSpec(Config(plant="fo"), 0)]
    (tmp_path / "reference").mkdir()
    stale = {"cost": 1.0, "states": [], "controls": [], "modes": [], "fingerprint": "another"}
    (tmp_path / "reference" / "fo_dt0.01.json").write_text(json.dumps(stale))
    fp = {"fo": systems.fingerprint(system, params)}
    refs = runner.reference_optima(specs, tmp_path, fp, log=lambda m: None)
    assert refs["fo"]["cost"] == pytest.approx(6.600004, abs=1e-4) and refs["fo"]["fingerprint"] == fp["fo"]
    again = runner.reference_optima(specs, tmp_path, fp, log=lambda m: None)  # now a cache hit
    assert again["fo"] == json.loads((tmp_path / "reference" / "fo_dt0.01.json").read_text())


def test_a_reference_cached_for_another_dt_or_solver_is_solved_again(tmp_path, monkeypatch):
    """The cache's file name rounds dt to 6 digits, and editing prl_jax.optimal changes the
    optimum it gives: a cached optimum for another exact dt or solver code is not used."""
    from types import SimpleNamespace

    import prl_jax.optimal as optimal
    solved = []

    def solve(system, params):
        solved.append(system.dt)
        return SimpleNamespace(cost=2.0, method="fake", to_dict=lambda: {"cost": 2.0, "dt": float(system.dt)})
    monkeypatch.setattr(optimal, "solve", solve)
    monkeypatch.setenv("PRL_JAX_CACHE", "off")  # the machine's cache of optima would answer the fake solves
    system, params = systems.make("fo")
    fp = {"fo": systems.fingerprint(system, params)}
    path = tmp_path / "reference" / "fo_dt0.01.json"
    path.parent.mkdir()
    good = {"cost": 1.0, "dt": 0.01, "fingerprint": fp["fo"], "solver": runner.solver_digest()}
    lines = []
    for planted, dt, says in [(good, 0.01, None),
                              ({**good, "solver": "old"}, 0.01, "another version of prl_jax.optimal"),
                              (good, 0.0100000001, "the cached one is for dt = 0.01;"),
                              ({**good, "dt": None}, 0.01, "dt = None")]:
        path.write_text(json.dumps(planted))
        lines.clear()
        got = runner.reference_optima([RunSpec(Config(plant="fo", dt=dt), 0)], tmp_path, fp, log=lines.append)
        assert got["fo"]["cost"] == (1.0 if says is None else 2.0), (planted, dt)
        assert says is None or any(says in line for line in lines), lines
    assert solved == [0.01, 0.0100000001, 0.01]
    assert json.loads(path.read_text())["solver"] == runner.solver_digest()


def test_a_reference_that_cannot_be_read_or_cached_is_solved_and_said_in_one_line(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import prl_jax.optimal as optimal
    monkeypatch.setattr(optimal, "solve", lambda system, params: SimpleNamespace(
        cost=2.0, method="fake", to_dict=lambda: {"cost": 2.0, "dt": float(system.dt)}))
    monkeypatch.setenv("PRL_JAX_CACHE", "off")  # nor kept in the machine's cache of optima
    fp = {"fo": systems.fingerprint(*systems.make("fo"))}
    path = tmp_path / "reference" / "fo_dt0.01.json"
    path.mkdir(parents=True)  # a directory where the cached optimum goes: neither read nor written
    lines = []
    got = runner.reference_optima([RunSpec(Config(plant="fo"), 0)], tmp_path, fp, log=lines.append)
    assert got["fo"]["cost"] == 2.0
    (said,) = [line for line in lines if "not cached" in line]
    assert said.startswith("reference optimum of fo: not cached (IsADirectoryError: ") and \
        said.endswith("); a rerun solves it again"), said
    assert sorted(p.name for p in path.parent.iterdir()) == ["fo_dt0.01.json"]  # no temporary file left
    path.rmdir()
    path.write_text("{}")
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: (_ for _ in ()).throw(PermissionError(13, "denied")))
    assert runner._read_reference(path) is None  # unreadable: solved again, not a traceback


def test_an_optimum_solved_for_one_out_is_taken_from_the_machines_cache_by_the_next(tmp_path, monkeypatch):
    """A new ``--out`` (the CLI's default is a new directory per sweep) does not solve a plant
    this machine solved before: the optimum comes from prl_jax's cache directory, keyed by
    the plant's fingerprint, the exact dt and the solver's code, and is written into the
    new directory as a solve would be. Anything else about it is solved again."""
    from types import SimpleNamespace

    import prl_jax.optimal as optimal
    solved = []

    def solve(system, params):
        solved.append(system.dt)
        return SimpleNamespace(cost=7.5, method="fake", to_dict=lambda: {"cost": 7.5, "dt": float(system.dt)})
    monkeypatch.setattr(optimal, "solve", solve)
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path / "cache"))
    system, params = systems.make("fo")
    fp = {"fo": systems.fingerprint(system, params)}
    specs = [RunSpec(Config(plant="fo"), 0)]
    first = runner.reference_optima(specs, tmp_path / "a", fp, log=lambda m: None)
    assert solved == [0.01] and first["fo"]["cost"] == 7.5
    (shared,) = (tmp_path / "cache" / "reference").iterdir()
    assert json.loads(shared.read_text()) == first["fo"]
    lines = []
    second = runner.reference_optima(specs, tmp_path / "b", fp, log=lines.append)
    assert solved == [0.01] and second["fo"] == first["fo"]            # not solved again
    assert json.loads((tmp_path / "b" / "reference" / "fo_dt0.01.json").read_text()) == first["fo"]
    assert any("solved by an earlier sweep, kept in" in line for line in lines), lines
    runner.reference_optima([RunSpec(Config(plant="fo", dt=0.005), 0)], tmp_path / "c", fp, log=lambda m: None)
    runner.reference_optima(specs, tmp_path / "d", {"fo": "an edited plant"}, log=lambda m: None)
    assert solved == [0.01, 0.005, 0.01]                                # another dt, another plant
    shared.write_text("{torn")
    runner.reference_optima(specs, tmp_path / "e", fp, log=lambda m: None)
    assert solved == [0.01, 0.005, 0.01, 0.01] and json.loads(shared.read_text())["cost"] == 7.5  # replaced
    monkeypatch.setattr(runner, "solver_digest", lambda: "another solver")
    runner.reference_optima(specs, tmp_path / "f", fp, log=lambda m: None)
    monkeypatch.setenv("PRL_JAX_CACHE", "off")
    runner.reference_optima(specs, tmp_path / "g", fp, log=lambda m: None)
    assert solved == [0.01, 0.005, 0.01, 0.01, 0.01, 0.01]              # another solver; the cache off


def test_the_solver_digest_covers_every_module_of_the_lazily_loaded_optimal_package():
    # prl_jax.optimal's __init__ imports its modules by name on first use, so following its
    # imports alone digested __init__.py and nothing of the solver
    names = {str(f).replace("\\", "/").split("prl_jax/")[1] for f in runner.solver_sources()}
    assert {"optimal/__init__.py", "optimal/solver.py", "optimal/dp.py", "optimal/schedule.py",
            "optimal/lbfgs.py", "optimal/solution.py"} <= names, names
    assert "optimal/__main__.py" not in names
    assert not any(n in names for n in ("systems/fo.py", "systems/mr.py", "systems/spring.py"))


@pytest.mark.slow
def test_an_out_dir_holding_another_sweep_or_other_files_is_refused(tmp_path, capsys):
    out = tmp_path / "a"
    assert _main(["--plant", "fo", "--out", str(out), "--no-reference"] + TINY, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    _fails(["--plant", "fo", "--out", str(out), "--no-reference", "--seeds", "2"] + TINY[4:] + ["--actor", "rl"],
           capsys, "holds a different sweep")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    _fails(["--plant", "fo", "--out", str(foreign)] + TINY, capsys, "holds no prl_jax sweep")
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


@pytest.mark.slow
def test_results_name_their_device_count_and_a_late_backend_start_is_announced():
    result = run(Config(actor="rl", **SMALL), seeds=2)
    assert result.n_devices == len(jax.devices()) == 2  # conftest: PRL_JAX_HOST_DEVICES=2
    code = textwrap.dedent("""
        import warnings
        import jax, jax.numpy as jnp
        jnp.zeros(1)  # a JAX operation before prl_jax asks: the backend starts with 1 device
        from prl_jax.devices import use_host_devices
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            n = use_host_devices()  # what execution.run calls first, and records as n_devices
        print(n, len(jax.devices()), any("may differ from those of the same seeds" in str(x.message) for x in w))
    """)
    env = {**os.environ, "PRL_JAX_HOST_DEVICES": "2"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.stdout.split() == ["1", "1", "True"], proc.stderr[-2000:]
    fresh = subprocess.run([sys.executable, "-c", "import jax\nfrom prl_jax.devices import use_host_devices\n"
                            "print(use_host_devices(), len(jax.devices()))"],
                           capture_output=True, text=True, timeout=120, env=env)
    assert fresh.stdout.split() == ["2", "2"], fresh.stderr[-2000:]  # import jax first is harmless


@pytest.mark.slow
def test_a_resume_under_another_device_count_is_refused(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["--plant", "fo", "--out", str(out), "--no-reference", "--setting", "1,8,8"] + TINY
    assert _main(args, capsys)[0] == 0
    groups = sorted((out / "groups").glob("*.json"))
    assert len(groups) == 2
    # two groups on two devices: one device each
    assert {r["n_devices"] for r in json.loads((out / "results.json").read_text())["runs"]} == {1}
    groups[1].unlink()
    assert _main(args, capsys)[0] == 0  # a resume under the same count: the same layout
    # as if the first attempt ran with 3 devices (3 > 2 groups: each group on all 3) and
    # stopped before its second group
    record = json.loads(groups[0].read_text())
    for r in record["runs"]:
        r["n_devices"] = 3
    groups[0].write_text(json.dumps(record))
    groups[1].unlink()
    _fails(args, capsys, "ran on 3 device(s) each and this process (2 devices) would train the rest on 1: "
                         "resuming would mix device layouts")
    assert sorted((out / "groups").glob("*.json")) == groups[:1]  # nothing trained, nothing removed


@pytest.mark.parametrize("body,problem", [
    ("    if x[0] > 0.5:\n        return -x + u\n    return u", "Python branching"),
    ("    return jnp.ones(2)", "shape (2,)"),
    ("    return jnp.where(x[0] < -0.5, jnp.nan, 1.0) * u", "non-finite"),
])
def test_the_cli_checks_a_plant_before_any_work(tmp_path, user_module, capsys, body, problem):
    text = USER_PLANT.format(weight=1.0).replace("vector_fields=(lambda p, x, u: -x + u, lambda p, x, u: u)",
                                                 "vector_fields=(field, lambda p, x, u: u)")
    text = text.replace("def plant():", f"def field(p, x, u):\n{body}\n\ndef plant():")
    name = user_module(name="broken_plant", text=text)
    out = tmp_path / "never"
    _fails(["--plant", name, "--out", str(out)] + TINY, capsys, problem)
    assert not out.exists()
    with pytest.raises(SystemExit) as e:  # the solver's CLI refuses it before solving, too
        optimal_cli.main([name])
    err = capsys.readouterr().err
    assert e.value.code == 2 and problem in err.strip().splitlines()[-1] and "Traceback" not in err, err


# ---- bad input ------------------------------------------------------------------------------

def test_bad_out_directories(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    _fails(["--out", str(a_file)] + TINY, capsys, "is a file, not a directory")
    _fails(["--out", str(a_file / "sub")] + TINY, capsys, "is a file, so no directory")
    _fails(["--out", "/proc/prl_jax_test/out"] + TINY, capsys, "cannot be created or written")
    assert a_file.read_text() == "x"


def test_sizes_that_cannot_fit_are_refused_up_front(tmp_path, capsys):
    t0 = time.perf_counter()
    # 1000 runs x 5e6-transition buffers: hundreds of GB (a million seeds would say the same,
    # after seconds of building their specs)
    _fails(["--plant", "fo", "--seeds", "1000", "--buffer-size", "5000000", "--out", str(tmp_path / "big")],
           capsys, "needs about")
    assert time.perf_counter() - t0 < 30 and not (tmp_path / "big").exists()


@pytest.mark.parametrize("flags,message", [
    (["--dt", "1e-9"], "--dt: plant 'fo' would take 10 episodes x 1,000,000,000 steps x 1 rollouts"),
    (["--episodes", "30000000"], "--episodes: plant 'fo' would take 30,000,000 episodes x 100 steps"),
    (["--seeds", "3000000"], "--seeds/--buffer-size/--dt: each fo rl group of 3000000 seeds needs about"),
    (["--dt", "1e-6", "--seeds", "200"], "group of 200 seeds needs about"),  # the per-step arrays
])
def test_plans_too_large_for_the_counters_or_memory_are_refused_before_work(flags, message, tmp_path, capsys,
                                                                            monkeypatch):
    # built as specs of one seed: a million seeds would otherwise take seconds and GBs first
    monkeypatch.setattr("prl_jax.devices.memory_available", lambda: 16 * 2 ** 30)
    from prl_jax.sweep import cli
    monkeypatch.setattr(cli, "memory_available", lambda: 16 * 2 ** 30)
    base = ["--plant", "fo", "--actor", "rl", "--seeds", "1", "--episodes", "10", "--setting", "1,8,8",
            "--no-reference", "--no-figures", "--out", str(tmp_path / "o")]
    _fails(base + flags, capsys, message)
    assert not (tmp_path / "o").exists()


def test_optimal_cli_refuses_a_dt_too_fine_for_memory(capsys, monkeypatch):
    monkeypatch.setattr("prl_jax.devices.memory_available", lambda: 16 * 2 ** 30)
    with pytest.raises(SystemExit) as e:
        optimal_cli.main(["fo", "--dt", "1e-9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1
    assert "dt=1e-09: plant 'fo' has 1,000,000,000 steps, and a solve needs about" in err[0]
    from prl_jax.optimal import solve
    system, params = systems.make("fo")
    with pytest.raises(ValueError, match="use a coarser dt"):
        solve(system.replace(dt=1e-7), params)


@pytest.mark.parametrize("args,message", [
    (["--set", "c_hid=64.5"], "Config.c_hid: must be an integer"),
    (["--set", "c_hid=true"], "Config.c_hid: must be an integer"),
    (["--set", "normalize_time=maybe"], "Config.normalize_time: must be true or false"),
    (["--set", "sigma=null"], "Config.sigma: must not be None"),
    (["--set", "sigma=high"], "Config.sigma: must be a number"),
    (["--set", "a_l=3"], "config.a_l: set by the sweep's own 'settings'"),
    (["--set", "episodes=3"], "config.episodes: set by the sweep's own 'episodes'"),
    (["--n-step", "2.5"], "argument --n-step: expected an integer"),
    (["--sigma", "nan"], "argument --sigma: expected a finite number"),
    (["--plant", ":x"], "plant ':x': expected 'package.module:attribute'"),
    (["--dt", "0.3"], "plant 'fo': t_f=1.0 is not a multiple of dt=0.3"),
    (["--actor", "no_such_module:actor"], "actor 'no_such_module:actor': cannot import module"),
    (["--rule", "prl_jax.rules:no_such_rule"], "module 'prl_jax.rules' has no attribute 'no_such_rule'"),
    (["--preset", "nope"], "unknown preset 'nope'"),
    (["--plant", "hopper"], "unknown plant 'hopper'"),
    (["--algo", "ppo"], "actors: unknown actor 'ppo'"),
    (["--actor", "rl", "--rule", "sarsa"], "unknown learning rule"),
    (["--options", "best"], "unknown option set 'best'"),
    (["--setting", "2,64"], "expected a_l,a_hid,bs"),
    (["--temperature", "0"], "temperatures"),
    (["--seeds", "x"], "invalid int value"),
    (["--set", "warp=3"], "unknown Config fields ['warp']"),
    (["--config", "/nonexistent.toml"], "does not exist"),
    # a repeated axis value would train the same seeds twice and count them as more seeds
    (["--actor", "rl,rl"], "actors (--actor): rl given more than once"),
    (["--plant", "fo,fo"], "plants (--plant): fo given more than once"),
    (["--temperature", "0.01,0.01"], "temperatures (--temperature): 0.01 given more than once"),
    (["--setting", "1,8,8", "--setting", "1,8,8"], "settings (--setting): [1, 8, 8] given more than once"),
    # values float32 cannot hold
    (["--actor", "prl", "--temperature", "1e-300"], "temperature"),
    (["--set", "tau=1e-300"], "Config.tau: underflows float32 to 0.0"),
    (["--sigma", "1e39"], "Config.sigma: overflows float32"),
    (["--out", ""], "--out: an empty path"),
    (["--out", "x" * 300], "is 300 bytes, more than the 255 a file name may have"),
])
def test_bad_input_is_one_line_naming_the_problem(args, message, capsys):
    _fails(args, capsys, message)


@pytest.mark.parametrize("value", ["abc", "0"])
def test_a_bad_device_count_is_one_line(value, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("PRL_JAX_HOST_DEVICES", value)
    _fails(["--out", str(tmp_path / "o")] + TINY, capsys, "PRL_JAX_HOST_DEVICES must be")
    assert not (tmp_path / "o").exists()


def test_float32_range_is_checked_in_the_api():
    with pytest.raises(ValueError, match="Config.temperature: underflows float32"):
        Config(actor="prl", temperature=1e-300)
    with pytest.raises(ValueError, match="Config.critic_lr: overflows float32"):
        Config(critic_lr=1e39)
    assert Config(sigma=0.0).sigma == 0.0 and Config(sigma=2e-38).sigma == 2e-38


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_a_deeply_nested_sweep_file_is_one_line(tmp_path, capsys, suffix):
    path = tmp_path / f"deep{suffix}"
    path.write_text("[" * 100_000 + "]" * 100_000 if suffix == ".json" else "a = " + "[" * 100_000 + "]" * 100_000)
    _fails(["--config", str(path)], capsys, "nested too deeply")


@pytest.mark.parametrize("text,suffix,message", [
    ('[1, 2]', ".json", "expected a table of sweep keys at the top, got a list"),
    ('plants = [1, 2]\n', ".toml", "plants: need a non-empty list of names"),
    ('plants = "fo"\n', ".toml", "plants: need a non-empty list of names"),
    ('seeds = 2.5\n', ".toml", "seeds: need an integer >= 1"),
    ('[config]\nplant = "mr"\n', ".toml", "config.plant: set by the sweep's own 'plants'"),
])
def test_malformed_sweep_files(tmp_path, capsys, text, suffix, message):
    path = tmp_path / f"bad{suffix}"
    path.write_text(text)
    _fails(["--config", str(path)], capsys, message)


def test_a_user_module_that_does_not_import(user_module, capsys):
    name = user_module(name="syntax_error_plant", text="def plant(:\n")
    _fails(["--plant", name] + TINY, capsys, "cannot import module 'syntax_error_plant' (SyntaxError")


@pytest.mark.parametrize("args,message", [
    (["fo", "--dt", "0"], "must be a finite number > 0"), (["fo", "--dt", "-0.01"], "must be a finite number > 0"),
    (["fo", "--dt", "nan"], "must be a finite number > 0"), (["fo", "--dt", "inf"], "must be a finite number > 0"),
    (["fo", "--dt", "0.3"], "is not a multiple of dt=0.3"), (["fo", "--seed", "-1"], "must be >= 0"),
    (["fo", "hopper"], "unknown plant 'hopper'"), (["fo", "--json", "/proc/x/y.json"], "does not exist"),
])
def test_optimal_cli_rejects_bad_input_before_solving(args, message, capsys, monkeypatch):
    from prl_jax.optimal import solver

    def no_solve(*a, **k):
        raise AssertionError("a solve ran before the input was checked")
    monkeypatch.setattr(solver, "solve", no_solve)
    monkeypatch.setattr(solver, "solve_continuation", no_solve)
    with pytest.raises(SystemExit) as e:
        optimal_cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and message in err[0], err


# Ctrl-C's default disposition in the sweep's process, as a command started from a terminal
# has: a child inherits an ignored SIGINT (a test runner's worker can leave it ignored, a
# shell does for its background jobs), and the sweep keeps that choice, so it would run on.
# (A preexec_fn would fork this multithreaded process; this execs instead.)
_DEFAULT_SIGINT = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
                   "os.execv(sys.executable, [sys.executable, '-m', 'prl_jax.sweep', *sys.argv[1:]])")


def _interrupt_after(seconds, args):
    env = {**os.environ, "PRL_JAX_CACHE": "off"}
    proc = subprocess.Popen([sys.executable, "-c", _DEFAULT_SIGINT] + args, stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)
    time.sleep(seconds)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.slow
@pytest.mark.parametrize("seconds", [0.3, 6.0])  # during the imports; during checks/compilation
def test_ctrl_c_at_any_moment_exits_130_with_one_line(tmp_path, seconds):
    # 5000 episodes (the last --episodes wins): a sweep that cannot end before the signal
    code, err = _interrupt_after(seconds, ["--plant", "fo", "--out", str(tmp_path / "i")] + TINY
                                 + ["--episodes", "5000"])
    assert code == 130 and "Traceback" not in err and "interrupted" in err, err[-2000:]


@pytest.mark.parametrize("body,code,err", [
    ("def main(): raise KeyboardInterrupt", 130, "interrupted\n"),  # while the command runs
    ("def main(): return 3", 3, ""),                                # its own code, untouched
    ("raise KeyboardInterrupt", 130, "interrupted\n"),              # while it imports
    ("os.kill(os.getpid(), signal.SIGINT); time.sleep(30)", 130, "interrupted\n"),  # a signal then
    # it leaves without the interpreter's teardown, but its atexit handlers run, and a
    # thread Python would wait for is waited for
    ("import atexit, sys; atexit.register(lambda: print('bye', file=sys.stderr)); main = lambda: 0", 0, "bye\n"),
    ("import sys, threading; threading.Thread(target=lambda: (time.sleep(0.5), print('thread done', file=sys.stderr)))"
     ".start(); main = lambda: 2", 2, "thread done\n"),
])
def test_run_main_ends_a_command_with_its_code_or_130_and_one_line(body, code, err):
    """``interrupt.run_main`` around a hand-made command (``load`` runs ``body`` and returns
    ``main``), in a process of its own: it exits with os._exit (after the atexit handlers,
    unless a non-daemon thread still runs)."""
    script = textwrap.dedent(f"""
        import os, signal, time
        from prl_jax.interrupt import run_main
        def load():
            {body}
            return main
        run_main(load)
        """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr) == (code, err)


def test_the_progress_line_writes_to_stderr_as_it_is_when_the_sweep_runs(capsys):
    """Not the stream of the moment the module was imported (a default argument would be)."""
    assert runner.Progress([]).stream is sys.stderr


def test_python_api_bad_input():
    for seeds in ("10", 1.5, [1, "2"], True):
        with pytest.raises(TypeError, match="seeds"):
            run(Config(**SMALL), seeds=seeds)
    with pytest.raises(ValueError, match="Config.x0_noise: must be finite"):
        Config(x0_noise=math.inf)
    system, params = systems.make("fo")
    with pytest.raises(ValueError, match="the control sequence is not finite"):
        systems.rollout(system, params, np.full((100, 1), np.nan, np.float32))
    with pytest.raises(ValueError, match="x0 is not finite"):
        systems.rollout_policy(system, params.replace(x0=np.array([np.nan], np.float32)), lambda o: o[:1])


def test_load_policy_says_what_is_missing(tmp_path):
    run_record = {"group": "abc", "index_in_group": [0, 0], "config": Config().to_dict()}
    with pytest.raises(ValueError, match="is not a directory"):
        load_policy(tmp_path / "nowhere", run_record)
    with pytest.raises(ValueError, match="params/abc.npz is missing"):
        load_policy(tmp_path, run_record)
    with pytest.raises(ValueError, match=r"has no \['group', 'index_in_group'\]"):
        load_policy(tmp_path, {"config": {}})
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "abc.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="plant 'fo' changed since this run was trained"):
        load_policy(tmp_path, {**run_record, "fingerprint": "0123456789ab"})
    from prl_jax.results import save_params
    save_params(tmp_path / "params" / "abc.npz", {"params": {"w": np.zeros((1, 2, 3))}},
                {"params": {"w": np.zeros((1, 2, 3))}})  # 1 config x 2 seeds
    with pytest.raises(ValueError, match=r"index_in_group \[0, 5\] is outside .*1 configs x 2 seeds"):
        load_policy(tmp_path, {**run_record, "index_in_group": [0, 5]})
    with pytest.raises(ValueError, match=r"abc.npz holds no kept-best actor .*kept_best=False"):
        load_policy(tmp_path, run_record, kept_best=True)   # a file of a prl_jax that saved only the final one


# ---- small things ---------------------------------------------------------------------------

@pytest.mark.slow
def test_summary_title_names_the_sweep_and_rl_only_has_no_temperature(tmp_path, capsys):
    out = tmp_path / "t"
    assert _main(["--plant", "fo", "--out", str(out), "--no-reference"] + TINY, capsys)[0] == 0
    summary = (out / "summary.md").read_text()
    assert summary.startswith("# Sweep `quick + --plant --actor --seeds --episodes --setting")
    assert "## fo\n" in summary and "T = " not in summary
    assert systems.switch_times([0] * 82 + [1], 0.01) == [(0.82, 0, 1)]


def test_refine_on_a_plant_whose_margins_cannot_be_derived_is_refused_before_training(tmp_path, user_module,
                                                                                       capsys):
    """The user plant declares no margins: its guard x > 0.5 gets x - 0.5 derived
    (tests/test_systems.py); one deciding through == has none, and is refused."""
    name = user_module(text=USER_PLANT.format(weight=1.0).replace("x[0] > 0.5", "x[0] == 0.5"))
    out = tmp_path / "o"
    _fails(["--plant", name, "--refine", "--out", str(out)] + TINY, capsys,
           "--refine: plant 'user' gives no margins and guard 0 (R1) has none to derive: its result comes "
           "through `eq`, which has no margin")
    assert not out.exists()


@pytest.mark.slow
def test_a_refinement_that_fails_after_training_keeps_the_trained_group(tmp_path, capsys, monkeypatch):
    def broken(record, trainer, actor_params):
        raise RuntimeError("schedule search blew up")
    monkeypatch.setattr(runner, "refine_record", broken)
    out = tmp_path / "o"
    code, err = _main(["--plant", "fo", "--refine", "--no-reference", "--out", str(out)] + TINY, capsys)
    assert code == 0, err
    assert "refinement of fo RL (1,8,16) x1 seeds failed (RuntimeError: schedule search blew up)" in err
    records = [json.loads(p.read_text()) for p in (out / "groups").glob("*.json")]
    assert len(records) == 1 and all("refined" not in r for r in records[0]["runs"])
    assert json.loads((out / "results.json").read_text())["runs"][0]["final_cost"] is not None
    # rerun with --refine: the finished group is refined now, and its params file is gone
    for f in (out / "params").glob("*.npz"):
        f.unlink()
    code, err = _main(["--plant", "fo", "--refine", "--no-reference", "--out", str(out)] + TINY, capsys)
    assert code == 0, err
    assert "refinement of fo RL (1,8,16) x1 seeds failed (FileNotFoundError" in err and "Traceback" not in err


def test_a_group_that_raises_an_error_without_a_message_is_one_line(tmp_path, capsys, monkeypatch):
    """(Its report read the message's first line, and an empty message has none: the sweep
    crashed with an IndexError.)"""
    def launch(*a, **k):
        raise RuntimeError()
    monkeypatch.setattr(runner, "launch_group", launch)
    code, err = _main(["--plant", "fo", "--no-reference", "--out", str(tmp_path / "o")] + TINY, capsys)
    assert code == 1 and "group fo RL (1,8,16) x1 seeds failed: RuntimeError: " in err and "Traceback" not in err


@pytest.mark.slow
def test_a_failure_after_a_group_is_written_does_not_report_it_failed(tmp_path, capsys, monkeypatch):
    """The intermediate results.json after a group (runner.assemble) fails once: the group
    is written, so the sweep says what failed after it, writes results.json at its end and
    exits 0 (it reported the group failed and exited 1)."""
    real, calls = runner.assemble, []

    def assemble_once_broken(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("figure backend missing")
        return real(*a, **k)
    monkeypatch.setattr(runner, "assemble", assemble_once_broken)
    out = tmp_path / "o"
    code, err = _main(["--plant", "fo", "--no-reference", "--out", str(out)] + TINY, capsys)
    assert code == 0, err
    assert "after it: ValueError: figure backend missing" in err and "failed" not in err
    assert len(calls) == 2 and not list((out / "claims").glob("*.json"))
    assert json.loads((out / "results.json").read_text())["runs"][0]["final_cost"] is not None


@pytest.mark.parametrize("left", ["torn", "another version's"])
def test_a_checkpoint_the_sweep_cannot_resume_is_dropped_and_its_group_trained_afresh(tmp_path, capsys, left):
    # the group id does not cover every file (the CLI, plots) or package version that a
    # checkpoint's key does: a checkpoint left by another version used to fail its group on
    # every rerun, until it was deleted by hand
    from prl_jax import checkpoints
    out = tmp_path / "out"
    args = ["--plant", "fo", "--out", str(out), "--no-reference"] + TINY
    assert _main(args, capsys)[0] == 0
    (record,) = (out / "groups").glob("*.json")
    first = json.loads(record.read_text())
    record.unlink()
    ckpt = out / "checkpoints" / record.with_suffix(".npz").name
    ckpt.parent.mkdir(exist_ok=True)
    if left == "torn":
        ckpt.write_bytes(b"PK\x03\x04 torn")
    else:
        checkpoints.save(ckpt, key="written-by-another-version", chunks_done=1, state={"a": np.zeros(2)}, hp={},
                         parts=[])
    code, said = _main(args, capsys)
    assert code == 0, said
    assert said.count("starts afresh: checkpoint") == 1 and "failed" not in said, said
    assert not ckpt.exists()
    again = json.loads(record.read_text())
    assert [r["final_cost"] for r in again["runs"]] == [r["final_cost"] for r in first["runs"]]


def test_a_group_file_that_cannot_be_read_is_one_line_not_a_crash(tmp_path):
    from prl_jax import results as results_io
    (tmp_path / "groups" / "a.json").mkdir(parents=True)   # a directory where a record should be
    (tmp_path / "groups" / "b.json").write_text(json.dumps({"runs": [{"key": ["k", 0]}]}))
    lines = []
    assert list(results_io.read_groups(tmp_path, lines.append)) == ["b"]
    assert lines == ["group file a.json cannot be read (Is a directory): its group is trained again"]


@pytest.mark.slow
def test_corrupted_files_in_out_are_redone_with_one_line(tmp_path, capsys):
    """A group file or cached optimum that cannot be read, or is not what it should be, is
    trained or solved again (one line says so) and rewritten; an unreadable sweep.json is
    refused in one line. Nothing crashes, and the redone results are the same."""
    from prl_jax.optimal import Solution
    out = tmp_path / "o"
    args = ["--plant", "fo", "--out", str(out)] + [a for a in TINY if a != "--quiet"]
    assert _main(args, capsys)[0] == 0
    group, ref = next((out / "groups").glob("*.json")), next((out / "reference").glob("*.json"))
    final = lambda: json.loads((out / "results.json").read_text())["runs"][0]["final_cost"]
    want, c_star = final(), json.loads(ref.read_text())["cost"]
    for content in (b"\xff\xfe not utf-8", b"{}", b"[]", b'{"runs": [1, 2]}'):
        group.write_bytes(content)
        code, err = _main(args, capsys)
        assert code == 0 and f"group file {group.name}" in err and "its group is trained again" in err, err
        assert "Traceback" not in err and final() == want and json.loads(group.read_text())["runs"]
    for content in (ref.read_bytes()[:40], b"\x00garbage", b'{"cost": "cheap", "controls": []}'):
        ref.write_bytes(content)
        code, err = _main(args, capsys)
        assert code == 0 and f"the cached file {ref.name} is unreadable; not used" in err, err
        assert Solution.from_dict(json.loads(ref.read_text())).cost == c_star
    (out / "sweep.json").write_bytes(b"\xff\xfe")
    _fails(args, capsys, "its sweep.json is unreadable (not JSON)")


def test_user_code_that_raises_is_one_line(user_module, capsys, tmp_path):
    name = user_module(name="raising_plant", text="def plant():\n    raise RuntimeError('no such valve')\n")
    message = f"plant '{name}': calling it raised RuntimeError: no such valve"
    _fails(["--plant", name, "--out", str(tmp_path / "o")] + TINY, capsys, message)
    with pytest.raises(SystemExit) as e:
        optimal_cli.main([name])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and message in err[0], err
    actor = user_module(name="raising_actor", text="def actor(config, system):\n    raise KeyError('width')\n")
    _fails(["--actor", actor.replace(":plant", ":actor"), "--out", str(tmp_path / "o")] + TINY[2:], capsys,
           "actor 'raising_actor:actor': calling it raised KeyError: 'width'")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_combination_the_rule_refuses_is_caught_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "o"
    _fails(["--policy-delay", "2", "--out", str(out)] + TINY, capsys,
           "Config.policy_delay=2: rule 'ddpg' updates the actor at every critic update")
    assert not out.exists()  # no claim left behind: the corrected command is not "a different sweep"
    assert _main(["--policy-delay", "2", "--rule", "td3", "--out", str(out)] + TINY, capsys)[0] == 0


@pytest.mark.slow
def test_api_misuse_is_refused_at_the_entry_point_naming_the_argument():
    from prl_jax.config import stack_hparams
    from prl_jax.execution import evaluate
    from prl_jax.refine import make_refiner
    config = Config(**{**SMALL, "actor": "rl"})
    r = run(config, seeds=2)
    one = jax.tree.map(lambda a: a[0], r.actor_params)
    with pytest.raises(ValueError, match=r"refine: got one policy's actor parameters; give a batch"):
        make_refiner(r.trainer)(one)
    with pytest.raises(ValueError, match=r"evaluate: expected one policy's actor parameters \(they have "
                                         r"leading axes \(2,\): pick one policy"):
        evaluate(r.trainer, r.actor_params)
    with pytest.raises(ValueError, match="evaluate: the parameters are not this trainer's actor's"):
        evaluate(r.trainer, {"params": np.zeros(3)})
    # caught before anything trains: none of these compiles or runs a program
    grid = stack_hparams([config, config])
    with pytest.raises(ValueError, match=r"grid arrays have different lengths: 2 \(actor_lr.*3 \(sigma\)"):
        run(config, seeds=2, grid={**grid, "sigma": np.array([0.1, 0.2, 0.3])})
    with pytest.raises(ValueError, match=r"grid keys must be the traced fields .*unknown \['warp'\]"):
        run(config, seeds=2, grid={**grid, "warp": np.zeros(2)})
    with pytest.raises(ValueError, match=r"missing \['tau'\]"):
        run(config, seeds=2, grid={k: v for k, v in grid.items() if k != "tau"})
    with pytest.raises(ValueError, match=r"grid\['sigma'\] has shape \(\)"):
        run(config, seeds=2, grid={**grid, "sigma": np.float32(0.1)})
    # each value as its field's own check takes it (these trained, to NaN, before)
    with pytest.raises(ValueError, match=r"grid\['temperature'\]\[1\]: must be > 0, got 0.0"):
        run(config, seeds=2, grid={**grid, "temperature": np.array([0.01, 0.0])})
    with pytest.raises(ValueError, match=r"grid\['tau'\]\[0\]: must be in \(0, 1\], got 7.0"):
        run(config, seeds=2, grid={**grid, "tau": np.array([7.0, 0.01])})
    with pytest.raises(ValueError, match=r"grid\['tau'\] must hold numbers"):
        run(config, seeds=2, grid={**grid, "tau": np.array(["a", "b"])})
    with pytest.raises(TypeError, match="progress must be a callable"):
        run(config, seeds=2, progress="x")
    with pytest.raises(TypeError, match="config must be a prl_jax Config, got str"):
        run("fo")


@pytest.mark.slow
def test_a_full_disk_is_one_line_and_leaves_whole_files_only(tmp_path, capsys, monkeypatch):
    import builtins
    import errno

    from prl_jax import results as results_io
    out = tmp_path / "full"
    args = ["--plant", "fo", "--out", str(out), "--no-reference", "--setting", "1,8,8"] + TINY

    class Full:
        """A file that takes a few bytes and then reports a full disk."""
        def __init__(self, f):
            self.f = f
        def write(self, data):
            self.f.write(data[:10])
            raise OSError(errno.ENOSPC, "No space left on device", self.f.name)
        def __getattr__(self, name):
            return getattr(self.f, name)
        def __enter__(self):
            return self
        def __exit__(self, *exc):
            self.f.close()

    def open_(path, *a, **k):
        f = builtins.open(path, *a, **k)
        name = Path(path).name
        return Full(f) if name.startswith("results.json.") and name.endswith(".tmp") else f

    monkeypatch.setattr(results_io, "open", open_, raising=False)
    code, err = _main(args, capsys)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, lines
    assert "no space left on the device" in lines[0] and "1 finished group(s) are kept whole" in lines[0]
    assert "Traceback" not in err
    assert not list(out.rglob("*.tmp"))                      # no temporary file left behind
    groups = list((out / "groups").glob("*.json"))
    assert len(groups) == 1 and json.loads(groups[0].read_text())["runs"]  # the group written whole
    monkeypatch.undo()
    assert _main(args, capsys)[0] == 0                       # space again: the rest is trained
    assert len(json.loads((out / "results.json").read_text())["runs"]) == 2


def test_records_reach_the_disk_and_the_outputs_rebuilt_from_them_skip_the_fsync(tmp_path, monkeypatch):
    from prl_jax import results as results_io
    synced, fsync = [], os.fsync
    monkeypatch.setattr(results_io.os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or fsync(fd))
    results_io.atomic_write(tmp_path / "groups" / "g.json", "{}")
    results_io.save_params(tmp_path / "params" / "g.npz", {"w": np.ones(2)}, {"w": np.ones(2)})
    results_io.write_results(tmp_path, [])
    results_io.write_curves(tmp_path, [])
    assert sorted(Path(f).name.split(".")[0] for f in synced) == ["g", "g"]
    assert json.loads((tmp_path / "results.json").read_text()) == {"runs": []} and (tmp_path / "curves.csv").is_file()


def test_a_built_in_rules_code_digest_is_kept_on_disk_under_the_digest_of_the_sources(tmp_path, monkeypatch, request):
    from prl_jax.sweep import runner
    request.addfinalizer(runner.code_digest.cache_clear)  # what this test leaves in it is not the real digest
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path))
    runner.code_digest.cache_clear()  # as in a new process
    computed = runner._code_digest("ddpg")
    assert runner.code_digest("ddpg") == computed
    (file,) = (tmp_path / "code_digest").iterdir()
    assert file.read_text() == computed and file.name.endswith("-ddpg")
    runner.code_digest.cache_clear()
    monkeypatch.setattr(runner, "_code_digest", lambda rule: pytest.fail("parsed the sources again"))
    assert runner.code_digest("ddpg") == computed              # a later process reads it
    file.write_text("torn")
    runner.code_digest.cache_clear()
    monkeypatch.setattr(runner, "_code_digest", lambda rule: "0123456789ab")
    assert runner.code_digest("ddpg") == "0123456789ab" == file.read_text()  # unreadable: computed, replaced
    runner.code_digest.cache_clear()
    monkeypatch.setattr(runner.environment, "__wrapped__", lambda: "e" * 64)  # edited sources
    assert runner.code_digest("ddpg") == "0123456789ab" and len(list(file.parent.iterdir())) == 2
    runner.code_digest.cache_clear()
    monkeypatch.setattr(runner, "_code_digest", lambda rule: "abcdef012345")
    assert runner.code_digest("user_mod:rule") == "abcdef012345"  # a user rule's: its modules are not in the key
    assert len(list(file.parent.iterdir())) == 2
    monkeypatch.setenv("PRL_JAX_CACHE", "off")
    runner.code_digest.cache_clear()
    assert runner.code_digest("td3") == "abcdef012345" and len(list(file.parent.iterdir())) == 2


@pytest.mark.slow
def test_group_ids_carry_the_code_each_group_runs(tmp_path):
    import shutil

    import prl_jax
    from prl_jax.attributes import package_sources
    from prl_jax.systems import PLANT_MODULES
    core = {str(p).split("prl_jax/")[-1] for p in package_sources(
        "prl_jax.execution", exclude=PLANT_MODULES + ("prl_jax.rules.ddpg", "prl_jax.rules.td3", "prl_jax.rules.sac"))}
    assert {"execution.py", "train.py", "evaluation.py", "networks.py", "buffer.py", "population.py",
            "rules/exploration.py", "systems/core.py", "systems/env.py", "systems/rollout.py"} <= core
    assert not {"systems/fo.py", "systems/mr.py", "systems/ex1.py", "systems/spring.py"} & core  # own fingerprints
    # an isolated copy of the package, edited file by file
    shutil.copytree(Path(prl_jax.__file__).parent, tmp_path / "prl_jax",
                    ignore=shutil.ignore_patterns("__pycache__"))
    # one process (the copy's import costs seconds): the digests, then again after each
    # file's edit in turn (code_digest is cached per process: emptied before each asking)
    edits = ["rules/td3.py", "rules/sac.py", "rules/ddpg.py", "train.py", "execution.py", "systems/env.py",
             "systems/fo.py"]
    # a user rule built on ddpg's pieces, through a helper module of its own
    (tmp_path / "user_rule.py").write_text("from user_rule_helper import rule\n")
    (tmp_path / "user_rule_helper.py").write_text("from prl_jax.rules import ddpg\nrule = ddpg.make\n")
    # and one registered by name from a user module
    (tmp_path / "user_reg.py").write_text("import prl_jax.rules.ddpg\nfrom prl_jax import registry\n\n"
                                          "def rule(ctx):\n    return prl_jax.rules.ddpg.make(ctx)\n\n"
                                          "registry.register('rule', 'my_ddpg', rule)\n")
    probe = ("import sys\nimport user_reg\nfrom prl_jax.sweep.runner import code_digest\n"
             "rules = ('ddpg', 'td3', 'sac', 'user_rule:rule', 'my_ddpg')\n"
             "show = lambda: code_digest.cache_clear() or print(*map(code_digest, rules), flush=True)\n"
             "show()\n"
             "for name in sys.argv[1:]:\n"
             "    with open('prl_jax/' + name, 'a') as f:\n"
             "        f.write('\\n# edited\\n')\n"
             "    show()\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", probe, *edits], capture_output=True, text=True, env=env,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first, second, third, fourth, fifth, sixth, seventh, eighth = (line.split() for line in proc.stdout.splitlines())
    assert len(set(first[:3])) == 3 and first[3] == first[4] == first[0]  # the user's rules run ddpg's code
    # td3's groups only: not ddpg's, whose pieces td3 replaces, nor sac's, nor the user's
    assert [a == b for a, b in zip(first, second)] == [True, False, True, True, True]
    assert [a == b for a, b in zip(second, third)] == [True, True, False, True, True]      # sac groups only
    assert all(a != b for a, b in zip(fourth, third))  # td3, sac and the user's rules build on ddpg's pieces
    assert all(a != b for a, b in zip(fifth, fourth))                              # the trainer: every group
    assert all(a != b for a, b in zip(sixth, fifth))                               # its execution: every group
    assert all(a != b for a, b in zip(seventh, sixth))      # the plants' steps and rewards: every group
    assert eighth == seventh                                # a built-in plant: its fingerprint, not the code's


@pytest.mark.slow
def test_a_config_subclass_reaches_the_rule_the_records_and_load_policy(tmp_path, monkeypatch):
    from helpers import write_user_config
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = write_user_config(tmp_path)
    out = tmp_path / "out"
    assert sweep.main(["--plant", "fo", "--out", str(out), "--no-reference", "--config-class", f"{mod}:MyConfig",
                       "--rule", f"{mod}:rule", "--set", "huber_delta=0.5", "--set", "label=huber"] + TINY) == 0
    (rec,) = json.loads((out / "results.json").read_text())["runs"]
    assert rec["config_class"] == f"{mod}:MyConfig"
    assert (rec["config"]["huber_delta"], rec["config"]["label"]) == (0.5, "huber")
    # the rule read both fields inside the program: its metrics, averaged over the block
    assert rec["eval"]["delta"][1:] == [0.5] and rec["eval"]["label_len"][1:] == [5.0]
    trainer, actor, _ = load_policy(out, rec)
    assert type(trainer.config).__name__ == "MyConfig" and trainer.config.huber_delta == 0.5
    assert evaluate(trainer, actor)["cost"] == pytest.approx(rec["final_cost"], rel=1e-6)


@pytest.mark.parametrize("flag,value", [("--plant", "fo,"), ("--temperature", "0.1,,0.2"), ("--setting", "1,,8,8")])
def test_an_empty_item_in_a_comma_separated_flag_is_refused_not_dropped(flag, value, capsys, tmp_path):
    # '0.1,,0.2' ran two temperatures and '--plant fo,' one plant, silently
    _fails([flag, value, "--out", str(tmp_path / "o")], capsys, f"got {value!r} (an empty item)")


def test_objects_passed_for_a_plant_actor_critic_rule_or_devices_are_checked_by_name():
    # each used to fail deep inside (an AttributeError on 'str', an IndexError on [])
    from prl_jax.execution import launch
    config = Config(actor="rl", episodes=10)
    for kw, says in [({"plant": "fo"}, "plant must be a (HybridSystem, PlantParams) pair"),
                     ({"actor": 1}, "actor must be a flax module"), ({"critic": "x"}, "critic must be a flax module"),
                     ({"rule": 1}, "rule must be a factory"), ({"devices": []}, "devices must be a non-empty list"),
                     ({"devices": "cpu"}, "devices must be a non-empty list"), ({"devices": [0]}, "of jax devices")]:
        with pytest.raises(TypeError, match=re.escape(says)):
            launch(config, 1, **kw)


def test_a_params_file_that_is_not_one_says_so_naming_it(tmp_path):
    from prl_jax.results import load_params
    (tmp_path / "garbage.npz").write_bytes(b"not a zip")
    np.savez(tmp_path / "wrong.npz", foo=np.zeros(2))
    np.savez(tmp_path / "critic_only.npz", **{"critic/x": np.zeros(2)})
    for name, why in [("garbage", "not an .npz archive"), ("wrong", "an array 'foo' that is not actor/"),
                      ("critic_only", "no actor/ arrays")]:
        with pytest.raises(ValueError, match=f"{name}.npz is not a params file that a sweep wrote \\({why}"):
            load_params(tmp_path / f"{name}.npz")
    with pytest.raises(FileNotFoundError, match="missing.npz is missing"):
        load_params(tmp_path / "missing.npz")


def test_evaluate_names_a_leaf_of_the_wrong_shape_and_refuses_a_config():
    from prl_jax.execution import cached_trainer
    trainer = cached_trainer(Config(actor="rl"))
    p = trainer.actor.init(jax.random.PRNGKey(0), np.zeros((1, trainer.system.obs_dim), np.float32))
    with pytest.raises(ValueError, match=re.escape("['params']['MLP_0']['Dense_0']['bias'] has shape (1,), this "
                                                   "actor's is (64,)")):
        evaluate(trainer, jax.tree.map(lambda a: a[..., :1], p))
    with pytest.raises(TypeError, match="the first argument must be a Trainer .* got Config"):
        evaluate(Config(), p)
