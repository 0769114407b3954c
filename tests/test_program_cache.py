"""prl_jax.program_cache: a run's programs exported to disk, loaded by a later process
without tracing, and keyed by everything they are built from."""

import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

from prl_jax import execution, program_cache
from prl_jax.config import Config
from prl_jax.execution import run

# one worker: the tests share the SMALL RL program on two seeds
pytestmark = pytest.mark.xdist_group("small_rl")


def _fresh_process_memory(monkeypatch):
    """What a new process has in memory: no trainer and no compiled program."""
    monkeypatch.setattr(execution, "_PROGRAMS", type(execution._PROGRAMS)())
    monkeypatch.setattr(execution, "_TRAINERS", type(execution._TRAINERS)())


def _keys_asked(monkeypatch) -> list:
    keys, real = [], program_cache.load
    monkeypatch.setattr(program_cache, "load", lambda key: keys.append(key) or real(key))
    return keys


def test_a_run_loaded_from_disk_traces_nothing_and_equals_the_traced_run(monkeypatch):
    config = Config(actor="rl", **SMALL)
    first = run(config, seeds=2)  # traced here, or already by another test of the session
    _fresh_process_memory(monkeypatch)
    monkeypatch.setattr(program_cache, "export", lambda *a, **k: pytest.fail("traced a program kept on disk"))
    again = run(config, seeds=2)
    assert again.programs_from == "disk"
    np.testing.assert_array_equal(first.train_J, again.train_J)
    np.testing.assert_array_equal(first.eval_C, again.eval_C)
    chex.assert_trees_all_equal(first.actor_params, again.actor_params)
    assert run(config, seeds=2).programs_from == "memory"  # and kept in memory from then on


def test_an_unreadable_file_is_traced_again_and_replaced(monkeypatch):
    config = Config(actor="rl", **SMALL)
    first = run(config, seeds=2)
    keys = _keys_asked(monkeypatch)
    _fresh_process_memory(monkeypatch)
    assert run(config, seeds=2).programs_from == "disk"
    path = program_cache._path(keys[-1])
    path.write_bytes(b"torn")
    _fresh_process_memory(monkeypatch)
    again = run(config, seeds=2)
    assert again.programs_from == "compiled"
    np.testing.assert_array_equal(first.eval_C, again.eval_C)
    assert program_cache.load(keys[-1]) is not None  # the file was written again, whole


@pytest.mark.parametrize("fields,seeds", [
    (dict(actor="rl", **SMALL), 2),
    # a rule whose critic is one of a stacked pair (the program of test_rules' twin critics)
    pytest.param(dict(actor="rl", rule="td3", **{**SMALL, "episodes": 10}), 4, marks=pytest.mark.slow)])
