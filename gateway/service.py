"""The gateway service loop: a port (bus shell) and the pure core, in real time or lock-step.

Real time: a :class:`~runtime.clock.Ratekeeper` wakes the loop on absolute 100 ms deadlines;
each tick takes the frames received since the last one (stamped by the port's receive
thread with the same clock) within a per-tick budget (``gateway.intake``: a flood is shed
and counted, the newest frames of every input are kept), ticks the core with the measured
lag and sends its two frames. Lock-step (``sync``): the emulator's SIM_Step frame drives
each tick through :class:`~gateway.sync.SyncSequencer`, so runs go faster than real time
and are deterministic. On stop (``request_stop``, SIGTERM, SIGINT) the loop sends the final
safe demand (APU off) and returns.

Control first: nothing but the core's own tick decides whether a tick happens. An exception
escaping the core is counted, logged (rate limited), answered with the safe demand, and the
loop goes on; a send, a notice or the ``on_tick`` callback that raises is counted and
logged, never propagated; the CAN log is written by its own thread (runtime/canlog.py) and
its failures only latch ``EMS_LogFault`` and an event. The rig's zenoh weight commands
(``commands``, runtime/telemetry/commands.py) are taken between ticks, never inside one.
Units: ns, s.
"""

from __future__ import annotations

import copy
import logging
import threading
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from dbc.frames import OutFrame, Port, RxFrame
from gateway.core import GatewayCore, TickOutput
from gateway.ems.strategy import EmsInputs, KernelStrategy
from gateway.intake import within_budget
from gateway.sync import SyncSequencer
from runtime.clock import Clock, Ratekeeper
from runtime.ratelimit import RateLimiter
from runtime.signals import PROCESS_STOP
from runtime.telemetry.commands import WEIGHTS_COMMAND, CommandInbox

_log = logging.getLogger("hil.gateway")
_LEVELS = {"INFO": logging.INFO, "WARN": logging.WARNING, "ERROR": logging.ERROR}
LAG_SAMPLES = 65536  # ring of recent tick lags kept for statistics


