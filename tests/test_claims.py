"""Claims on a shared --out (prl_jax.sweep.claims): one holder at a time, takeover from
the dead, and two sweeps on one directory that train each group once."""

import json
import os
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from prl_jax import sweep
from prl_jax.sweep import claims


def _plant(claims_dir, name, owner, expires):
    claims_dir.mkdir(parents=True, exist_ok=True)
    (claims_dir / f"{name}.json").write_text(json.dumps({"owner": owner, "token": "t", "expires": expires}))


def test_of_many_claimants_at_once_exactly_one_holds_the_claim(tmp_path):
    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(lambda _: claims.try_claim(tmp_path, "g"), range(8)))
    winners = [c for c in got if c is not None]
    assert len(winners) == 1 and claims.holds(winners[0])
    assert claims.try_claim(tmp_path, "g") is None          # held by a live process (this one)
    assert claims.holder_of(tmp_path, "g") == claims.owner()
    claims.release(winners[0])
    assert not (tmp_path / "g.json").exists() and claims.holder_of(tmp_path, "g") is None
    assert not list(tmp_path.glob("*.tmp"))                  # nothing half-made is left


def test_a_claim_of_a_dead_process_or_an_expired_one_is_taken_over(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)                                   # a process of this host that has exited
    _plant(tmp_path, "a", f"{socket.gethostname()}:{pid}", time.time() + 3600)
    assert claims.holder_of(tmp_path, "a") is None
    c = claims.try_claim(tmp_path, "a")
    assert c is not None and claims.holds(c)
    # another host's claim: alive until it expires
    _plant(tmp_path, "b", "elsewhere:1", time.time() + 3600)
    assert claims.try_claim(tmp_path, "b") is None and claims.holder_of(tmp_path, "b") == "elsewhere:1"
    _plant(tmp_path, "b", "elsewhere:1", time.time() - 1)
    assert claims.try_claim(tmp_path, "b") is not None
    # a torn claim file is nobody's
    (tmp_path / "c.json").write_text('{"own')
    assert claims.try_claim(tmp_path, "c") is not None
    assert not list(tmp_path.glob("*.stale"))


def test_refresh_extends_a_claim_and_a_taken_over_claim_is_no_longer_held(tmp_path):
    c = claims.try_claim(tmp_path, "g", ttl=5.0)
    before = json.loads((tmp_path / "g.json").read_text())["expires"]
    assert claims.refresh(c, ttl=100.0)
    assert json.loads((tmp_path / "g.json").read_text())["expires"] > before + 90
    _plant(tmp_path, "g", "elsewhere:1", time.time() + 100)   # someone else's now
    assert not claims.holds(c) and not claims.refresh(c)
    claims.release(c)                                           # releasing it leaves theirs alone
    assert claims.holder_of(tmp_path, "g") == "elsewhere:1"


TINY = ["--plant", "fo", "--actor", "rl", "--seeds", "1", "--episodes", "10", "--eval-every", "10",
        "--setting", "1,8,16", "--setting", "1,8,8", "--c-hid", "16", "--buffer-size", "500", "--no-figures",
        "--no-reference"]