def test_a_fresh_process_compiles_the_runs_three_programs_and_nothing_else(fields, seeds):
    """A warm process compiles the run's start, chunk and finish from the files (JAX's
    persistent cache answers them) and nothing else: no eager JAX operation on the way in
    or out, its progress reports included (each would compile a small program of its own in
    every fresh process: 5-40 ms on this project's 2-core CPU, about 1 s of a warm sweep's
    start in all before they were taken out); a second run in that process compiles
    nothing, and evaluating one of its policies compiles only the trajectory's program.
    Nor does it import scipy, as jax.export's set-up of LAPACK would (0.12-0.22 s of a
    warm sweep); a program that calls LAPACK, loaded and lowered in that process
    afterwards, still gets it set up, and inverts its matrix."""
    import json
    import os
    import subprocess
    from pathlib import Path
    first = run(Config(**fields), seeds=seeds)  # its programs on disk, in this session's cache
    one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    inverse = program_cache.export(jnp.linalg.inv, (jax.ShapeDtypeStruct((3, 3), np.float32),), one, one)
    key = "test-lapack-inverse"  # one file, rewritten by each session
    assert program_cache.store(key, [inverse])
    probe = ("import json, sys\nfrom helpers import xla_compiles\nfrom prl_jax.config import Config\n"
             "from prl_jax.execution import run\nconfig, seeds = Config(**json.loads(sys.argv[1])), int(sys.argv[2])\n"
             "heard = []\n"
             "with xla_compiles() as loading:\n    a = run(config, seeds=seeds, progress=lambda e, m: heard.append(m))\n"
             "with xla_compiles() as again:\n    b = run(config, seeds=seeds)\n"
             "import jax\nfrom prl_jax.execution import evaluate\n"
             "with xla_compiles() as judged:\n    evaluate(a.trainer, jax.tree.map(lambda p: p[0], a.actor_params))\n"
             "scipy_after_runs = 'scipy' in sys.modules\n"
             "import numpy as np\nfrom prl_jax import program_cache as pc\n"
             "(inv,) = pc.load(sys.argv[3])\none = jax.sharding.SingleDeviceSharding(jax.devices()[0])\n"
             "inverted = pc.Program(pc.lower_exported(inv, one, one).compile(), inv.in_tree, inv.out_tree)\n"
             "m = np.array([[2, 1, 0], [0, 3, 1], [1, 0, 4]], np.float32)\n"
             "print(json.dumps([a.programs_from, len(loading), b.programs_from, len(again), len(judged), len(heard),\n"
             "                  a.eval_C.tolist(), scipy_after_runs, np.asarray(inverted(m)).tolist(),\n"
             "                  'scipy' in sys.modules]))\n")
    tests = str(Path(__file__).parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", probe, json.dumps(fields), str(seeds), key], capture_output=True,
                          text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    (source, loading, source_again, again, judged, heard, eval_C, scipy_after_runs, inverted,
     scipy_at_the_end) = json.loads(done.stdout.splitlines()[-1])
    assert (source, loading, source_again, again, heard) == ("disk", 3, "memory", 0, 1)
    assert judged == 1  # evaluating a policy: its trajectory's program, and no eager operation
    np.testing.assert_array_equal(np.asarray(eval_C, np.float32), first.eval_C)
    assert (scipy_after_runs, scipy_at_the_end) == (False, True)
    np.testing.assert_allclose(np.asarray(inverted) @ [[2, 1, 0], [0, 3, 1], [1, 0, 4]], np.eye(3), atol=1e-5)


def test_a_module_calls_lapack_when_it_names_any_kernel_jaxlib_registers_for_it():
    """The check that lets ``lower_exported`` skip jax.export's LAPACK set-up (skipped
    for a program that calls LAPACK, the kernel crashes the process): every kernel
    jaxlib registers counts, ``lapack_*`` or not."""
    m, v = jax.ShapeDtypeStruct((3, 3), np.float32), jax.ShapeDtypeStruct((3,), np.float32)
    module = lambda f, *args: jax.export.export(jax.jit(f))(*args).mlir_module_serialized
    assert program_cache._calls_lapack(module(jnp.linalg.inv, m))
    assert program_cache._calls_lapack(module(lambda a: jnp.linalg.eigh(a)[0], m))
    tridiagonal = lambda dl, d, du, b: jax.lax.linalg.tridiagonal_solve(dl, d, du, b[:, None])
    assert program_cache._calls_lapack(module(tridiagonal, v, v, v, v))  # tridiagonal_solve_perturbed_ffi
    assert not program_cache._calls_lapack(module(lambda a: jnp.tanh(a @ a).sum(), m))


def test_the_key_follows_every_input_of_the_programs(monkeypatch, tmp_path):
    config = Config(actor="rl", **SMALL)
    key = lambda c=config, fp="plant-a", *parts: program_cache.run_key(c, fp, *(parts or ("layout",)))
    assert key() == key() and len(key()) == 32
    assert key(config.replace(sigma=0.3)) == key()             # traced: an argument of the same program
    assert key(config.replace(n_step=3)) != key()              # static: another program
    assert key(config, "plant-b") != key()                     # another plant fingerprint
    assert key(config, "plant-a", "other layout") != key()     # other shapes or devices
    before = key()
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    assert key() != before                                     # XLA's flags
    monkeypatch.delenv("XLA_FLAGS")
    import jax
    with jax.default_matmul_precision("highest"):
        assert key() != before                                 # JAX's settings, as the tracing thread sees them
    from prl_jax import threefry
    with monkeypatch.context() as m:
        m.setattr(threefry, "_state", {"done": True, "unrolled": not threefry._state["unrolled"]})
        assert key() != before                                 # threefry's CPU lowering

    # a user's rule by module:attribute: editing its module changes the key
    (tmp_path / "my_rule_mod.py").write_text("from prl_jax.rules import make_rule as rule\nA = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    user = config.replace(rule="my_rule_mod:rule")
    k1 = key(user)
    (tmp_path / "my_rule_mod.py").write_text("from prl_jax.rules import make_rule as rule\nA = 2\n")
    assert key(user) != k1
    sys.modules.pop("my_rule_mod", None)


def test_only_a_population_compiles_a_program_per_count_of_real_runs(monkeypatch):
    """Runs of 3 and 4 seeds both pad to a run axis of 4 on two devices: one program set,
    unless the runs are a population, whose steps select among the real members only."""
    _fresh_process_memory(monkeypatch)
    asked = []
    monkeypatch.setattr(program_cache, "compile_cached",
                        lambda key, *a: asked.append(key) or ((None, None, None), "compiled"))
    sharding, _ = execution.run_sharding(4)
    keys, hp = np.zeros((4, 2), np.uint32), {"tau": np.zeros(4, np.float32)}
    for config, programs in ((Config(actor="rl", **SMALL), 1), (Config(actor="rl", **SMALL, population_every=10), 2)):
        trainer, before = execution.cached_trainer(config), len(asked)
        sources = [execution._programs(trainer, sharding, keys, hp, 1, n)[-1] for n in (3, 4)]
        assert len(asked) - before == programs and len(set(asked[before:])) == programs
        assert sources == (["compiled", "memory"] if programs == 1 else ["compiled", "compiled"])


def test_the_stopped_runs_choice_is_compiled_in_only_where_a_run_has_a_convergence_rule(monkeypatch):
    """``run`` leaves out the per-run choice of a stopped run's frozen learner
    (``Trainer.blocks(stops=False)``) where every run's patience is 0, and keeps it for a
    convergence rule, also one that only a grid's second setting has; the two are separate
    program sets (compiles nothing)."""
    from prl_jax.config import stack_hparams
    _fresh_process_memory(monkeypatch)
    base, stopping = Config(actor="rl", **SMALL), Config(actor="rl", **SMALL, patience=20.0)
    seen, real = [], execution._programs

    class Asked(Exception):
        pass

    def asked(*a, stops, **kw):
        seen.append(stops)
        raise Asked
    monkeypatch.setattr(execution, "_programs", asked)
    for config, grid in ((base, None), (stopping, None), (base, stack_hparams([base, stopping])),
                         (base, stack_hparams([base, base]))):
        with pytest.raises(Asked):
            run(config, seeds=2, grid=grid)
    assert seen == [False, True, True, False]
    keys = []
    monkeypatch.setattr(program_cache, "compile_cached", lambda key, *a: keys.append(key) or ((None, None, None), "compiled"))
    sharding, _ = execution.run_sharding(2)
    trainer = execution.cached_trainer(base)
    sources = [real(trainer, sharding, np.zeros((2, 2), np.uint32), {"tau": np.zeros(2, np.float32)}, 1, 2, stops=s)[-1]
               for s in (False, True, False)]
    assert sources == ["compiled", "compiled", "memory"] and len(set(keys)) == 2


def test_no_key_where_the_cache_cannot_vouch_for_the_run(monkeypatch):
    class MyConfig(Config):  # methods of a user's class are code no key covers
        pass
    assert program_cache.run_key(MyConfig(actor="rl", **SMALL), "fp", "layout") is None
    monkeypatch.setenv("PRL_JAX_CACHE", "off")
    assert program_cache.run_key(Config(actor="rl", **SMALL), "fp", "layout") is None
    assert not program_cache.store(None, ())


def test_a_program_kept_on_a_full_disk_leaves_no_temporary_file(tmp_path, monkeypatch):
    import errno
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path))

    def full(*a):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(program_cache.os, "replace", full)
    assert not program_cache.store("k", ())
    monkeypatch.undo()
    assert list((tmp_path / "programs").iterdir()) == []
    monkeypatch.setenv("PRL_JAX_CACHE", str(tmp_path))
    assert program_cache.store("k", ()) and program_cache.load("k") == ()


