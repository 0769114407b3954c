"""Where a test session keeps prl_jax's caches (``PRL_JAX_CACHE``): in pytest's own cache
directory, so that the next session in the same checkout reuses what this one compiled.

The suite is compile-bound, and every cache under ``PRL_JAX_CACHE`` is keyed by what its
entries are built from (JAX's persistent cache by the lowered program, XLA's flags and the
versions; prl_jax's exported programs and reference optima by prl_jax's sources too; a
checked plant by the plant and the checker's code), so an entry a later session reads is
the one it would have made. Tests that assert that something compiles give themselves a
cache of their own (``tmp_path`` or ``off``), as they must anyway: in one session another
test may have compiled the same program first.
``pytest --cache-clear`` starts cold; without pytest's cache (``-p no:cacheprovider``)
the session takes a temporary directory, removed when it ends.
"""

from __future__ import annotations

import atexit
import os
import shutil
import stat
import tempfile
from pathlib import Path

#: a session that starts with more than this there deletes the least recently used files
#: until half remains (a cold full suite writes about 55 MB, an edit of prl_jax's sources
#: about 9 MB more: the runs' programs, exported again)
MAX_BYTES = 1 << 30


def choose(config) -> str:
    """Set ``PRL_JAX_CACHE`` for the session, unless it is set (by the user, or in an
    xdist worker by the process that started the session): ``<pytest cache>/d/prl_jax``,
    pruned to ``MAX_BYTES``, or a temporary directory, removed at exit, where there is no
    pytest cache or it cannot be written."""
    if "PRL_JAX_CACHE" in os.environ:
        return os.environ["PRL_JAX_CACHE"]
    cache = getattr(config, "cache", None)
    try:
        path = None if cache is None else str(cache.mkdir("prl_jax"))
    except OSError:  # a checkout pytest cannot write to
        path = None
    if path is not None and not os.access(path, os.W_OK | os.X_OK):  # left by another user
        path = None
    if path is None:
        path = tempfile.mkdtemp(prefix="prl_jax_test_cache_")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
    else:
        prune(Path(path), MAX_BYTES)
    os.environ["PRL_JAX_CACHE"] = path
    return path


def prune(root: Path, max_bytes: int) -> int:
    """If the files under ``root`` hold more than ``max_bytes``, delete the least recently
    used (by the later of access and modification time; names break ties) until at most
    half remains. Returns the bytes deleted. What another process removes meanwhile, a
    file or a whole directory, is skipped."""
    files = []
    for folder, _, names in os.walk(root):  # os.walk skips a directory that vanishes
        for name in names:
            path = os.path.join(folder, name)
            try:
                st = os.lstat(path)
            except OSError:
                continue
            if stat.S_ISREG(st.st_mode):
                files.append((max(st.st_atime, st.st_mtime), path, st.st_size))
    total = sum(size for *_, size in files)
    if total <= max_bytes:
        return 0
    deleted = 0
    for _, path, size in sorted(files):
        if total - deleted <= max_bytes // 2:
            break
        try:
            os.remove(path)
        except OSError:
            continue
        deleted += size
    return deleted
