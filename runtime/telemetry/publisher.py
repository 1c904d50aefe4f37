"""Telemetry publishers: the control loop hands records over and never waits or fails.

``publish(stream, record)`` only snapshots the record and appends it to a bounded queue
(a few microseconds); a worker thread encodes it (``codec``) and sends it. When the queue is
full the record is dropped and counted. Nothing here raises into the caller after
construction, and nothing received over zenoh reaches the caller but the rig's commands,
checked sample by sample in ``runtime.telemetry.commands`` and taken between ticks: the
status queryable is read-only.

Implementations: ``NullPublisher`` (counts and forgets), ``ListPublisher`` (keeps records in
memory, for tests and the in-process demo), ``ZenohPublisher`` (zenoh, see its docstring).
``stats`` is a dict with at least ``published``, ``dropped``, ``errors``; each counter has a
single writing thread, so no lock is taken on the loop's path.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

from runtime.telemetry import codec
from runtime.telemetry.commands import RING_SAMPLES, CommandInbox, Payload, command_key
from runtime.telemetry.registry import key_for, liveliness_key, status_key
from runtime.telemetry.settings import ZenohSettings, describe, open_session, zenoh_config

Value = float | int | str | list[float]
StatusFn = Callable[[], Mapping[str, Any]]
_IMMUTABLE = (float, int, str, bool, type(None))


@runtime_checkable
class Publisher(Protocol):
    """What the gateway loop and the emulator call."""

    @property
    def stats(self) -> dict[str, Any]: ...

    def publish(self, stream: str, record: Mapping[str, Any]) -> None: ...

    def close(self) -> None: ...


def snapshot(record: Mapping[str, Any]) -> dict[str, Any]:
    """A copy the caller may mutate afterwards (lists and numpy arrays are copied too)."""
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, _IMMUTABLE):
            out[key] = value
        elif isinstance(value, list | tuple):
            out[key] = list(value)
        else:
            tolist = getattr(value, "tolist", None)
            out[key] = tolist() if callable(tolist) else value
    return out


class NullPublisher:
    """Publishes nowhere; counts calls. The default when telemetry is off."""

    def __init__(self) -> None:
        self._published = 0

    @property
    def stats(self) -> dict[str, Any]:
        return {"published": self._published, "dropped": 0, "errors": 0, "state": "null"}

    def publish(self, stream: str, record: Mapping[str, Any]) -> None:
        self._published += 1

    def close(self) -> None:
        pass


class ListPublisher:
    """Keeps every record in memory as ``(stream, record)``; for tests and replay."""

    def __init__(self) -> None:
        self.records: list[tuple[str, dict[str, Any]]] = []
        self.closed = False

    @property
    def stats(self) -> dict[str, Any]:
        return {"published": len(self.records), "dropped": 0, "errors": 0,
                "state": "closed" if self.closed else "up"}

    def publish(self, stream: str, record: Mapping[str, Any]) -> None:
        self.records.append((stream, snapshot(record)))

    def by_stream(self, stream: str) -> list[dict[str, Any]]:
        return [r for s, r in self.records if s == stream]

    def close(self) -> None:
        self.closed = True


_STOP = object()


class QueuedPublisher:
    """Bounded queue + worker thread around an abstract ``_send(stream, payload)``.

    Subclasses override ``_open`` (on the worker, may raise: the publisher then stays
    ``down``, drops and counts, and retries every ``retry_s``), ``_send(stream, payload)`` or
    ``_deliver(stream, record)``, ``_on_idle`` (every ``idle_s`` without records) and
    ``_shutdown``. All of them run on the worker thread.
    """

    def __init__(self, queue_size: int = 4096, retry_s: float = 5.0, name: str = "telemetry",
                 idle_s: float | None = None) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size {queue_size} must be >= 1")
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._queue_size = queue_size
        self._retry_s = retry_s
        self._idle_s = idle_s
        # single-writer counters: the caller writes these two ...
        self._accepted = 0
        self._dropped_full = 0
        # ... and the worker writes these
        self._processed = 0
        self._published = 0
        self._dropped_down = 0
        self._errors = 0
        self._state = "starting"
        self._last_error = ""
        self._closed = False
        self._abandon = False  # set by close() past its timeout: drop the rest, release the session
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    # -- caller side -------------------------------------------------------------------
    def publish(self, stream: str, record: Mapping[str, Any]) -> None:
        """Enqueue a snapshot of ``record`` for ``stream``; drop (counted) if full or closed."""
        if self._closed or self._queue.qsize() >= self._queue_size:
            self._dropped_full += 1
            return
        try:
            item = (stream, snapshot(record))
        except Exception:  # a record whose items() fails: count, never raise
            self._dropped_full += 1
            return
        self._accepted += 1
        self._queue.put(item)

    @property
    def stats(self) -> dict[str, Any]:
        return {
            "published": self._published,
            "dropped": self._dropped_full + self._dropped_down,
            "errors": self._errors,
            "queued": max(0, self._accepted - self._processed),
            "state": self._state,
            "last_error": self._last_error,
        }

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything accepted so far was handled; False on timeout. Not for the loop."""
        target = self._accepted
        deadline = time.monotonic() + timeout_s
        while self._processed < target:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(0.002)
        return True

    def close(self, timeout_s: float = 2.0, release_s: float = 10.0) -> None:
        """Send what is queued (for at most ``timeout_s``), then release everything. Idempotent.

        Past ``timeout_s`` the rest of the queue is dropped (counted) and the worker still gets
        up to ``release_s`` to finish the record in hand and run ``_shutdown``: a zenoh session
        left open when the interpreter exits lets a native thread call back into a finalising
        Python, which aborts the process ("FATAL: exception not rethrown", rc -6) after its
        summary was printed.
        """
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self._abandon = True
            self._thread.join(release_s)

    def __enter__(self) -> QueuedPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- worker side -------------------------------------------------------------------
    def _open(self) -> None:
        pass

    def _send(self, stream: str, payload: bytes) -> None:
        raise NotImplementedError

    def _deliver(self, stream: str, record: dict[str, Any]) -> None:
        self._send(stream, codec.encode(record))

    def _on_idle(self) -> None:
        pass

    def _shutdown(self) -> None:
        pass

    def _try_open(self) -> bool:
        try:
            self._open()
        except Exception as exc:
            self._state = "down"
            self._last_error = f"{type(exc).__name__}: {exc}"
            return False
        self._state = "up"
        return True

    def _run(self) -> None:
        up = self._try_open()
        next_retry = time.monotonic() + self._retry_s
        while True:
            timeout = self._idle_s if up else self._retry_s
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
                if up:
                    self._guarded(self._on_idle)
            if item is _STOP:
                break
            if not up and time.monotonic() >= next_retry:
                up = self._try_open()
                next_retry = time.monotonic() + self._retry_s
            if item is None:
                continue
            stream, record = item
            if not up or self._abandon:
                self._dropped_down += 1
            else:
                try:
                    self._deliver(stream, record)
                    self._published += 1
                except Exception as exc:
                    self._errors += 1
                    self._last_error = f"{type(exc).__name__}: {exc}"
            self._processed += 1
        self._guarded(self._shutdown)
        self._state = "closed"

    def _guarded(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:
            self._errors += 1
            self._last_error = f"{type(exc).__name__}: {exc}"


class ZenohPublisher(QueuedPublisher):
    """Publishes ``hil/<rig>/<stream>`` over zenoh from its own thread.

    - one zenoh publisher per stream, ``congestion_control=DROP`` (a slow subscriber never
      back-pressures us; zenoh's own drops are invisible here, our queue's are counted).
      ``congestion="block"`` makes zenoh wait instead, on this worker thread only: then
      every loss is a counted queue drop; use it for faster-than-real-time runs that must
      record everything (and size ``queue_size`` or ``flush()`` now and then);
    - a liveliness token ``hil/<rig>/alive/<process>`` for as long as the session lives;
    - a read-only queryable ``hil/<rig>/<process>/status`` answering JSON:
      ``{"rig", "process", "stats", "zenoh": {resolved keys}, **status()}``;
    - with ``commands``, a subscriber on ``hil/<rig>/cmd/ems_weights`` into a ring channel
      (no callback of ours on zenoh's threads), polled by that inbox when the caller takes
      the checked commands between ticks.

    A bad config file or endpoint raises TelemetryConfigError here, at start-up; zenoh
    missing or the session failing to open only makes ``stats["state"] == "down"``.
    """

    def __init__(self, rig: str, zenoh_settings: ZenohSettings | None = None, process: str = "gateway",
                 status: StatusFn | None = None, queue_size: int = 4096, retry_s: float = 5.0,
                 environ: Mapping[str, str] | None = None, congestion: str = "drop",
                 commands: CommandInbox | None = None) -> None:
        if congestion not in ("drop", "block"):
            raise ValueError(f"congestion {congestion!r}: expected 'drop' or 'block'")
        self.congestion = congestion
        self.rig = rig
        self.process = process
        self._status_fn = status
        self._commands = commands
        self._command_key = command_key(rig)
        self._command_sub: Any = None
        key_for(rig, "x")  # validates rig; raises ValueError at start-up
        self._token_key = liveliness_key(rig, process)
        self._status_key = status_key(rig, process)
        try:
            self._config: Any = zenoh_config(zenoh_settings or ZenohSettings(), environ, rig=rig)
            self._config_error = ""
        except ImportError as exc:
            self._config, self._config_error = None, f"zenoh unavailable: {exc}"
        self._session: Any = None
        self._pubs: dict[str, Any] = {}
        self._token: Any = None
        self._queryable: Any = None
        super().__init__(queue_size=queue_size, retry_s=retry_s, name=f"telemetry-{rig}-{process}")

    def _open(self) -> None:
        if self._config is None:
            raise RuntimeError(self._config_error)
        import zenoh

        self._zenoh = zenoh
        self._session = open_session(self._config)  # its error text (stats["last_error"]) without Rust paths
        self._token = self._session.liveliness().declare_token(self._token_key)
        self._queryable = self._session.declare_queryable(self._status_key, self._answer_status)
        if self._commands is not None:
            self._command_sub = self._session.declare_subscriber(
                self._command_key, zenoh.handlers.RingChannel(RING_SAMPLES))
            self._commands.attach(self._poll_command)

    def _poll_command(self) -> Payload | None:
        """The next command sample's payload, without blocking (the caller's thread)."""
        sub = self._command_sub
        sample = sub.try_recv() if sub is not None else None
        return sample.payload if sample is not None else None

    def _answer_status(self, query: Any) -> None:
        try:
            body: dict[str, Any] = {"rig": self.rig, "process": self.process, "stats": self.stats,
                                    "zenoh": describe(self._config)}
            if self._status_fn is not None:
                body.update(self._status_fn())
            query.reply(self._status_key, json.dumps(body, default=str),
                        encoding=codec.ENCODING_MIME)
        except Exception as exc:
            try:
                query.reply_err(f"status failed: {type(exc).__name__}: {exc}")
            except Exception:
                pass

    def _send(self, stream: str, payload: bytes) -> None:
        pub = self._pubs.get(stream)
        if pub is None:
            zenoh = self._zenoh
            pub = self._session.declare_publisher(
                key_for(self.rig, stream),
                encoding=zenoh.Encoding(codec.ENCODING_MIME).with_schema(codec.ENCODING_SCHEMA),
                congestion_control=zenoh.CongestionControl.DROP if self.congestion == "drop"
                else zenoh.CongestionControl.BLOCK,
            )
            self._pubs[stream] = pub
        pub.put(payload)

    def _shutdown(self) -> None:
        if self._session is None:
            return
        if self._commands is not None:
            self._commands.attach(None)
        for obj in (*self._pubs.values(), self._queryable, self._command_sub, self._token):
            try:
                if obj is not None:
                    obj.undeclare()
            except Exception:
                pass
        self._pubs.clear()
        self._session.close()
        self._session = None
