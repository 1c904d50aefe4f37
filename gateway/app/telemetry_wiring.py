"""Where telemetry goes for the ``hil`` processes: the CLI-facing glue around runtime.telemetry.

- ``hil gateway`` / ``hil emulator``: a ZenohPublisher (peer, multicast off, loopback by
  default; ``--zenoh-config``, ``--connect``, ``--listen``, ``ZENOH_CONFIG`` reach a router),
  with a liveliness token and a read-only status queryable; ``--telemetry off`` disables it.
  Zenoh being absent or unreachable never stops the control loop (the publisher only counts).
- ``hil demo``: one process records its own run: a Recorder subscribes on an ephemeral
  loopback port and the gateway and emulator publish to it over zenoh (``congestion=block``
  on the publishers' own threads, since the demo runs faster than real time and must lose
  nothing). At the end every published record is waited for and the .rrd is closed.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from runtime.telemetry.settings import TelemetrySettings


class StatusBox:
    """Status callback whose source is attached once the core exists."""

    def __init__(self, process: str) -> None:
        self.process = process
        self.source: Callable[[], Mapping[str, Any]] | None = None
        self.started_ns = time.time_ns()

    def __call__(self) -> Mapping[str, Any]:
        base: dict[str, Any] = {"healthy": True, "started_ns": self.started_ns}
        if self.source is None:
            return base
        for _ in range(3):  # read from the zenoh thread while the loop mutates: retry a race
            try:
                base.update(self.source())
                return base
            except RuntimeError:  # "dictionary changed size during iteration"
                continue
            except Exception as exc:  # a status query must never break anything
                base.update(healthy=False, error=f"{type(exc).__name__}: {exc}")
                return base
        base.update(healthy=False, error="status unreadable (concurrent updates)")
        return base


def add_telemetry_arguments(parser: argparse.ArgumentParser) -> None:
    from runtime.telemetry.settings import add_zenoh_arguments

    # None: not given, telemetry.publish decides (gateway/app/config.py)
    parser.add_argument("--telemetry", choices=("zenoh", "off"), default=None,
                        help="publish telemetry over zenoh (default) or not at all; the same as "
                        "--set telemetry.publish=...")
    add_zenoh_arguments(parser)


def make_publisher(telemetry: TelemetrySettings, role: str, status: StatusBox | None = None,
                   commands: Any = None) -> Any:
    """The publisher for ``role`` by the resolved ``[telemetry]`` section (its flags included);
    NullPublisher with ``telemetry.publish = "off"`` (``--telemetry off``). ``commands``: a
    ``runtime.telemetry.commands.CommandInbox`` for the rig's commands."""
    from runtime.telemetry.publisher import NullPublisher, ZenohPublisher

    if telemetry.publish == "off":
        return NullPublisher()
    return ZenohPublisher(telemetry.rig_name(), telemetry.zenoh(), process=role, status=status, commands=commands)


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class DemoRecording:
    """The demo's in-process recorder and the two publishers feeding it."""

    rrd_path: Path
    endpoint: str  # where the recorder listens (loopback); the publishers connect to it
    recorder: Any
    thread: threading.Thread
    stop: threading.Event
    gateway: Any
    emulator: Any

    def finish(self, timeout_s: float = 120.0) -> dict[str, Any]:
        """Flush both publishers, wait until the recorder holds every record, close the file."""
        published = 0
        flushed = True
        for pub in (self.gateway, self.emulator):
            flushed = pub.flush(timeout_s) and flushed
            published += int(pub.stats["published"])
        deadline = time.monotonic() + timeout_s
        while self.recorder.stats.records < published and time.monotonic() < deadline:
            time.sleep(0.02)
        for pub in (self.gateway, self.emulator):
            pub.close()
        self.stop.set()
        self.thread.join(timeout_s)
        stats = self.recorder.stats
        dropped = sum(int(p.stats["dropped"]) for p in (self.gateway, self.emulator))
        return {
            "rrd_path": str(self.rrd_path),
            "endpoint": self.endpoint,
            "published": published,
            "recorded": int(stats.records),
            "dropped": dropped,
            "decode_errors": int(stats.decode_errors),
            "complete": flushed and int(stats.records) == published and dropped == 0,
        }


def start_demo_recording(out_dir: Path, rig: str, connect: tuple[str, ...] = ()) -> DemoRecording:
    """The demo's recorder on a free loopback port and its two publishers, connected to it and
    to every endpoint in ``connect`` (a router or another recorder that wants the run too)."""
    from dashboards.recorder import Recorder
    from runtime.telemetry.publisher import ZenohPublisher
    from runtime.telemetry.settings import ZenohSettings

    port = free_loopback_port()
    rrd = out_dir / "demo.rrd"
    recorder = Recorder(rig, rrd, ZenohSettings.loopback(listen_port=port), flush_interval_s=2.0)
    stop = threading.Event()
    thread = threading.Thread(target=recorder.run, args=(stop,), name="demo-recorder", daemon=True)
    thread.start()
    if not recorder.ready.wait(30.0):
        stop.set()
        raise OSError("demo recorder: zenoh subscriber did not come up on loopback within 30 s")
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = ZenohSettings(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(endpoint, *connect))
    pubs = [ZenohPublisher(rig, settings, process=role, queue_size=200_000, congestion="block")
            for role in ("gateway", "emulator")]
    # wait until both publishers are connected (their liveliness tokens reach the recorder)
    deadline = time.monotonic() + 30.0
    want = {f"{rig}/gateway", f"{rig}/emulator"}
    while not want <= set(recorder.stats.alive) and time.monotonic() < deadline:
        time.sleep(0.02)
    return DemoRecording(rrd, endpoint, recorder, thread, stop, pubs[0], pubs[1])
