"""A Publisher that writes straight to an .rrd file, without zenoh (one-process demo, replay).

Same contract as ``ZenohPublisher``: ``publish`` only queues (never blocks, never raises); the
worker thread hands records to a ``RigRecording`` and writes to the file every
``flush_interval_s`` (wall seconds); ``close()`` writes the footer and compacts the file
(``rerun rrd optimize``). The file is the same as
the one ``hil record`` would write for this rig. A disk that fills up closes the file early,
as in ``hil record`` (dashboards/disk.py); that is logged once as a warning (``hil.recorder``)
and ``stopped`` says why.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dashboards.rrd_writer import RigRecording
from runtime.telemetry.publisher import QueuedPublisher
from runtime.telemetry.registry import check_rig

_log = logging.getLogger("hil.recorder")


class RrdPublisher(QueuedPublisher):
    """``publish(stream, record)`` -> ``path`` (one recording for ``rig``)."""

    def __init__(self, rig: str, path: str | Path, queue_size: int = 100_000,
                 flush_interval_s: float = 10.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.rig = check_rig(rig)
        self.path = Path(path)
        self._flush_interval_s = flush_interval_s
        self._clock = clock
        self._writer: RigRecording | None = None
        self._last_flush = clock()
        self.stopped: str | None = None  # why the file stopped early (disk full), once it has
        super().__init__(queue_size=queue_size, retry_s=3600.0, name=f"rrd-{rig}",
                         idle_s=flush_interval_s)

    def _open(self) -> None:
        self._writer = RigRecording(self.rig, lambda part: self.path, self._clock, compact=True)

    def _deliver(self, stream: str, record: dict[str, Any]) -> None:
        assert self._writer is not None
        self._writer.add(stream, record)
        if self._clock() - self._last_flush >= self._flush_interval_s:
            self._on_idle()

    def _on_idle(self) -> None:
        if self._writer is not None and self._writer.pending_rows:
            self._writer.flush()
            self._note_stopped()
        self._last_flush = self._clock()

    def _note_stopped(self) -> None:
        if self._writer is not None and self._writer.stopped is not None and self.stopped is None:
            self.stopped = self._writer.stopped
            _log.warning("%s", self.stopped)

    def _shutdown(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._note_stopped()

    def close(self, timeout_s: float = 30.0, release_s: float = 30.0) -> None:
        """Write what is queued (up to ``timeout_s``; the rest is counted dropped) and the footer."""
        super().close(timeout_s, release_s)
