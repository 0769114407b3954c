"""A run's carry on disk between chunks, so a killed run resumes where it stopped.

After a chunk the trainer's whole carry -- the runner state (parameters, optimiser
states, replay buffer, keys, counters, kept-best), the traced values (a population
changes them) and the outputs of the chunks so far -- is written as one ``.npz``
through ``results.atomic_write``: a kill leaves the previous checkpoint or the new one,
never half of one. The chunks are compiled without donating their carry, so a chunk's
carry stays readable while the next chunk runs: ``Writer`` fetches and writes it in a
thread of its own and the device never waits for the disk. ``restore`` puts every leaf back on the sharding of the program's
own template, so the chunks that follow compute exactly what they would have computed
without the kill (bit-identical results; tested with a SIGKILL between chunks).

A checkpoint names the run that wrote it (``fingerprint``: configuration, seeds, grid,
chunking, devices and the carry's shapes); one written by another run is refused
rather than half-applied (``Unusable``, which a caller that can start afresh -- the
sweep, whose checkpoints are only a cache of work -- may catch instead).
"""

from __future__ import annotations

import hashlib
import io
import json
import threading
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .results import atomic_write

FORMAT = 1


class Unusable(ValueError):
    """A checkpoint that cannot be read, or that another run wrote (other configuration,
    code, packages, seeds, chunking, devices or carry shapes)."""


def fingerprint(*parts: Any) -> str:
    """A short digest of JSON-able ``parts`` (numpy arrays as lists)."""
    text = json.dumps(parts, sort_keys=True, default=lambda a: np.asarray(a).tolist())
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def snapshot(*, key: str, chunks_done: int, state, hp, parts: list) -> dict:
    """The carry after ``chunks_done`` chunks as host arrays (blocks until they are
    computed): what ``write`` puts on disk. Taken before the next chunk, which donates
    the carry's device buffers."""
    leaves = jax.device_get(jax.tree.leaves((state, hp)))
    part_leaves = jax.device_get([jax.tree.leaves(p) for p in parts])
    arrays = {f"c{i}": np.asarray(a) for i, a in enumerate(leaves)}
    for c, p in enumerate(part_leaves):
        arrays.update({f"p{c}_{i}": np.asarray(a) for i, a in enumerate(p)})
    meta = {"format": FORMAT, "key": key, "chunks_done": chunks_done, "n_carry": len(leaves),
            "n_part": len(part_leaves[0]) if part_leaves else 0}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    return arrays


