"""CAN log files of a bus port: python-can's writers and readers (``.blf``, ``.asc``, ``.log``,
``.trc``, ``.csv``, ``.mf4``).

The other python-can user beside ``runtime/bus.py``, for its log files only. A
:class:`CanLog` writes what a :class:`~runtime.bus.BusPort` hands it, each entry stamped with
the port's clock plus its epoch offset (the telemetry's ``bus_time``, ns since the Unix
epoch), its direction (Tx for the process's own frames) and a channel the format can name;
:func:`read_log` reads any of them back as :class:`~dbc.frames.RxFrame` with ``t_ns`` = the
log time in ns and ``is_rx`` False for the logging node's own frames.
"""

from __future__ import annotations

import copy
import logging
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from dbc.frames import RxFrame
from runtime.bus_settings import BusError
from runtime.clock import Clock
from runtime.logsink import LogSink

# Every format python-can reads and writes: Vector BLF and ASC, candump .log, PEAK .trc,
# python-can's .csv and ASAM MDF4 .mf4 (through asammdf, python-can's "mf4" extra).
LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".csv", ".mf4")
FORMATS_WITHOUT_ERROR_FRAMES = frozenset({".trc"})  # python-can 4.6's TRC writer drops them
BLF_HEADER_BYTES = 144  # python-can's BLF file header; a closed file records its full size there
_log = logging.getLogger("hil.bus")


def log_channel(suffix: str, channel: Any) -> int | str:
    """The channel a log file names for our frames.

    candump ``.log`` keeps the interface name (``can0``, ``vcan1``, a virtual channel's
    name). Vector ``.asc``/``.blf`` number channels from 1 in an unsigned 16-bit field:
    python-can derives the number from the trailing digits of the name, so a name such as
    ``hil-0a1b9f377412`` would overflow it and fail every write; such names are logged as
    channel 1 (python-can's 0 + 1), a name like ``can2`` as channel 3.
    """
    if suffix == ".log":
        return str(channel) if channel not in (None, "") else "can0"
    number = can.util.channel2int(channel) if channel is not None else None
    return number if number is not None and 0 <= number < 0xFF else 0


def check_log_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in LOG_SUFFIXES:
        raise BusError(f"{p}: log format {p.suffix or '(none)'} not supported; use {', '.join(LOG_SUFFIXES)}")
    return p


def to_rx(msg: can.Message, t_ns: int, is_rx: bool = True) -> RxFrame:
    return RxFrame(
        msg.arbitration_id, bytes(msg.data), t_ns, bool(msg.is_extended_id),
        bool(msg.is_error_frame), bool(msg.is_remote_frame), bool(msg.is_fd), float(msg.timestamp or 0.0),
        is_rx=is_rx,
    )


def read_log(path: str | Path) -> Iterator[RxFrame]:
    """Frames of a recorded log in file order; ``t_ns`` is the log timestamp in ns, ``is_rx``
    False for the logging node's own (Tx) frames.

    No silent success: a file that holds no frame, and a BLF cut short (the header records
    the size the writer closed it at), raise BusError naming the file.
    """
    p = check_log_path(path)
    if not p.is_file():
        raise BusError(f"{p}: no such log file")
    try:
        reader = can.LogReader(str(p))
    except Exception as exc:
        raise BusError(f"{p}: cannot read log: {' '.join(str(exc).split())}") from None
    _check_complete(p, reader)
    count = 0
    try:
        with reader:
            for msg in reader:
                count += 1
                yield to_rx(msg, round(float(msg.timestamp or 0.0) * 1e9), msg.is_rx is not False)
    except (ValueError, OSError, IndexError, KeyError, OverflowError, struct.error, can.CanError) as exc:
        raise BusError(f"{p}: frame {count + 1}: cannot parse ({' '.join(str(exc).split())})") from None
    if count == 0:
        raise BusError(f"{p}: no CAN frames in it (empty, or not a {p.suffix} log)")


def _check_complete(p: Path, reader: Any) -> None:
    declared = getattr(reader, "file_size", None)  # BLF only
    if not isinstance(declared, int):
        return
    actual = p.stat().st_size
    if declared > actual:
        raise BusError(f"{p}: truncated: its header says {declared} bytes, the file has {actual} "
                       "(copied or downloaded only in part?)")
    if declared <= BLF_HEADER_BYTES < actual:
        _log.warning("%s: the log was never closed (its writer was killed); reading the frames it holds", p)


class CanLog:
    """One log file, written off the caller's thread by a :class:`~runtime.logsink.LogSink`
    (failure policy there: a failing file is closed, counted and retried as a new part).
    ``write`` from any thread never blocks or raises; ``close`` once (idempotent)."""

    def __init__(self, path: Path, channel: Any, epoch_offset_ns: int, clock: Clock, name: str = "bus") -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.sink = LogSink(path, _open_writer, clock, name=name).start()
        except (OSError, ValueError) as exc:
            raise BusError(f"{path}: cannot write log: {exc}") from None
        self.channel = log_channel(path.suffix.lower(), channel)
        if path.suffix.lower() in FORMATS_WITHOUT_ERROR_FRAMES:
            _log.warning("%s: %s logs cannot hold error frames (python-can's writer drops them); "
                         "use .blf, .asc, .log or .mf4 to keep them", path, path.suffix)
        self.epoch_offset_ns = int(epoch_offset_ns)

    def write(self, msg: can.Message, t_ns: int, *, is_rx: bool) -> None:
        # a copy: socketcan sends to ``msg.channel`` when set, so the message sent is not touched.
        # The time is the port's clock's, the same the core and the telemetry use.
        entry = copy.copy(msg)
        entry.timestamp = (t_ns + self.epoch_offset_ns) * 1e-9
        entry.channel = self.channel
        entry.is_rx = is_rx
        self.sink.put(entry)

    def close(self) -> None:
        self.sink.close()  # writes out what is queued, then the file's footer


def _open_writer(path: Path) -> Any:
    """python-can's writer for the suffix of ``path`` (the LogSink's ``open_writer``)."""
    return can.Logger(str(path))