class GatewayService:
    def __init__(self, core: GatewayCore, port: Port, clock: Clock, *, sync: bool,
                 poll_s: float = 0.1, on_tick: Callable[[TickOutput], None] | None = None,
                 commands: CommandInbox | None = None) -> None:
        self.core = core
        self.port = port
        self.clock = clock
        self.sync = sync
        self.poll_s = poll_s
        self.on_tick = on_tick
        self.commands = commands  # the rig's zenoh weight commands, taken between ticks
        self.stop_event = threading.Event()
        self.sequencer = SyncSequencer(core) if sync else None
        self.period_ns = core.period_ms * 1_000_000
        self.ticks = 0
        self.internal_errors = 0
        self.frames_sent = 0
        self.send_failures = 0
        self.shell_errors = 0  # sends, notices or on_tick callbacks that raised
        self.missed_deadlines = 0
        self.shed: dict[str, int] = dict.fromkeys(("foreign", "corrupt", "older", "over_budget"), 0)
        self.max_frames_in_tick = 0
        self.lags_s: deque[float] = deque(maxlen=LAG_SAMPLES)
        self._monitored = frozenset(core.codec.frame_key(m) for m in core.codec.monitored)
        self._limiter = RateLimiter(10_000_000_000)
        self._bus_up = True

    def request_stop(self) -> None:
        self.stop_event.set()

    def run(self, max_ticks: int | None = None) -> dict[str, Any]:
        """Serve until stopped (or ``max_ticks``); always ends with the safe demand frames."""
        mode = "lock-step" if self.sync else "real time"
        _log.info("gateway running (%s, %d ms period)", mode, self.core.period_ms)
        try:
            if self.sync:
                self._run_sync(max_ticks)
            else:
                self._run_realtime(max_ticks)
        finally:
            sent = sum(1 for f in self.core.shutdown_frames() if self._send(f))
            _log.info("gateway stopped after %d ticks; final safe demand sent (%d frames)",
                      self.ticks, sent)
        return self.summary()

    def _run_sync(self, max_ticks: int | None) -> None:
        assert self.sequencer is not None
        while not self.stop_event.is_set() and (max_ticks is None or self.ticks < max_ticks):
            rx = self.port.get(self.poll_s)
            try:
                now_ns = self.clock.now_ns()
                self._check_bus(now_ns)
                self._check_log(now_ns)
                self._take_commands(now_ns)
                if rx is None:
                    continue
                out = self.sequencer.feed(rx)
            except Exception as exc:  # the core must not raise; if it does, go safe
                self._internal_error(exc)
                continue
            if out is not None:
                self._emit(out, 0.0, rx.t_ns)  # logged at the step's receipt, the tick's bus time

    def _run_realtime(self, max_ticks: int | None) -> None:
        keeper = Ratekeeper(self.clock, self.period_ns)
        config = self.core.config
        while max_ticks is None or self.ticks < max_ticks:
            lag_s = keeper.wait(self.stop_event)
            if lag_s is None:
                break
            self.missed_deadlines = keeper.missed
            try:
                frames = self.port.drain()
                # read after the drain: every frame judged at this tick arrived before it
                t_ns = self.clock.now_ns()
                self.max_frames_in_tick = max(self.max_frames_in_tick, len(frames))
                if len(frames) > config.max_frames_per_tick:
                    frames = self._shed(frames, t_ns)
                for rx in frames:
                    self.core.on_frame(rx.t_ns, rx)
                self._check_bus(t_ns)
                self._check_log(t_ns)
                self._take_commands(t_ns)
                out = self.core.tick(t_ns, lag_s)
            except Exception as exc:  # the core must not raise; if it does, go safe
                self._internal_error(exc)
                continue
            self.lags_s.append(lag_s)
            self._emit(out, lag_s, t_ns)

    def _shed(self, frames: list[RxFrame], t_ns: int) -> list[RxFrame]:
        config = self.core.config
        kept, shed = within_budget(frames, self._monitored, config.max_frames_per_tick,
                                   config.keep_frames_per_id, self.core.codec.crc_ok)
        for reason in self.shed:
            self.shed[reason] += getattr(shed, reason)
        suppressed = self._limiter.allow("flood", t_ns)
        if suppressed is not None:
            _log.warning("flood: %d frames in one tick (budget %d): shed %d foreign, %d corrupt and "
                         "%d older of our ids, %d over budget (totals %s)%s", len(frames),
                         config.max_frames_per_tick, shed.foreign, shed.corrupt, shed.older,
                         shed.over_budget, self.shed, f" ({suppressed} more suppressed)" if suppressed else "")
        return list(kept)

    def _check_bus(self, t_ns: int) -> None:
        up = self.port.up
        if up != self._bus_up:
            self._bus_up = up
            self.core.on_bus_state(t_ns, up)

    def _check_log(self, t_ns: int) -> None:
        # BusPort has a log; an in-memory port in tests need not
        failures = getattr(self.port, "log_failures", 0)
        if failures > self.core.log_failures:
            self.core.on_log_failures(t_ns, failures, getattr(self.port, "log_error", ""))

    def _take_commands(self, t_ns: int) -> None:
        if self.commands is None:
            return
        command, rejects = self.commands.take()
        for reason, n in rejects.items():
            self.core.report_rejected(f"zenoh {WEIGHTS_COMMAND} {reason}", n)
        if command is not None:
            self.core.on_rig_weights(t_ns, command)

    def _send(self, frame: OutFrame, stamp_ns: int | None = None) -> bool:
        try:
            return self.port.send(frame, stamp_ns)
        except Exception as exc:  # BusPort.send does not raise; any other port must not stop us
            self._shell_error("send", exc)
            return False

    def _emit(self, out: TickOutput, lag_s: float, stamp_ns: int) -> None:
        for frame in out.frames:  # logged at the tick's time: the CAN log's time = telemetry bus time
            if self._send(frame, stamp_ns):
                self.frames_sent += 1
            else:
                self.send_failures += 1
        self.ticks += 1
        try:
            for level, text in out.notices:
                _log.log(_LEVELS.get(level, logging.INFO), "tick %d: %s", out.step, text)
            if self.on_tick is not None:
                self.on_tick(out)
        except Exception as exc:
            self._shell_error("on_tick", exc)

    def _shell_error(self, where: str, exc: Exception) -> None:
        self.shell_errors += 1
        suppressed = self._limiter.allow(f"shell:{where}", self.clock.now_ns())
        if suppressed is not None:
            _log.error("%s failed (%d shell errors so far, control goes on): %r%s", where,
                       self.shell_errors, exc, f" ({suppressed} more suppressed)" if suppressed else "")

    def _internal_error(self, exc: Exception) -> None:
        self.internal_errors += 1
        suppressed = self._limiter.allow("internal", self.clock.now_ns())
        if suppressed is not None:
            _log.error("internal error in the gateway core (%d so far): %r", self.internal_errors, exc)
        for frame in self.core.shutdown_frames():
            self._send(frame)

    def summary(self) -> dict[str, Any]:
        lags = sorted(self.lags_s)

        def pct(q: float) -> float:
            return lags[min(len(lags) - 1, int(q * len(lags)))] if lags else 0.0

        return {
            "ticks": self.ticks,
            "frames_sent": self.frames_sent,
            "send_failures": self.send_failures,
            "internal_errors": self.internal_errors,
            "shell_errors": self.shell_errors,
            "missed_deadlines": self.missed_deadlines,
            "lag_p50_s": pct(0.50),
            "lag_p99_s": pct(0.99),
            "lag_max_s": lags[-1] if lags else 0.0,
            "shed": dict(self.shed),
            "max_frames_in_tick": self.max_frames_in_tick,
            "sync": self.sequencer.counts() if self.sequencer is not None else None,
            "core": self.core.counts(),
        }


def warm_up(strategy: KernelStrategy) -> None:
    """Compile (or load from numba's cache) the EMS kernel before the first tick, on a copy of
    ``strategy``. Otherwise the first tick compiles it: about 3 s with a cold cache, longer
    than the emulator's lock-step wait (what gave the first run "sync timeouts 1")."""
    scratch = copy.deepcopy(strategy)
    scratch.reset(0.5)
    scratch.step(EmsInputs(pack_voltage_v=380.0, pack_current_a=10.0, dc_bus_voltage_v=380.0,
                           apu_current_a=0.0, soc_frac=0.5))
    scratch.trials()


@contextmanager
def stop_on_signals(*stops: Callable[[], None]) -> Iterator[None]:
    """SIGTERM and SIGINT call every ``stop``: through the process-wide latch ``hil`` installs
    first thing (runtime/signals.py), or, outside ``hil``, through handlers installed here
    and restored after (main thread only; elsewhere nothing is installed)."""
    with PROCESS_STOP.calling(*stops):
        yield
