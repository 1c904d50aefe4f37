"""Soak: the gateway service over 10 h of simulated driving in simulated time, no growth.

The python-can bus costs more per frame than the gateway itself, so the soak drives the
service's real-time loop (``GatewayService``, ``SimClock``, absolute deadlines) with an
in-memory port. The traffic is 240 s of closed-loop WLTC frames recorded from the pure
lock-step (plant emulator <-> gateway), replayed 150 times; 2400 steps is a multiple of 16,
so every alive counter runs on without a jump across the seams. Every frame still goes
through the checks, the EMS and the mode machine (decoding is memoised, see
``MemoisedDecode``); every tick encodes its two frames and builds its telemetry record. Checked: 360,000 ticks, every frame accepted, no fault, bounded queues,
and no growth of RSS or live objects between hour 2 and hour 10.
"""

from __future__ import annotations

import gc
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hil_support import CODEC, PLANT

from dbc.frames import OutFrame, RxFrame
from dbc.messages import STEP_MESSAGE
from gateway.app.lockstep import RunSpec, make_cores, run_lockstep
from gateway.core import GatewayConfig, GatewayCore
from gateway.ems.config import make_ems_config
from gateway.service import GatewayService
from runtime.clock import SimClock

pytestmark = pytest.mark.slow  # ~20-40 s on a shared 2-core machine; deselect with -m "not slow"

RECORDED_STEPS = 2400  # 240 s, a multiple of the 16-value alive counter
HOURS = 10
TICKS = HOURS * 36_000


class CountingPublisher:
    """Keeps only the last record per stream: a publisher that cannot grow."""

    def __init__(self) -> None:
        self.count = 0
        self.last: dict[str, dict[str, Any]] = {}

    @property
    def stats(self) -> dict[str, Any]:
        return {"published": self.count, "dropped": 0, "errors": 0}

    def publish(self, stream: str, record: Any) -> None:
        self.count += 1
        self.last[stream] = record

    def close(self) -> None:
        pass


class MemoisedDecode:
    """The codec with ``decode`` memoised. The codec is pure and tested on its own; the
    recorded traffic holds 9,600 distinct frames, so after the first 240 s every decode is a
    dict look-up and the 10 h fit in a test budget. Encoding is not memoised."""

    def __init__(self, codec: Any) -> None:
        self._codec = codec
        self._memo: dict[tuple[int, bytes, bool], Any] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._codec, name)

    def decode(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> Any:
        key = (arbitration_id, data, is_extended_id)
        decoded = self._memo.get(key)
        if decoded is None:
            decoded = self._memo[key] = self._codec.decode(arbitration_id, data, is_extended_id)
        return decoded


class RecordedPort:
    """drain() hands over the next recorded step's frames stamped 'now'; send() only counts."""

    def __init__(self, steps: list[list[tuple[int, bytes]]], clock: SimClock) -> None:
        self.steps = steps
        self.clock = clock
        self.index = 0
        self.sent = 0
        self.up = True

    def get(self, timeout_s: float | None) -> RxFrame | None:
        return None

    def drain(self, limit: int = 4096) -> list[RxFrame]:
        t_ns = self.clock.now_ns()
        frames = [RxFrame(i, d, t_ns) for i, d in self.steps[self.index % len(self.steps)]]
        self.index += 1
        return frames

    def send(self, frame: OutFrame, t_ns: int | None = None) -> bool:
        self.sent += 1
        return True


def rss_bytes() -> int:
    fields = Path("/proc/self/statm").read_text().split()
    import os

    return int(fields[1]) * os.sysconf("SC_PAGE_SIZE")


@dataclass
class SoakRun:
    summary: dict[str, Any]
    service: GatewayService
    core: GatewayCore
    port: RecordedPort
    publisher: CountingPublisher
    codec: MemoisedDecode
    clock: SimClock
    marks: dict[int, tuple[int, int]]  # hour -> (RSS bytes, live objects) after gc.collect()


def run_soak(hours: int = HOURS) -> SoakRun:
    """The soak itself; ``benchmarks/bench_soak.py`` runs it in a fresh process for RSS."""
    gateway, emulator = make_cores(RunSpec(cycle="wltc", soc_start_frac=0.40), codec=CODEC, plant=PLANT)
    recorded: list[list[tuple[int, bytes]]] = []
    step_id = CODEC.frame_ids[STEP_MESSAGE]
    run_lockstep(gateway, emulator, RECORDED_STEPS, lambda step, frames, tick: recorded.append(
        [(f.arbitration_id, f.data) for f in frames if f.arbitration_id != step_id]))
    clock = SimClock()
    publisher = CountingPublisher()
    codec = MemoisedDecode(CODEC)
    core = GatewayCore(codec, make_ems_config(), PLANT, GatewayConfig(), publisher)  # type: ignore[arg-type]
    port = RecordedPort(recorded, clock)
    service = GatewayService(core, port, clock, sync=False)
    marks: dict[int, tuple[int, int]] = {}

    def at_hour(out: Any) -> None:
        if out.step % 36_000 == 35_999:
            gc.collect()
            marks[(out.step + 1) // 36_000] = (rss_bytes(), len(gc.get_objects()))

    service.on_tick = at_hour
    summary = service.run(max_ticks=hours * 36_000)
    return SoakRun(summary, service, core, port, publisher, codec, clock, marks)


def test_ten_hours_without_growth() -> None:
    run = run_soak()
    summary, service, core, port, publisher, codec, clock, marks = (
        run.summary, run.service, run.core, run.port, run.publisher, run.codec, run.clock, run.marks)

    assert summary["ticks"] == TICKS and clock.now_ns() == (TICKS - 1) * 100_000_000
    counts = summary["core"]
    assert counts["accepted"] == 4 * TICKS and counts["rejected"] == 0 and counts["lost_frames"] == 0
    assert counts["fault_count"] == 0 and counts["mode_ticks"]["charge_sustaining"] == TICKS
    assert port.sent == 2 * TICKS + 2 and publisher.count == TICKS + 1  # + 1 mode-change event
    assert summary["internal_errors"] == 0 and summary["lag_max_s"] == 0.0
    # bounded state: the lag ring is full, nothing else accumulates
    assert len(service.lags_s) == service.lags_s.maxlen
    assert not core._bad_pending and len(core.monitor.timeout_ns) == 6  # 4 inputs, SIM_Step, EMS_WeightCmd
    assert len(codec._memo) <= 4 * RECORDED_STEPS
    assert publisher.last["gateway/ems"]["frames_ok"] == 4 * TICKS
    # Live Python objects are counted exactly (single-threaded loop, gc.collect() first). RSS
    # is not asserted here: inside the shared pytest process it moves with what other tests'
    # native threads (zenoh, rerun) free or keep, so it is measured in a fresh process by
    # ``make bench`` (benchmarks/bench_soak.py, target < 2 MiB from hour 2 to hour 10).
    objects_growth = marks[HOURS][1] - marks[2][1]
    assert objects_growth < 500, f"{objects_growth} more live objects at hour {HOURS} than at hour 2"