@pytest.mark.slow
def test_an_actor_passed_as_an_object_is_never_kept_on_disk(monkeypatch):
    from prl_jax.networks import RLActor
    keys = _keys_asked(monkeypatch)
    result = run(Config(actor="rl", **SMALL), seeds=2, actor=RLActor(n_u=1, a_l=1, a_hid=8))
    assert keys == [None] and result.programs_from == "compiled"


@pytest.mark.slow
def test_a_new_refiner_takes_its_programs_from_disk_and_refines_alike(monkeypatch):
    import jax
    import jax.numpy as jnp

    from prl_jax import refine
    from prl_jax.refine import make_refiner
    turned_on, real_on = [], refine.use_compilation_cache
    monkeypatch.setattr(refine, "use_compilation_cache", lambda: turned_on.append(1) or real_on())
    trainer = execution.cached_trainer(Config(plant="fo", actor="rl", a_hid=16))
    p = trainer.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))
    batch = jax.tree.map(lambda a: jnp.stack([a, 0.5 * a]), p)  # two policies
    small = dict(rounds=1, search_rounds=2, max_candidates=4, fit_steps=50, steps=40)
    keys = _keys_asked(monkeypatch)
    out = make_refiner(trainer, **small)(batch)
    assert keys and keys[-1] is not None
    assert turned_on  # JAX's persistent cache too, so a later process's compile is a hit
    monkeypatch.setattr(program_cache, "export", lambda *a, **k: pytest.fail("traced a program kept on disk"))
    monkeypatch.setattr(refine, "_PROGRAMS", type(refine._PROGRAMS)())  # what a new process has in memory
    again = make_refiner(trainer, **small)(batch)
    np.testing.assert_array_equal(again.cost, out.cost)
    chex.assert_trees_all_equal(again.params, out.params)