def write(path, arrays: dict) -> None:
    """A snapshot to ``path`` as one ``.npz``, atomically."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(Path(path), buf.getvalue())


def save(path, **carry) -> None:
    """``write(path, snapshot(**carry))``."""
    write(path, snapshot(**carry))


def read(path) -> tuple[dict, dict]:
    """``(meta, arrays)`` of the checkpoint at ``path``, or a ValueError that names it when
    it cannot be read (``run`` reads it before compiling, so a torn file costs nothing)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(bytes(z["meta"]).decode()), {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise Unusable(f"checkpoint {path} cannot be read ({type(e).__name__}: {e}); delete it to start "
                         f"the run afresh") from None


def restore(path, content: tuple[dict, dict], *, key: str, state, hp, part_tree) -> tuple[Any, Any, list, int]:
    """``(state, hp, parts, chunks_done)`` from the checkpoint at ``path`` whose ``content``
    ``read`` returned, each carry leaf placed like the matching leaf of the templates
    ``state`` and ``hp`` (the program's own start); ``part_tree`` is the treedef of one
    chunk's outputs."""
    path = Path(path)
    meta, data = content
    if meta.get("format") != FORMAT or meta.get("key") != key:
        raise Unusable(f"checkpoint {path} was written by another run (another configuration, code, packages, "
                       f"seeds, grid, chunking or device count); delete it or give this run another path")
    template, treedef = jax.tree.flatten((state, hp))
    if meta["n_carry"] != len(template):
        raise Unusable(f"checkpoint {path}: {meta['n_carry']} carry arrays where this run has {len(template)}")
    leaves = []
    for i, t in enumerate(template):
        a = data[f"c{i}"]
        if a.shape != t.shape or a.dtype != t.dtype:
            raise Unusable(f"checkpoint {path}: carry array {i} is {a.dtype}{list(a.shape)} where this run "
                             f"has {t.dtype}{list(t.shape)}")
        leaves.append(jax.device_put(a, t.sharding))
    state, hp = jax.tree.unflatten(treedef, leaves)
    n = meta["chunks_done"]
    parts = [jax.tree.unflatten(part_tree, [jax.device_put(data[f"p{c}_{i}"]) for i in range(meta["n_part"])])
             for c in range(n)]
    return state, hp, parts, n


def _ready(tree) -> bool:
    return all(leaf.is_ready() for leaf in jax.tree.leaves(tree))


class Writer:
    """Writes a run's checkpoints in a thread of its own while later chunks run.

    ``kept(n)``: whether the carry after ``n`` chunks is one to keep (every ``every``
    chunks, never after the last: the result follows); ``due(n)``: kept and not yet on
    disk (a resumed run has its first chunks there). ``put`` queues a chunk's (state, hp,
    parts) as it is dispatched -- usually long before it has run, since a run dispatches
    its chunks ahead -- and the thread writes the queued carries in order as their chunks
    finish; behind, it writes the newest finished one and drops the older (the newest
    checkpoint is what a resume wants). So a kill loses at most the chunks since the
    newest finished kept carry, and the one being written.
    ``wait(n)`` blocks until the checkpoint of ``n`` chunks, or a later one, is on disk;
    ``close()`` drops what waits, finishes a write under way and raises what writing
    raised (a full disk); ``abandon()`` drops what waits and returns at once (for a run
    that failed or was interrupted)."""

    def __init__(self, path, key: str, every: int, n_chunks: int, on_disk: int = 0):
        self.path, self.key, self.every, self.n_chunks = Path(path), key, every, n_chunks
        self.on_disk, self.error, self.closed = on_disk, None, False
        self.pending = []  # (n, state, hp, parts), oldest first
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def kept(self, n: int) -> bool:
        return n % self.every == 0 and n < self.n_chunks

    def due(self, n: int) -> bool:
        return self.kept(n) and self.on_disk < n

    def put(self, n: int, state, hp, parts: list) -> None:
        with self.cond:
            self.pending.append((n, state, hp, list(parts)))
            self.cond.notify_all()

    def trim(self) -> None:
        """Drop the queued carries that a newer finished one supersedes -- the writer would
        skip them -- so that they are freed while a write is under way instead of piling up
        behind a slow disk (the run polls this between chunks)."""
        with self.cond:
            ready = [i for i, (_, state, hp, _) in enumerate(self.pending) if _ready((state, hp))]
            if ready and ready[-1] > 0:
                self.pending = self.pending[ready[-1]:]

    def _loop(self) -> None:
        while True:
            with self.cond:
                self.cond.wait_for(lambda: self.pending or self.closed)
                if self.closed:
                    return
                oldest = self.pending[0]
            try:  # a chunk that failed as it ran raises here too: no traceback from this thread
                jax.block_until_ready(oldest[1:3])  # its chunk has run (outside the lock: put goes on)
                with self.cond:
                    if self.closed:
                        return
                    newest = max(i for i, (_, state, hp, _) in enumerate(self.pending)
                                 if i == 0 or _ready((state, hp)))
                    (n, state, hp, parts), self.pending = self.pending[newest], self.pending[newest + 1:]
                write(self.path, snapshot(key=self.key, chunks_done=n, state=state, hp=hp, parts=parts))
            except BaseException as e:  # raised in the caller's thread by wait / close
                with self.cond:
                    self.error, self.closed, self.pending = e, True, []
                    self.cond.notify_all()
                return
            with self.cond:
                self.on_disk = n
                self.cond.notify_all()

    def wait(self, n: int) -> None:
        with self.cond:
            self.cond.wait_for(lambda: self.on_disk >= n or self.error is not None)
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        self.abandon()
        self.thread.join()
        if self.error is not None:
            raise self.error

    def abandon(self) -> None:
        """Drop what waits and stop, without waiting or raising: the run failed or was
        interrupted (the thread may be waiting on a chunk still running; it ends when that
        chunk does, writing nothing more, or after the write it is doing)."""
        with self.cond:
            self.closed, self.pending = True, []
            self.cond.notify_all()