@pytest.mark.slow
def test_a_group_claimed_by_a_stopped_job_elsewhere_is_taken_over_when_its_claim_expires(tmp_path, capsys):
    out = tmp_path / "s"
    assert sweep.main(TINY + ["--out", str(out), "--quiet"]) == 0
    groups = sorted((out / "groups").glob("*.json"))
    groups[0].unlink()
    # a job on another machine claimed that group and stopped refreshing: expires in 2 s
    _plant(out / "claims", groups[0].stem, "elsewhere:1", time.time() + 2)
    assert sweep.main(TINY + ["--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "is being trained by elsewhere:1: waiting for it" in err
    assert "trained 1 group(s)" in err
    assert groups[0].is_file() and not list((out / "claims").glob("*.json"))


@pytest.mark.slow
def test_two_sweeps_started_together_on_one_out_train_each_group_once(tmp_path):
    out = tmp_path / "shared"
    env = {**os.environ, "PRL_JAX_HOST_DEVICES": "1"}
    cmd = [sys.executable, "-m", "prl_jax.sweep"] + TINY + ["--out", str(out)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [e[-1500:] for _, e in outs]
    errs = "\n".join(e for _, e in outs)
    assert "holds no prl_jax sweep" not in errs and "different sweep" not in errs
    # each of the two groups was trained by exactly one of the processes
    assert sum(line.startswith("done ") for line in errs.splitlines()) == 2, errs[-3000:]
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert len(runs) == 2 and len({r["group"] for r in runs}) == 2
    assert not list((out / "claims").glob("*.json"))


def test_a_claim_written_on_a_full_disk_leaves_no_temporary_file(tmp_path, monkeypatch):
    import builtins
    import errno
    from pathlib import Path

    from prl_jax import results
    held = claims.try_claim(tmp_path, "g")
    real = Path.write_text

    def full(self, data, *a, **k):  # part of the file, then the disk is full
        real(self, data[:5], *a, **k)
        raise OSError(errno.ENOSPC, "No space left on device")

    class Full:  # the same, for a file written through results.atomic_write (a refresh)
        def __init__(self, f):
            self.f = f
        def write(self, data):
            self.f.write(data[:5])
            raise OSError(errno.ENOSPC, "No space left on device")
        def __enter__(self):
            return self
        def __exit__(self, *exc):
            self.f.close()
    monkeypatch.setattr(Path, "write_text", full)
    monkeypatch.setattr(results, "open", lambda path, *a, **k: Full(builtins.open(path, *a, **k)), raising=False)
    with pytest.raises(OSError, match="No space"):
        claims.refresh(held)
    with pytest.raises(OSError, match="No space"):
        claims.try_claim(tmp_path, "h")
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["g.json"] and claims.holds(held)


def _groups_whose_launch_waits(monkeypatch, until, n=1):
    """``n`` fake groups whose launch blocks (as a long compile does) until ``until()``
    holds or 10 s pass, then fails (naming which)."""
    from types import SimpleNamespace

    from prl_jax.sweep import runner

    def launch(group, devices, checkpoint=None, checkpoint_every=1, on_unusable_checkpoint=None):
        deadline = time.monotonic() + 10
        while not until() and time.monotonic() < deadline:
            time.sleep(0.005)
        raise RuntimeError("compiled" if until() else "no heartbeat during the launch")

    monkeypatch.setattr(runner, "launch_group", launch)
    groups = [SimpleNamespace(work=n - i, id=f"g{i}", label=lambda: "g") for i in range(n)]
    return groups, [], runner


def test_claims_are_refreshed_while_a_group_compiles(monkeypatch):
    beats = []
    groups, failures, runner = _groups_whose_launch_waits(monkeypatch, lambda: len(beats) >= 3)
    runner.run_groups(groups, [["dev"]], runner.Progress([], enabled=False), done=None,
                      failed=lambda g, e: failures.append((g.id, str(e))), heartbeat=lambda: beats.append(1),
                      beat_s=0.01)
    assert failures == [("g0", "compiled")]       # the heartbeat went on while launch blocked


def _beat_stopped():
    import threading
    return not any(t.name == "claims heartbeat" for t in threading.enumerate())


def _failing_heartbeat(calls):
    def heartbeat():
        calls.append(1)
        if len(calls) == 2:
            raise OSError("claims directory gone")
    return heartbeat


def test_a_heartbeat_that_fails_stops_the_sweep_with_its_error(monkeypatch):
    calls = []
    # g0's launch returns once the heartbeat's thread has stopped at its error
    groups, failures, runner = _groups_whose_launch_waits(monkeypatch, lambda: len(calls) >= 2 and _beat_stopped(), n=2)
    with pytest.raises(OSError, match="claims directory gone"):
        runner.run_groups(groups, [["dev"]], runner.Progress([], enabled=False), done=None,
                          failed=lambda g, e: failures.append(g.id), heartbeat=_failing_heartbeat(calls), beat_s=0.01)
    assert failures == ["g0"] and len(calls) == 2  # g1 never launched; the thread stopped at its error


def test_a_heartbeat_that_fails_after_the_last_group_is_said_not_raised(monkeypatch, capsys):
    calls = []
    groups, failures, runner = _groups_whose_launch_waits(monkeypatch, lambda: len(calls) >= 2)
    runner.run_groups(groups, [["dev"]], runner.Progress([], enabled=False), done=None,
                      failed=lambda g, e: failures.append(g.id), heartbeat=_failing_heartbeat(calls), beat_s=0.01)
    assert failures == ["g0"]
    assert "the heartbeat failed after the last group (OSError: claims directory gone)" in capsys.readouterr().err


def test_a_refresh_that_fails_for_a_moment_keeps_the_claim_and_one_taken_over_is_dropped(tmp_path, monkeypatch):
    """refresh_held: a write refused for a moment (a stalled NFS) is said once and tried again
    while the claim cannot lapse; a claim another process took over leaves ``mine``."""
    import errno
    mine = {g: claims.try_claim(tmp_path, g) for g in ("a", "b")}
    failing, said, clock = {}, [], [0.0]
    real = claims.atomic_write

    def flaky(path, *a, **k):
        if path.name == "a.json" and clock[0] < 10:
            raise OSError(errno.ESTALE, "Stale file handle")
        return real(path, *a, **k)
    monkeypatch.setattr(claims, "atomic_write", flaky)
    for t in (0.0, 1.0, 2.0):  # three beats while a's write is refused: said once, still held
        clock[0] = t
        claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
    assert set(mine) == {"a", "b"} and failing == {"a": 0.0}
    assert said == ["claims: refreshing the claim of group a failed (OSError: [Errno 116] Stale file handle); "
                    "trying again"]
    clock[0] = 10.0  # the write goes through again
    claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
    assert failing == {} and claims.holds(mine["a"]) and len(said) == 1
    # b is taken over by another process (its claim expired while this one stalled)
    _plant(tmp_path, "b", "elsewhere:1", time.time() + 60)
    claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
    assert set(mine) == {"a"} and "group b was taken over by another process" in said[-1]
    # a refresh that keeps failing until the claim could lapse raises
    clock[0] = 0.0
    monkeypatch.setattr(claims, "atomic_write", lambda *a, **k: (_ for _ in ()).throw(OSError(errno.EIO, "I/O")))
    claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
    clock[0] = claims.TTL_S / 2 + 1
    with pytest.raises(OSError, match="I/O"):
        claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
    # a full disk raises at once
    failing.clear()
    monkeypatch.setattr(claims, "atomic_write",
                        lambda *a, **k: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    with pytest.raises(OSError, match="No space"):
        claims.refresh_held(mine, failing, said.append, now=lambda: clock[0])
