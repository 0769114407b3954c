"""Checkpoints inside a run: a run stopped between chunks resumes bit-identically."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import SMALL, records

from prl_jax.config import Config
from prl_jax.execution import launch, run


def _same(a, b) -> None:
    for name in ("train_J", "eval_C", "final_cost", "best_cost", "best_episode", "diverged_at"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for pa, pb in ((a.actor_params, b.actor_params), (a.critic_params, b.critic_params),
                   (a.best_actor_params, b.best_actor_params)):
        assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb)))


def _chunks_on_disk(path: Path) -> int:
    with np.load(path) as z:
        return json.loads(bytes(z["meta"]).decode())["chunks_done"]


@pytest.mark.slow
@pytest.mark.parametrize("extra", [
    # the reference run's program is test_train's chunked run's: compiled once, on one worker
    pytest.param({}, marks=pytest.mark.xdist_group("small_prl")),
    {"population_every": 5}])  # a population: traced values change chunk by chunk
def test_a_run_killed_between_chunks_resumes_bit_identically(tmp_path, extra):
    config = Config(**{**SMALL, "actor": "prl", "eval_every": 5}, **extra)
    path, killed = tmp_path / "run.npz", tmp_path / "killed.npz"
    # the uninterrupted run: as a user runs it (its program donates its carry); the
    # population's, checkpointed but never stopped, so that it shares the stopped run's
    # program (donation changes no arithmetic, which the first case checks)
    reference = run(config, seeds=2, chunks=4, checkpoint=tmp_path / "whole.npz" if extra else None)

    job = launch(config, seeds=2, chunks=4, checkpoint=path)
    assert job.wait_chunk(1)  # two chunks done, and their checkpoint on disk:
    shutil.copy(path, killed)  # the file a SIGKILL now would leave (or a later chunk's)
    job.result()
    at_kill = _chunks_on_disk(killed)
    assert at_kill in (2, 3)  # never the last chunk: the result follows it

    with pytest.raises(ValueError, match="written by another run"):
        run(config, seeds=[7, 8], chunks=4, checkpoint=killed)
    assert _chunks_on_disk(killed) == at_kill  # a refused checkpoint is left as it was

    heard = []

    def progress(done, metrics):  # each chunk's checkpoint is on disk before progress hears of it
        heard.append(done)
        assert done == 20 or _chunks_on_disk(killed) >= done // 5

    resumed = run(config, seeds=2, chunks=4, checkpoint=killed, progress=progress)
    assert heard == [5 * c for c in range(at_kill + 1, 5)]  # only the chunks that were lost are trained
    _same(resumed, reference)
    assert not killed.exists()  # deleted once the result is in hand


@pytest.mark.parametrize("content", [b"not a checkpoint", b"PK\x03\x04 torn"])
def test_checkpoint_arguments_are_checked_before_anything_compiles(tmp_path, content, monkeypatch):
    import prl_jax.execution
    monkeypatch.setattr(prl_jax.execution, "_programs", lambda *a, **k: pytest.fail("compiled before refusing"))
    config = Config(**{**SMALL, "actor": "prl", "eval_every": 5})
    with pytest.raises(ValueError, match="checkpoint_every=0"):
        run(config, seeds=2, chunks=4, checkpoint=tmp_path / "c.npz", checkpoint_every=0)
    bad = tmp_path / "torn.npz"
    bad.write_bytes(content)
    with pytest.raises(ValueError, match="torn.npz cannot be read"):
        run(config, seeds=2, chunks=4, checkpoint=bad)


@pytest.mark.slow
def test_a_sweep_killed_mid_group_resumes_from_its_checkpoint(tmp_path, capsys):
    """SIGKILL a sweep as soon as a group's first checkpoint is on disk; the rerun resumes
    that group and its record equals an uninterrupted sweep's, timings apart."""
    # small networks: ten chunks of about 0.2 s each, time enough to kill between two
    args = ["--plant", "fo", "--actor", "rl", "--seeds", "2", "--episodes", "200", "--setting", "1,16,16",
            "--set", "eval_every=10", "--set", "c_l=1", "--set", "c_hid=32", "--no-reference", "--no-figures", "--quiet"]
    killed = tmp_path / "killed"
    env = {**os.environ, "PRL_JAX_HOST_DEVICES": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "prl_jax.sweep", *args, "--out", str(killed)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        while not list((killed / "checkpoints").glob("*.npz")) and proc.poll() is None:
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        _, stderr = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, stderr.decode()[-2000:]
    (ckpt,) = (killed / "checkpoints").glob("*.npz")
    assert 1 <= _chunks_on_disk(ckpt) < 10 and not list((killed / "groups").glob("*.json"))
    left = ckpt.read_bytes()
    torn = ckpt.with_name(f"{ckpt.name}.0123abcd.tmp")  # what a kill during a checkpoint's write leaves
    torn.write_bytes(left[:100])

    assert subprocess.run([sys.executable, "-m", "prl_jax.sweep", *args[:-1], "--out", str(killed)], env=env,
                          capture_output=True, text=True, check=True).stderr.count("resumes from its checkpoint") == 1
    assert not list((killed / "checkpoints").glob("*.npz"))  # deleted with the record written
    assert not torn.exists()  # removed by the process that took the group
    # a kill between writing the record and removing the checkpoint: the next sweep removes it
    ckpt.write_bytes(left)
    subprocess.run([sys.executable, "-m", "prl_jax.sweep", *args, "--out", str(killed)], env=env, check=True)
    assert not ckpt.exists()
    whole = tmp_path / "whole"
    assert subprocess.run([sys.executable, "-m", "prl_jax.sweep", *args, "--out", str(whole)], env=env).returncode == 0
    (a,), (b,) = (records(d).values() for d in (killed, whole))
    assert a == b


class _Chunk:
    """A stand-in for a dispatched chunk's output array: ready once ``finish`` is called."""

    def __init__(self):
        self.done = threading.Event()

    def is_ready(self):
        return self.done.is_set()

    def block_until_ready(self):
        self.done.wait(30)
        return self

    def finish(self):
        self.done.set()


def test_the_writer_keeps_every_carry_as_its_chunk_finishes_and_skips_to_the_newest_when_behind(tmp_path,
                                                                                                 monkeypatch):
    """A run dispatches its chunks long before they run: the writer writes each queued carry
    once its chunk has finished, in order, and when several have finished meanwhile only the
    newest (the checkpoint a resume wants)."""
    from prl_jax import checkpoints
    written = []
    monkeypatch.setattr(checkpoints, "snapshot", lambda **kw: kw["chunks_done"])
    monkeypatch.setattr(checkpoints, "write", lambda path, n: written.append(n))
    writer = checkpoints.Writer(tmp_path / "c.npz", "key", every=1, n_chunks=9)
    chunks = {n: _Chunk() for n in range(1, 9)}
    for n, c in chunks.items():  # all dispatched at once, none run yet
        writer.put(n, {"x": c}, {}, [])
    chunks[1].finish()
    writer.wait(1)
    chunks[2].finish()
    writer.wait(2)
    assert written == [1, 2]
    for n in (4, 5, 3):  # three finish while the writer waits on chunk 3
        chunks[n].finish()
    writer.wait(5)
    chunks[6].finish()
    writer.wait(6)
    # closed while chunk 7 still runs: the writer stops when it has run, writing nothing more
    closer = threading.Thread(target=writer.close)
    closer.start()
    with writer.cond:
        writer.cond.wait_for(lambda: writer.closed, timeout=10)
    chunks[7].finish()
    closer.join(10)
    assert not closer.is_alive() and written == [1, 2, 5, 6]


def test_carries_a_newer_finished_one_supersedes_are_freed_while_a_write_is_under_way(tmp_path, monkeypatch):
    from prl_jax import checkpoints
    writing, release, written = threading.Event(), threading.Event(), []
    monkeypatch.setattr(checkpoints, "snapshot", lambda **kw: kw["chunks_done"])

    def slow_write(path, n):
        writing.set()
        release.wait(10)
        written.append(n)
    monkeypatch.setattr(checkpoints, "write", slow_write)
    writer = checkpoints.Writer(tmp_path / "c.npz", "key", every=1, n_chunks=9)
    chunks = {n: _Chunk() for n in range(1, 7)}
    for n, c in chunks.items():
        writer.put(n, {"x": c}, {}, [])
    chunks[1].finish()
    assert writing.wait(10)  # chunk 1's write is under way (a slow disk) ...
    for n in (2, 3, 4):      # ... while three more chunks finish
        chunks[n].finish()
    writer.trim()
    assert [entry[0] for entry in writer.pending] == [4, 5, 6]  # 2 and 3 are no longer held
    release.set()
    writer.wait(4)
    for n in (5, 6):
        chunks[n].finish()
        writer.wait(n)
    writer.close()
    assert written == [1, 4, 5, 6]


def test_a_chunk_that_fails_as_it_runs_reaches_the_caller_not_a_thread_traceback(tmp_path, monkeypatch):
    """The writer waits on a chunk that raises (a run-time failure): the error is raised by
    wait / close in the caller's thread; the writer's thread ends quietly and drops the
    carries it held."""
    from prl_jax import checkpoints
    hooked = []
    monkeypatch.setattr(threading, "excepthook", hooked.append)

    class Failed(_Chunk):
        def block_until_ready(self):
            raise RuntimeError("chunk 1 failed on the device")

    writer = checkpoints.Writer(tmp_path / "c.npz", "key", every=1, n_chunks=3)
    writer.put(1, {"x": Failed()}, {}, [])
    writer.put(2, {"x": _Chunk()}, {}, [])
    with pytest.raises(RuntimeError, match="chunk 1 failed"):
        writer.wait(1)
    writer.thread.join(10)
    assert not writer.thread.is_alive() and writer.pending == [] and hooked == []
    writer.abandon()  # a failed run's cleanup raises nothing
    with pytest.raises(RuntimeError, match="chunk 1 failed"):
        writer.close()
    assert not (tmp_path / "c.npz").exists()


def test_a_checkpoint_names_its_plant_and_code():
    """The key a checkpoint carries (another run's is refused) changes with the plant's
    parameters, not only with the configuration: run(..., plant=(system, other params))
    on the same file is refused instead of resuming another plant's carry."""
    from prl_jax import systems
    from prl_jax.execution import checkpoint_key
    from prl_jax.train import make_trainer
    config = Config(actor="rl", **SMALL)
    system, params = systems.make("fo")
    trainers = [make_trainer(config, plant=(system, p)) for p in (params, params.replace(x0=params.x0 * 3))]
    hp = config.hparams()
    state = jax.eval_shape(trainers[0].start, jax.random.PRNGKey(0), hp)[0]
    key = lambda t, seeds=(0, 1): checkpoint_key(t, list(seeds), hp, 2, 2, state)
    assert key(trainers[0]) == key(make_trainer(config, plant=(system, params)))  # the same run
    assert len({key(trainers[0]), key(trainers[1]), key(trainers[0], (0, 2))}) == 3


def test_a_group_of_a_prime_number_of_blocks_still_runs_in_chunks():
    """A sweep group checkpoints and reports progress between chunks: 11 evaluation blocks
    (episodes 110, eval_every 10) run as 11 chunks, not as one."""
    from prl_jax.sweep.runner import _chunks
    assert [_chunks(n) for n in (20, 40, 14, 11, 13, 22, 29, 31, 1, 3)] == [10, 10, 7, 11, 13, 11, 29, 1, 1, 3]
