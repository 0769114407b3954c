"""Live views of training: a tracker receives what each chunk of a run measured.

A tracker is a callable ``tracker(episodes_done, metrics, run="")`` -- the signature of
``run(..., progress=)`` with an optional name for the run -- with ``metrics`` as
``Launched.chunk_metrics`` gives them (``C``, ``V_pred``, ``train_J``, the rule's
metrics, each an array over the run's [grid,] seeds), and a ``close()``. ``python -m
prl_jax.sweep --track tensorboard`` gives one to the sweep, which reports every group's
chunks as they finish; in Python pass one as ``run(config, progress=tracker)``.

``tensorboard``: TensorBoard event files through tensorboardX (the ``trackers`` extra,
``pip install -e ".[trackers]"``), one scalar per metric and run: tag
``<run>/<metric>/seed<i>`` (``grid<g>_seed<i>`` with a grid), step = episodes done.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRACKERS = ("tensorboard",)


def require(name: str) -> None:
    """A ValueError of one line when the tracker ``name`` cannot run here (checked before
    any work)."""
    import importlib.util
    if name not in TRACKERS:
        raise ValueError(f"unknown tracker {name!r}; choose from {', '.join(TRACKERS)}")
    if importlib.util.find_spec("tensorboardX") is None:
        raise ValueError(f"tracker {name!r}: the tensorboardX package is not installed "
                         "(pip install -e \".[trackers]\")")


class TensorBoard:
    """Scalars of each chunk's metrics in TensorBoard event files under ``logdir``."""

    def __init__(self, logdir):
        require("tensorboard")
        from tensorboardX import SummaryWriter
        self.logdir = Path(logdir)
        self.writer = SummaryWriter(str(self.logdir))

    def __call__(self, episodes_done: int, metrics: dict, run: str = "") -> None:
        for name, value in metrics.items():
            if name == "episodes":
                continue
            value = np.asarray(value, float)
            for idx in np.ndindex(value.shape):
                where = "_".join(f"{axis}{i}" for axis, i in zip(("grid", "seed")[-len(idx):], idx)) or "run"
                tag = "/".join(p for p in (run, name, where) if p)
                self.writer.add_scalar(tag, float(value[idx]), int(episodes_done))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def make(name: str, logdir) -> TensorBoard:
    """The tracker ``name`` (one of ``TRACKERS``) writing under ``logdir``."""
    require(name)
    return TensorBoard(logdir)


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
