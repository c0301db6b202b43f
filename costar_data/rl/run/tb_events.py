"""TensorBoard scalar event files, written with tensorboardX's synchronous event writer.

tensorboardX does the TFRecord framing, the CRC-32C and the ``tensorflow.Event`` protobufs; this
module only decides what goes in a run's file and when it reaches the disk. It uses
``tensorboardX.event_file_writer.EventsWriter`` rather than ``tensorboardX.SummaryWriter``
because the latter queues events for a background thread and its ``flush()`` does not drain that
queue (measured: 51 of 60 scalars were not yet in the file right after ``flush()``), so a run
killed after its checkpoint could lose epochs the checkpoint covers. Here every epoch's event is
on disk (fsynced) before ``add_scalars`` returns. ``torch.utils.tensorboard`` does drain, but it
needs the ``tensorboard`` package (~13 MB with grpcio) at run time; tensorboardX is ~90 kB.

A resumed run starts its new file with ``SessionLog{status=START}`` at ``purge_step``, which
makes TensorBoard drop the earlier files' events at steps ``>= purge_step`` (what ``purge_step``
does in ``torch.utils.tensorboard`` and tensorboardX), so a killed epoch's scalars do not appear
twice.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from tensorboardX.event_file_writer import EventsWriter
from tensorboardX.proto.event_pb2 import Event, SessionLog
from tensorboardX.proto.summary_pb2 import Summary


class ScalarWriter:
    """Appends scalars to a new ``events.out.tfevents.*`` file in ``log_dir``.

    Args:
        log_dir: directory TensorBoard is pointed at.
        purge_step: when resuming, the first step whose earlier events are superseded.
    """

    def __init__(self, log_dir: str | Path, purge_step: int | None = None) -> None:
        log_dir = Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        # tensorboardX names the file by the second and host and opens it with "wb": the
        # microseconds and pid keep two writers of one second apart, and in time order (TensorBoard
        # reads a directory's files in name order).
        suffix = f".{int(time.time() * 1e6) % 10**6:06d}.{os.getpid()}"
        self._writer = EventsWriter(str(log_dir / "events"), suffix)
        (self.path,) = log_dir.glob(f"events.out.tfevents.*{suffix}")
        if purge_step is not None:
            self._writer.write_event(Event(wall_time=time.time(), step=purge_step,
                                           session_log=SessionLog(status=SessionLog.START)))
        self._writer.flush()

    def add_scalars(self, step: int, scalars: dict[str, float]) -> None:
        """One event holding every scalar of ``scalars`` at ``step``; on disk when it returns."""
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=float(value))
                                 for tag, value in scalars.items()])
        self._writer.write_event(Event(wall_time=time.time(), step=step, summary=summary))
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
