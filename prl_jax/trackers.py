"""Live views of training: a tracker receives what each chunk of a run measured.

A tracker is a callable ``tracker(episodes_done, metrics, run="")`` -- the signature of
``run(..., progress=)`` with an optional name for the run -- with ``metrics`` as
``Launched.chunk_metrics`` gives them (``C``, ``V_pred``, ``train_J``, the rule's
metrics, the config's own evaluation metrics, each an array over the run's [grid,]
seeds), and a ``close()``. ``python -m prl_jax.sweep --track tensorboard`` (or
``wandb``) gives one to the sweep, which reports every group's chunks as they finish; in
Python pass one as ``run(config, progress=tracker)``. Both write one scalar per metric
and run, tag ``<run>/<metric>/seed<i>`` (``grid<g>_seed<i>`` with a grid), at the
episodes done; both are in the ``trackers`` extra (``pip install -e ".[trackers]"``).

``tensorboard``: TensorBoard event files through tensorboardX.
``wandb``: a Weights & Biases run in offline mode (nothing leaves the machine; ``wandb
sync <dir>/wandb/offline-run-*`` uploads it later), each run's ``<run>/episodes`` its step
metric, so groups that report in turn keep their own x-axis.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: tracker -> the package it writes with
TRACKERS = {"tensorboard": "tensorboardX", "wandb": "wandb"}


def require(name: str) -> None:
    """A ValueError of one line when the tracker ``name`` cannot run here (checked before
    any work)."""
    import importlib.util
    if name not in TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; choose from {', '.join(TRACKERS)}")
    if importlib.util.find_spec(TRACKERS[name]) is None:
        raise ValueError(f"tracker {name!r}: the {TRACKERS[name]} package is not installed "
                         "(pip install -e \".[trackers]\")")


def scalars(metrics: dict, run: str = ""):
    """``(tag, value)`` of every scalar of a chunk's metrics: ``<run>/<metric>/seed<i>``
    (``grid<g>_seed<i>`` with a grid, ``run`` for a run of no seed axis); ``episodes``,
    the run's total, is no scalar."""
    for name, value in metrics.items():
        if name == "episodes":
            continue
        value = np.asarray(value, float)
        for idx in np.ndindex(value.shape):
            where = "_".join(f"{axis}{i}" for axis, i in zip(("grid", "seed")[-len(idx):], idx)) or "run"
            yield "/".join(p for p in (run, name, where) if p), float(value[idx])


class TensorBoard:
    """Scalars of each chunk's metrics in TensorBoard event files under ``logdir``."""

    def __init__(self, logdir):
        require("tensorboard")
        from tensorboardX import SummaryWriter
        self.logdir = Path(logdir)
        self.writer = SummaryWriter(str(self.logdir))

    def __call__(self, episodes_done: int, metrics: dict, run: str = "") -> None:
        for tag, value in scalars(metrics, run):
            self.writer.add_scalar(tag, value, int(episodes_done))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class WandB:
    """Scalars of each chunk's metrics in an offline Weights & Biases run under ``logdir``."""

    def __init__(self, logdir, project: str = "prl_jax"):
        require("wandb")
        import os
        os.environ.setdefault("WANDB_ERROR_REPORTING", "false")  # no error reports sent out either
        import wandb
        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(mode="offline", dir=str(self.logdir), project=project,
                              settings=wandb.Settings(silent=True, console="off", x_disable_stats=True,
                                                      disable_git=True, disable_code=True))
        self.steps: set[str] = set()  # runs whose step metric is declared

    def __call__(self, episodes_done: int, metrics: dict, run: str = "") -> None:
        step = f"{run}/episodes" if run else "episodes"
        if step not in self.steps:  # each run's x-axis is its own episodes (runs report in turn)
            self.steps.add(step)
            self.run.define_metric(step)
            self.run.define_metric(f"{run}/*" if run else "*", step_metric=step)
        self.run.log({step: int(episodes_done), **dict(scalars(metrics, run))})

    def close(self) -> None:
        """Finish the run, with its file complete on disk when this returns: ``finish()``
        alone returns before W&B's service has written the offline run file (a loaded
        2-core machine, wandb 0.30.0: 7 of 135 files held only their 7-byte header right
        after it, all complete later; 0 of 170 with the wait), so the service is waited for too, unless another
        W&B run of this process still uses it."""
        import wandb
        self.run.finish()
        if wandb.run is None:
            wandb.teardown()


def make(name: str, logdir):
    """The tracker ``name`` (one of ``TRACKERS``) writing under ``logdir``."""
    require(name)
    return {"tensorboard": TensorBoard, "wandb": WandB}[name](logdir)


def read_tensorboard(logdir) -> dict[str, list[tuple[int, float]]]:
    """The scalars of the event files under ``logdir``, ``tag -> [(step, value), ...]``:
    TensorBoard's record format read directly (length, CRC, an ``Event`` proto, CRC),
    for tests and scripts that check what a run wrote."""
    from tensorboardX.proto.event_pb2 import Event
    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(logdir).rglob("events.out.tfevents.*")):
        data, at = path.read_bytes(), 0
        while at + 12 <= len(data):
            n = int.from_bytes(data[at:at + 8], "little")
            event = Event.FromString(data[at + 12:at + 12 + n])
            at += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((int(event.step), float(v.simple_value)))
    return out


def read_wandb(logdir) -> dict[str, list[tuple[int, float]]]:
    """The scalars of the offline W&B runs under ``logdir``, ``tag -> [(episodes, value), ...]``
    (as ``read_tensorboard``): the run file's log format read directly (a 7-byte header,
    then records of crc, length, type in 32 KiB blocks, each a ``Record`` proto)."""
    from wandb.proto import wandb_internal_pb2 as pb
    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(logdir).rglob("*.wandb")):
        data, at, pending = path.read_bytes(), 7, b""
        while at + 7 <= len(data):
            if 32768 - at % 32768 < 7:  # a block's tail too short for a header is padding
                at += 32768 - at % 32768
                continue
            n, kind = int.from_bytes(data[at + 4:at + 6], "little"), data[at + 6]
            chunk, at = data[at + 7:at + 7 + n], at + 7 + n
            pending = chunk if kind in (1, 2) else pending + chunk  # full/first, or middle/last
            if kind not in (1, 4):
                continue
            record = pb.Record.FromString(pending)
            if record.WhichOneof("record_type") != "history":
                continue
            row = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            for tag, value in row.items():
                step = tag.rsplit("/", 2)[0] + "/episodes" if tag.count("/") >= 2 else "episodes"
                if not tag.endswith("episodes") and not tag.startswith("_") and step in row:
                    out.setdefault(tag, []).append((int(row[step]), float(value)))
    return out
