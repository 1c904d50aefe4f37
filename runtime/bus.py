"""The shell to the CAN bus: with its log files (``runtime/canlog.py``) the only module that
imports python-can.

:class:`BusPort` owns one python-can bus, its receive thread, an optional log writer and
reconnection: received frames are stamped with the injected clock (``t_ns``) and queued
(bounded; the oldest is dropped and counted when full); a failing interface is shut down
and reopened with exponential backoff; send errors and error frames are counted, and
warnings about them are rate limited. Bus arguments follow python-can
(``runtime/bus_settings.py``): anything not given comes from can.rc, ``CAN_*`` or
``CAN_CONFIG``. Own frames handed back by the bus are dropped (``runtime/echo.py``).

Kernel receive filters for our ids are installed on SocketCAN only; other interfaces
(virtual, udp_multicast, ...) would filter in software after reception, which would also
drop error frames, so there the cores ignore foreign ids themselves (one dict look-up).
Log files: every format python-can writes (``runtime/canlog.py``), 29-bit ids and CAN FD
frames included, written by a :class:`~runtime.logsink.LogSink` thread: a failing or
stalling log is closed, counted and retried there, and never reaches the send path
(docs/FAULTS.md row 24). Ids are ``(arbitration id, is_extended_id)`` pairs (a plain int is
an 11-bit id). A TX allow-list (``send_ids``) makes the port refuse every other frame: the
gateway passes its mapped output messages and nothing else is ever sent.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can

from dbc.frames import FrameKey, OutFrame, RxFrame, frame_keys
from runtime.bus_settings import (
    BusError,
    BusSettings,
    add_bus_arguments,
    check_send_ids,
    kernel_filters,
    settings_from_args,
)
from runtime.canlog import LOG_SUFFIXES, CanLog, check_log_path, log_channel, read_log, to_rx
from runtime.clock import Clock
from runtime.echo import EchoFilter, EchoKey
from runtime.ratelimit import RateLimiter

CONSECUTIVE_SEND_ERRORS_LOST = 5  # this many failed sends in a row: treat the interface as lost
# Interfaces that hand a node its own frames back whatever receive_own_messages says.
ECHOING_INTERFACES = frozenset({"udp_multicast"})
_log = logging.getLogger("hil.bus")

__all__ = ["LOG_SUFFIXES", "BusError", "BusPort", "BusSettings", "add_bus_arguments", "check_log_path",
           "check_send_ids", "kernel_filters", "log_channel", "open_bus", "read_log", "resolve_config",
           "settings_from_args", "to_rx", "virtual_channels"]


def resolve_config(settings: BusSettings) -> dict[str, Any]:
    """What python-can will open: our settings over can.rc, CAN_* and CAN_CONFIG (BusError)."""
    try:
        return dict(can.util.load_config(config=settings.kwargs()))
    except (can.CanError, ValueError, TypeError, NotImplementedError) as exc:
        raise BusError(f"cannot open CAN bus ({settings.describe()}): {' '.join(str(exc).split())}") from None


def socketcan_bitrate_note(resolved: dict[str, Any]) -> str | None:
    """The warning for a bit rate given on SocketCAN, where python-can ignores it (the kernel
    owns the link's bit rate), or None."""
    bitrate = resolved.get("bitrate")
    if resolved.get("interface") != "socketcan" or not bitrate:
        return None
    channel = resolved.get("channel") or "can0"
    return (f"socketcan: bitrate {bitrate} is not applied by this program; the kernel sets it: "
            f"sudo ip link set {channel} down && sudo ip link set {channel} type can bitrate {bitrate} "
            f"&& sudo ip link set {channel} up")


def open_bus(settings: BusSettings, receive_ids: Iterable[int | FrameKey] = (), *,
             warn: bool = False) -> can.BusABC:
    """Open the bus; one-line BusError naming the interface and channel on failure.

    ``warn``: log the once-per-start notes about the settings (a SocketCAN bit rate)."""
    kwargs = settings.kwargs()
    try:
        resolved = resolve_config(settings)
        note = socketcan_bitrate_note(resolved) if warn else None
        if note is not None:
            _log.warning("%s", note)
        filters = kernel_filters(receive_ids)
        if resolved.get("interface") == "socketcan" and filters:
            kwargs["can_filters"] = filters
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError, TypeError) as exc:
        if isinstance(exc, BusError):
            raise
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BusError(f"cannot open CAN bus ({settings.describe()}): {detail}") from None
    except Exception as exc:  # a backend whose vendor library is missing fails in odd ways (NameError)
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BusError(f"cannot open CAN bus ({settings.describe()}): the {settings.interface or 'configured'} "
                       f"backend failed ({type(exc).__name__}: {detail}); is its vendor driver installed? "
                       "python-can's interface page lists what each backend needs") from None


