"""The test session's cache directory: pytest's cache, kept and pruned; a temporary one
without it; a user's own left alone."""

import os
import types

import session_cache


def _files(root, sizes):
    """Files f0, f1, ... of the given sizes, each older than the next (access and modification
    times 1000, 1001, ...)."""
    for i, size in enumerate(sizes):
        path = root / ("sub" if i % 2 else ".") / f"f{i}"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(b"x" * size)
        os.utime(path, (1000 + i, 1000 + i))


def _left(root):
    return sorted(p.name for p in root.rglob("f*"))


def test_prune_deletes_the_oldest_files_down_to_half_the_cap_only_when_over_it(tmp_path):
    _files(tmp_path, [40, 30, 20, 10, 5])            # 105 bytes, f0 the oldest
    assert session_cache.prune(tmp_path, 105) == 0   # at the cap: nothing goes
    assert _left(tmp_path) == ["f0", "f1", "f2", "f3", "f4"]
    # over a cap of 100: oldest first until <= 50 remain, 105 - 40 - 30 = 35
    assert session_cache.prune(tmp_path, 100) == 70
    assert _left(tmp_path) == ["f2", "f3", "f4"]
    # by age, not by name: f5, written last but dated oldest, goes first, and f2, made the
    # newest, stays; 65 bytes over a cap of 60: f5 and f3 go, leaving 25 <= 30
    (tmp_path / "f5").write_bytes(b"x" * 30)
    os.utime(tmp_path / "f5", (900, 900))
    os.utime(tmp_path / "f2", (2000, 2000))
    assert session_cache.prune(tmp_path, 60) == 40
    assert _left(tmp_path) == ["f2", "f4"]


class _Cache:
    def __init__(self, root):
        self.root = root

    def mkdir(self, name):
        path = self.root / "d" / name
        path.mkdir(parents=True, exist_ok=True)
        return path


class _Unwritable:
    def mkdir(self, name):
        raise PermissionError(f"cannot make {name}")


def test_the_session_takes_pytests_cache_a_temporary_one_without_it_and_leaves_a_users_alone(tmp_path, monkeypatch):
    monkeypatch.delenv("PRL_JAX_CACHE", raising=False)
    monkeypatch.setattr(session_cache, "MAX_BYTES", 100)
    kept = tmp_path / "pytest" / "d" / "prl_jax"
    kept.mkdir(parents=True)
    _files(kept, [80, 40])
    assert session_cache.choose(types.SimpleNamespace(cache=_Cache(tmp_path / "pytest"))) == str(kept)
    assert os.environ["PRL_JAX_CACHE"] == str(kept) and _left(kept) == ["f1"]   # pruned on the way in
    # set (by the user, or inherited by a worker): kept as it is
    assert session_cache.choose(types.SimpleNamespace(cache=None)) == str(kept)
    monkeypatch.delenv("PRL_JAX_CACHE")
    temporary = session_cache.choose(types.SimpleNamespace(cache=None))        # -p no:cacheprovider
    assert temporary != str(kept) and os.path.isdir(temporary) and not os.listdir(temporary)
    assert os.environ["PRL_JAX_CACHE"] == temporary
    os.rmdir(temporary)
    # a checkout pytest cannot write to, and a cache directory another user left
    for cache, writable in ((_Unwritable(), True), (_Cache(tmp_path / "pytest"), False)):
        monkeypatch.delenv("PRL_JAX_CACHE")
        with monkeypatch.context() as m:
            m.setattr(os, "access", lambda path, mode: writable)
            temporary = session_cache.choose(types.SimpleNamespace(cache=cache))
        assert temporary != str(kept) and os.path.isdir(temporary) and os.environ["PRL_JAX_CACHE"] == temporary
        os.rmdir(temporary)


def test_only_the_process_that_starts_the_session_clears_pytests_cache():
    import conftest
    worker = types.SimpleNamespace(workerinput={}, option=types.SimpleNamespace(cacheclear=True))
    controller = types.SimpleNamespace(option=types.SimpleNamespace(cacheclear=True))
    for config in (worker, controller):
        assert conftest.pytest_cmdline_main(config) is None   # the command line goes on as usual
    assert worker.option.cacheclear is False and controller.option.cacheclear is True
