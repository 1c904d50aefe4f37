"""A bus port hands out and logs a received frame no earlier than its last own frame when the
receive thread stamped the frame and lost the CPU before it reached the port's queue (what
the vcan lane's real-time phase saw under qemu TCG: backward timestamps in the gateway's log,
up to 75 ms). The core, the log and so a replay see the same time.

The interleaving is forced, not waited for: the receive thread's clock read blocks (after
taking its value) until the tick thread has drained, read its own time and sent its frame --
the stamp is older than the tick, the frame is judged by the next one. Deterministic."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import can
import pytest

from dbc.frames import OutFrame
from runtime.bus import BusPort, BusSettings, read_log
from runtime.clock import SimClock

MS = 1_000_000


class StallingRxClock(SimClock):
    """SimClock whose second read on the port's receive thread (the stamp of the second frame)
    returns the time it was asked at, but only once ``release`` is set: the thread was
    descheduled right after taking the stamp."""

    def __init__(self) -> None:
        super().__init__(epoch_offset_ns=1_800_000_000 * 1_000_000_000)  # log times are epoch times
        self.asked = threading.Event()
        self.release = threading.Event()
        self.rx_reads = 0

    def now_ns(self) -> int:
        t = super().now_ns()
        if threading.current_thread().name.endswith("-rx"):
            self.rx_reads += 1
            if self.rx_reads == 2:
                self.asked.set()
                assert self.release.wait(10.0), "the test never released the receive thread"
        return t


class TwoFrameBus(can.BusABC):
    """A stand-in driver (no vcan in this kernel) that delivers two frames, then nothing."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(channel="vcan0")
        self.left = [0x110, 0x111]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.left:
            return can.Message(arbitration_id=self.left.pop(0), data=bytes(8), is_extended_id=False), False
        threading.Event().wait(timeout or 0.0)
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_a_frame_stamped_before_a_tick_but_queued_after_it_does_not_go_back_in_the_log(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suffix: str) -> None:
    monkeypatch.setattr(can, "Bus", TwoFrameBus)
    clock = StallingRxClock()
    clock.set_ns(1_000 * MS)
    log = tmp_path / f"gw{suffix}"
    port = BusPort(BusSettings("socketcan", "vcan0"), clock, log_path=log, name="gw")
    with port:
        assert clock.asked.wait(10.0)  # the receive thread took the second frame's stamp: 1000 ms
        assert [f.arbitration_id for f in port.drain()] == [0x110]  # this tick's drain: not the second
        clock.advance_ns(40 * MS)
        tick_ns = clock.now_ns()  # the tick's time, read after its drain (gateway/service.py)
        assert port.send(OutFrame(0x200, bytes(8)), tick_ns)
        clock.release.set()
        deadline = threading.Event()
        while port.counts["rx"] < 2 and not deadline.wait(0.01):
            pass
        frames = port.drain()  # the next tick judges it
        # at the tick's time: that tick acted without it; the core and the log agree on it
        assert [(f.arbitration_id, f.t_ns) for f in frames] == [(0x111, tick_ns)]
        assert port.counts["restamped"] == 1 and port.max_restamp_ns == 40 * MS
    logged = list(read_log(log))
    assert [(f.arbitration_id, f.is_rx) for f in logged] == [(0x110, True), (0x200, False), (0x111, True)]
    times = [f.t_ns - clock.epoch_offset_ns for f in logged]
    assert times[1] == pytest.approx(tick_ns, abs=2_000)  # the Tx stamp is the tick's bus time, untouched
    assert times[2] >= times[1] - 2_000, f"log goes back {1e-6 * (times[1] - times[2]):.1f} ms"
    assert times[2] == pytest.approx(frames[0].t_ns, abs=2_000)  # what the core saw is what a replay sees