def virtual_channels() -> set[Any]:
    """Names of python-can virtual channels with at least one open bus (leak checks)."""
    from can.interfaces import virtual

    with virtual.channels_lock:
        return set(virtual.channels)


def to_message(frame: OutFrame, timestamp_s: float) -> can.Message:
    return can.Message(
        timestamp=timestamp_s, arbitration_id=frame.arbitration_id, data=frame.data,
        is_extended_id=frame.is_extended_id, is_error_frame=frame.is_error_frame, dlc=len(frame.data),
        is_fd=frame.is_fd, bitrate_switch=frame.bitrate_switch,
    )


CAN_EFF_FLAG = 0x80000000  # linux/can.h: marks a 29-bit id, so 11- and 29-bit echoes never match


def echo_key(msg: can.Message) -> EchoKey:
    ident = int(msg.arbitration_id) | (CAN_EFF_FLAG if msg.is_extended_id else 0)
    return (ident, bytes(msg.data), bool(msg.is_error_frame))


# Longest wait between reopen attempts when an interface opens but fails at once.
RECV_LOSS_BACKOFF_MAX_S = 1.0


class BusPort:
    """One bus with its own receive thread; ``open()`` fails fast, later failures never raise.

    Times: every received frame is stamped ``t_ns`` on the injected clock as it arrives; a
    frame sent is stamped with the ``t_ns`` the caller gives (the tick that made it) or now.
    The log (``log_path``) holds exactly those stamps plus ``clock.epoch_offset_ns`` (so its
    timestamps are the telemetry's ``bus_time``), the process's own frames marked Tx, and the
    received frames in the order they were taken (``get``/``drain``; frames evicted by a full
    queue or still queued at ``close`` are logged then): a replay of the log sees what the
    process saw, in its order. Own frames a bus hands back (``udp_multicast``, or any bus
    opened with ``receive_own_messages=True``) are dropped and counted as ``echoes``, never
    logged twice.
    """

    def __init__(
        self,
        settings: BusSettings,
        clock: Clock,
        *,
        receive_ids: Iterable[int | FrameKey] = (),
        send_ids: Iterable[int | FrameKey] | None = None,
        log_path: str | Path | None = None,
        name: str = "bus",
        queue_size: int = 4096,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
        warn_interval_s: float = 10.0,
        send_timeout_s: float = 0.1,
    ) -> None:
        self.settings = settings
        self.clock = clock
        self.receive_ids = tuple(frame_keys(receive_ids))
        # the TX allow-list: when given, nothing else is ever sent (counted as tx_refused)
        self.send_ids = None if send_ids is None else frozenset(check_send_ids(send_ids, name))
        self.log_path = check_log_path(log_path) if log_path is not None else None
        self.name = name
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.send_timeout_s = send_timeout_s
        self.resolved: dict[str, Any] = {}
        self._bus: can.BusABC | None = None
        self._log: CanLog | None = None
        self._queue: deque[tuple[RxFrame, can.Message]] = deque()
        self._queue_size = queue_size
        self._cv = threading.Condition()
        self._tx_lock = threading.Lock()
        self._echo_lock = threading.Lock()
        self._echo: EchoFilter | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._limiter = RateLimiter(round(warn_interval_s * 1e9))
        self._send_errors_in_row = 0
        self.counts: dict[str, int] = dict.fromkeys(
            ("rx", "rx_errors", "tx", "tx_errors", "tx_dropped", "tx_refused", "error_frames", "overflow",
             "lost", "reopened", "echoes", "restamped"), 0
        )
        self._last_tx_ns: int | None = None  # the latest stamp of an own frame (see _handed)
        self.max_restamp_ns = 0

    # -- life cycle ------------------------------------------------------------------------
    def open(self) -> BusPort:
        self.resolved = resolve_config(self.settings)
        if self.resolved.get("interface") in ECHOING_INTERFACES or self.resolved.get("receive_own_messages"):
            self._echo = EchoFilter()
        self._bus = open_bus(self.settings, self.receive_ids, warn=True)
        if self.log_path is not None:
            try:
                self._log = CanLog(self.log_path, self.resolved.get("channel"), self.clock.epoch_offset_ns,
                                   self.clock, name=self.name)
            except BusError:
                self._bus.shutdown()
                self._bus = None
                raise
        # daemon: a port its owner forgot to close must not keep the process alive at exit
        self._thread = threading.Thread(target=self._rx_loop, name=f"{self.name}-rx", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._tx_lock:
            if self._bus is not None:
                _shutdown_quietly(self._bus)
                self._bus = None
        with self._cv:  # what nobody took is still part of the log
            left = list(self._queue)
            self._queue.clear()
        for rx, msg in left:
            self._write(msg, self._handed(rx).t_ns, is_rx=True)
        if self._log is not None:
            self._log.close()
        if self.counts["restamped"]:  # once, at the end: how often the receive thread lagged its queue
            _log.info("%s: %d received frame(s) handed out at the last own frame's time (stamped up to "
                      "%.3f ms before it, queued after that tick's drain)", self.name,
                      self.counts["restamped"], self.max_restamp_ns * 1e-6)

    def __enter__(self) -> BusPort:
        return self.open() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def up(self) -> bool:
        return self._bus is not None

    def describe(self) -> str:
        """Interface and channel as python-can resolved them (after ``open``)."""
        return self.settings.describe(self.resolved)

    # -- receive ----------------------------------------------------------------------------
    def get(self, timeout_s: float | None) -> RxFrame | None:
        with self._cv:
            if not self._queue and timeout_s != 0:
                self._cv.wait(timeout_s)
            item = self._queue.popleft() if self._queue else None
        if item is None:
            return None
        rx = self._handed(item[0])
        self._write(item[1], rx.t_ns, is_rx=True)
        return rx

    def drain(self, limit: int = 4096) -> list[RxFrame]:
        with self._cv:
            n = min(limit, len(self._queue))
            items = [self._queue.popleft() for _ in range(n)]
        frames = [self._handed(rx) for rx, _ in items]
        for rx, (_, msg) in zip(frames, items, strict=True):
            self._write(msg, rx.t_ns, is_rx=True)
        return frames

    def _handed(self, rx: RxFrame) -> RxFrame:
        """A received frame is never handed out (and logged) with a time before our last own
        frame's: the receive thread stamped it before that tick read its clock, but queued it
        only after the tick's drain (it lost the CPU in between: up to 75 ms in the TCG VM),
        so that tick did not see it. It gets the tick's time, the earliest the node could
        act on it; the core, the log and a replay then agree, and the log never goes back."""
        last = self._last_tx_ns
        if last is None or rx.t_ns >= last:
            return rx
        self.counts["restamped"] += 1
        self.max_restamp_ns = max(self.max_restamp_ns, last - rx.t_ns)
        return dataclasses.replace(rx, t_ns=last)

    def _rx_loop(self) -> None:
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            bus = self._bus
            if bus is None:
                if self._stop.wait(backoff):
                    break
                try:
                    new_bus = open_bus(self.settings, self.receive_ids)
                except BusError as exc:
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    self._warn("reopen", f"{self.name}: reopen failed, next try in {backoff:.1f} s: {exc}")
                    continue
                with self._tx_lock:
                    self._bus = new_bus
                self.counts["reopened"] += 1
                self._send_errors_in_row = 0
                # the backoff is reset only once a frame arrives: an interface that opens but
                # fails at once (link still down) keeps backing off instead of churning
                suppressed = self._limiter.allow("reopened", self.clock.now_ns())
                if suppressed is not None:
                    _log.info("%s: CAN interface reopened (%s)%s", self.name, self.describe(),
                              f" ({suppressed} more suppressed)" if suppressed else "")
                continue
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError) as exc:
                if not self._stop.is_set():
                    self._lose(bus, f"receive failed: {exc}")
                    # grow towards 1 s while the link stays down (reset by the next frame): no
                    # churn at 10 Hz, yet traffic resumes within about a second of link-up
                    backoff = min(backoff * 2.0, RECV_LOSS_BACKOFF_MAX_S, self.backoff_max_s)
                continue
            except Exception as exc:  # a driver bug must not kill the only receive thread
                self.counts["rx_errors"] += 1
                self._warn("rx_error", f"{self.name}: unexpected receive error {type(exc).__name__}: {exc}")
                if not self._stop.is_set():
                    self._lose(bus, f"unexpected receive error {type(exc).__name__}")
                continue
            if msg is None:
                continue
            backoff = self.backoff_initial_s
            try:
                self._accept(msg)
            except Exception as exc:  # e.g. a log writer failing: count, log, keep receiving
                self.counts["rx_errors"] += 1
                self._warn("rx_error", f"{self.name}: frame handling failed {type(exc).__name__}: {exc}")

    def _accept(self, msg: can.Message) -> None:
        t_ns = self.clock.now_ns()
        # (not msg.is_rx: python-can's socketcan sets it False for every frame made on this
        # host, e.g. by an emulator process beside us on vcan0 -- those are real traffic)
        if self._is_echo(msg, t_ns):  # our own frame, logged when it was sent
            self.counts["echoes"] += 1
            return
        rx = to_rx(msg, t_ns)
        self.counts["rx"] += 1
        if rx.is_error_frame:
            self.counts["error_frames"] += 1
            self._warn("error_frame", f"{self.name}: error frame class {rx.arbitration_id:#x}")
        evicted = None
        with self._cv:
            if len(self._queue) >= self._queue_size:
                self.counts["overflow"] += 1
                evicted = self._queue.popleft()
            self._queue.append((rx, msg))
            self._cv.notify()
        if evicted is not None:  # nobody will take it: log it now, nothing recorded is lost
            self._write(evicted[1], evicted[0].t_ns, is_rx=True)

    def _is_echo(self, msg: can.Message, t_ns: int) -> bool:
        if self._echo is None:
            return False
        with self._echo_lock:
            return self._echo.is_echo(echo_key(msg), t_ns)

    def _expect_echo(self, msg: can.Message, sending: bool) -> None:
        """Note a frame about to be sent (``sending``), or forget it after its send failed."""
        if self._echo is None:
            return
        with self._echo_lock:
            if sending:
                self._echo.sent(echo_key(msg), self.clock.now_ns())
            else:
                self._echo.cancel(echo_key(msg))

    def _lose(self, bus: can.BusABC, why: str) -> None:
        with self._tx_lock:
            if self._bus is not bus:
                return
            self._bus = None
        _shutdown_quietly(bus)
        self.counts["lost"] += 1
        self._warn("lost", f"{self.name}: CAN interface lost ({why}); reopening with backoff")

    # -- send -------------------------------------------------------------------------------
    def send(self, frame: OutFrame, t_ns: int | None = None) -> bool:
        """Send one frame, logged at ``t_ns`` (default now); False (counted, rate-limited
        warning) if it could not be sent or is not on the allow-list (``send_ids``)."""
        if self.send_ids is not None and (frame.is_error_frame or frame.key not in self.send_ids):
            self.counts["tx_refused"] += 1
            kind = "error frame" if frame.is_error_frame else f"id {frame.arbitration_id:#x}"
            self._warn("refused", f"{self.name}: refused to send {kind}: not a mapped output message")
            return False
        stamp_ns = self.clock.now_ns() if t_ns is None else int(t_ns)
        msg = to_message(frame, time.time())
        with self._tx_lock:
            bus = self._bus
            if bus is None:
                self.counts["tx_dropped"] += 1
                return False
            self._write(msg, stamp_ns, is_rx=False)  # before sending, so the log keeps cause before effect
            self._last_tx_ns = stamp_ns if self._last_tx_ns is None else max(self._last_tx_ns, stamp_ns)
            self._expect_echo(msg, True)  # before the send: the echo may beat bus.send's return
            try:
                bus.send(msg, timeout=self.send_timeout_s)
            except (can.CanError, OSError, ValueError) as exc:
                self._expect_echo(msg, False)
                self.counts["tx_errors"] += 1
                self._send_errors_in_row += 1
                self._warn("send", f"{self.name}: send of {frame.arbitration_id:#x} failed: {exc}")
                lost = self._send_errors_in_row >= CONSECUTIVE_SEND_ERRORS_LOST
            else:
                self.counts["tx"] += 1
                self._send_errors_in_row = 0
                return True
        if lost:
            self._lose(bus, f"{CONSECUTIVE_SEND_ERRORS_LOST} sends failed in a row")
        return False

    def send_all(self, frames: Iterable[OutFrame], t_ns: int | None = None) -> int:
        return sum(1 for f in frames if self.send(f, t_ns))

    # -- helpers ----------------------------------------------------------------------------
    def _write(self, msg: can.Message, t_ns: int, *, is_rx: bool) -> None:
        if self._log is not None:
            self._log.write(msg, t_ns, is_rx=is_rx)

    @property
    def log_failures(self) -> int:
        """Failures of the CAN log so far (0 without ``--log``); the log itself is retried."""
        return self._log.sink.errors if self._log is not None else 0

    @property
    def log_error(self) -> str:
        return self._log.sink.last_error if self._log is not None else ""

    def _warn(self, key: str, text: str) -> None:
        suppressed = self._limiter.allow(key, self.clock.now_ns())
        if suppressed is not None:
            _log.warning("%s%s", text, f" ({suppressed} more suppressed)" if suppressed else "")

    def stats(self) -> dict[str, Any]:
        log = self._log.sink.stats() if self._log is not None else {}
        return {**self.counts, "up": self.up, "queued": len(self._queue), **log}


def _shutdown_quietly(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception as exc:  # a dying driver may fail here too; nothing left to do
        _log.debug("shutdown failed: %s", exc)