def test_a_refiners_programs_are_keyed_by_what_they_are_built_from(monkeypatch):
    """Refiners that differ only in what steers the loop around the programs (rounds,
    search_rounds, tol; max_candidates below the polish's 4 margins) ask for the same
    programs; any constant a program is built from asks for others (compiles nothing)."""
    import jax
    import jax.numpy as jnp

    from prl_jax import refine
    monkeypatch.setattr(refine, "_PROGRAMS", type(refine._PROGRAMS)())
    keys = []

    class Asked(Exception):
        pass

    def asked(key, *a):
        keys.append(key)
        raise Asked
    monkeypatch.setattr(program_cache, "compile_cached", asked)
    trainer = execution.cached_trainer(Config(plant="fo", actor="rl", a_hid=16))
    p = trainer.actor.init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))
    batch = jax.tree.map(lambda a: a[None], p)

    def key(**settings):
        with pytest.raises(Asked):
            refine.make_refiner(trainer, **settings)(batch)
        return keys[-1]
    base = key()
    assert base is not None and key(rounds=1, search_rounds=0, tol=0.1) == base
    assert key(max_candidates=1) == key(max_candidates=4) != base   # the search's width: max(., 4)
    built_from = dict(steps=100, lr=1e-3, rho=10.0, clip_norm=2.0, schedules=2, search_steps=5, check_every=5,
                      fit_steps=10, fit_lr=1e-2, linesearch_steps=4)
    others = [key(**{name: v}) for name, v in built_from.items()]
    assert base not in others and len(set(others)) == len(others)
