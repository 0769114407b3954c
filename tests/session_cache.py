"""Where a test session keeps prl_jax's caches (``PRL_JAX_CACHE``): in pytest's own cache
directory, so that the next session in the same checkout reuses what this one compiled.

The suite is compile-bound, and every cache under ``PRL_JAX_CACHE`` is keyed by what its
entries are built from (JAX's persistent cache by the lowered program, XLA's flags and
versions; prl_jax's program cache, checked plants and optima by prl_jax's sources too),
so an entry a later session reads is the one it would have made. Tests that assert that
something compiles give themselves a cache of their own (``tmp_path`` or ``off``), as
they must anyway: in one session another test may have compiled the same program first.
``pytest --cache-clear`` starts cold; without pytest's cache (``-p no:cacheprovider``)
the session takes a temporary directory, removed when it ends.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

#: past this size the oldest files go, down to half of it (a cold full suite writes about
#: 55 MB; each edit of prl_jax's sources adds the programs it changes)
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
    if path is None:
        path = tempfile.mkdtemp(prefix="prl_jax_test_cache_")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
    else:
        prune(Path(path), MAX_BYTES)
    os.environ["PRL_JAX_CACHE"] = path
    return path


def prune(root: Path, max_bytes: int) -> int:
    """If the files under ``root`` hold more than ``max_bytes``, delete the oldest (by
    modification time; names break ties) until at most half remains. Returns the bytes
    deleted. A file another process removes meanwhile is skipped."""
    files = []
    for path in root.rglob("*"):
        try:
            if path.is_file() and not path.is_symlink():
                st = path.stat()
                files.append((st.st_mtime, str(path), st.st_size))
        except OSError:
            continue
    total = sum(size for *_, size in files)
    if total <= max_bytes:
        return 0
    deleted = 0
    for _, name, size in sorted(files):
        if total - deleted <= max_bytes // 2:
            break
        try:
            os.remove(name)
        except OSError:
            continue
        deleted += size
    return deleted
