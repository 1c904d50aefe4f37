"""The shell that plays the plant emulator core on a bus, in real time or lock-step.

Bus access goes through :class:`runtime.bus.BusPort` (python-can). Lock-step
(``sync``): per step, send the plant's frames with ``SIM_Step`` last, wait (at most
``sync_timeout_s`` of wall time) for the gateway's demand message(s), then step the plant; a
demand that does not come leaves the plant on its last valid demand until that goes stale
(3 periods), then on 0 W. Such a step is a *sync timeout*; while steps go unanswered the
runner warns (at most every ``warn_interval_s``), and ``answered_steps`` counts the steps a
demand came back for (``hil emulator --sync`` exits 3 if none did). Real time: a Ratekeeper
wakes every 100 ms; the plant is stepped
up to the step due at that time (``(t - start) // dt``: after a stall it catches up, so
``k * dt`` stays the run's elapsed time) with the latest valid demand, and the frames are
sent with ``SIM_Step`` in real-time mode (the gateway's time base, runtime/timebase.py).
The plant kernel is compiled before the first deadline (``warm_up``): numba's first call
took seconds and stalled the first steps. ``await_gateway_s`` > 0 (real time): step 0 waits
until a gateway is heard (its first demand frame), at most that many wall seconds, so a
plant whose process starts before the gateway's does not drive the cycle alone; no gateway
in time: no step is taken and ``gateway_wait_timed_out`` is True (``hil emulator`` exits 3).
``latency_clock`` (optional) measures, per step, the time from the last input frame sent to
the demand frame received (benchmarks).
Units: steps of ``dt_s``; ns on the injected clocks.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from dbc.frames import OutFrame, Port, RxFrame
from plant_emulator.core import EmulatorCore
from runtime.clock import Clock, Ratekeeper
from runtime.ratelimit import RateLimiter

_log = logging.getLogger("hil.emulator")
LATENCY_SAMPLES = 65536
MAX_FRAMES_PER_WAIT = 64  # non-demand frames (status, foreign traffic) consumed per wait


class EmulatorRunner:
    def __init__(self, core: EmulatorCore, port: Port, clock: Clock, *, sync: bool,
                 sync_timeout_s: float = 1.0, latency_clock: Clock | None = None,
                 on_step: Callable[[int, list[OutFrame]], None] | None = None,
                 warn_interval_s: float = 5.0, await_gateway_s: float = 0.0) -> None:
        if not 0.0 <= await_gateway_s <= 86_400.0 or await_gateway_s != await_gateway_s:
            raise ValueError(f"await_gateway_s {await_gateway_s}: must be in [0, 86400] s")
        self.core = core
        self.await_gateway_s = await_gateway_s
        self.gateway_heard = await_gateway_s == 0.0  # nothing to wait for: counts as heard
        self.gateway_wait_timed_out = False
        self.port = port
        self.clock = clock
        self.sync = sync
        self.sync_timeout_s = sync_timeout_s
        self.latency_clock = latency_clock
        self.on_step = on_step
        self.stop_event = threading.Event()
        self.period_ns = round(core.dt_s * 1e9)
        self.demand_keys = frozenset(core.codec.frame_key(m) for m in core.codec.demand_messages)
        self.steps = 0
        self.late_steps = 0  # real time: steps taken to catch up after a missed deadline
        self.sync_timeouts = 0
        self.answered_steps = 0  # lock-step steps whose EMS_ApuDemand came back in time
        self._limiter = RateLimiter(round(warn_interval_s * 1e9))
        self.send_failures = 0
        self.latencies_ns: deque[int] = deque(maxlen=LATENCY_SAMPLES)

    def request_stop(self) -> None:
        self.stop_event.set()

    def run(self, max_steps: int | None = None) -> dict[str, Any]:
        self.core.warm_up()
        if not self.sync and not self.gateway_heard and not self._await_gateway():
            return self.summary()
        _log.info("emulator running (%s) from step %d", "lock-step" if self.sync else "real time",
                  self.core.step)
        if self.sync:
            self.core.time_base.use_lockstep()
            while not self.stop_event.is_set() and (max_steps is None or self.steps < max_steps):
                self.step_sync()
        else:
            self._run_realtime(max_steps)
        _log.info("emulator stopped after %d steps (%d sync timeouts)", self.steps, self.sync_timeouts)
        return self.summary()

    def _await_gateway(self) -> bool:
        """Real time, before step 0: block until a demand frame comes (it is kept as the
        plant's demand) or ``await_gateway_s`` passes or a stop is requested."""
        deadline_ns = self.clock.now_ns() + round(self.await_gateway_s * 1e9)
        _log.info("emulator waiting for a gateway (its first demand frame, at most %.0f s)",
                  self.await_gateway_s)
        while not self.stop_event.is_set():
            left_ns = deadline_ns - self.clock.now_ns()
            if left_ns <= 0:
                break
            rx = self.port.get(min(0.1, left_ns * 1e-9))
            if rx is None:
                continue
            self.core.on_frame(rx.t_ns, rx)
            if rx.key in self.demand_keys and not rx.is_error_frame:
                self.gateway_heard = True
                return True
        if not self.stop_event.is_set():
            self.gateway_wait_timed_out = True
            _log.error("no gateway heard within %.0f s (no demand frame): the plant did not start",
                       self.await_gateway_s)
        return False

    def _send(self, frames: list[OutFrame], t_ns: int | None = None) -> None:
        for frame in frames:
            if not self.port.send(frame, t_ns):
                self.send_failures += 1

    def step_sync(self) -> None:
        core = self.core
        t_ns = core.step * self.period_ns
        for late in self.port.drain():  # late answers to a step that timed out
            core.on_frame(t_ns, late)
        frames = core.emit(t_ns, bus_clock_ns=self.clock.now_ns())
        self._send(frames)
        sent_ns = self.latency_clock.now_ns() if self.latency_clock is not None else 0
        awaited = set(self.demand_keys)  # every demand message of this step (usually one)
        for _ in range(MAX_FRAMES_PER_WAIT):
            rx: RxFrame | None = self.port.get(self.sync_timeout_s)
            if rx is None:
                self.sync_timeouts += 1
                self._warn_unanswered(core.step)
                break
            core.on_frame(t_ns, rx)
            if rx.key in awaited and not rx.is_error_frame:
                awaited.discard(rx.key)
                if not awaited:
                    self.answered_steps += 1
                    if self.latency_clock is not None:
                        self.latencies_ns.append(rx.t_ns - sent_ns)
                    break
        if self.on_step is not None:
            self.on_step(core.step, frames)
        core.advance(t_ns)
        self.steps += 1

    def _warn_unanswered(self, step: int) -> None:
        suppressed = self._limiter.allow("sync_timeout", self.clock.now_ns())
        if suppressed is None:
            return
        hint = ("no step answered yet: is `hil gateway --sync` running on this bus?"
                if not self.answered_steps else "the gateway stopped answering")
        _log.warning("lock-step: no EMS_ApuDemand for step %d within %.2f s (%d of %d steps unanswered); "
                     "%s%s", step, self.sync_timeout_s, self.sync_timeouts, self.steps + 1, hint,
                     f" ({suppressed} more suppressed)" if suppressed else "")

    def _run_realtime(self, max_steps: int | None) -> None:
        keeper = Ratekeeper(self.clock, self.period_ns)
        start_ns = keeper.next_deadline_ns
        first_step = self.core.step
        self.core.start_real_time(start_ns)
        while max_steps is None or self.steps < max_steps:
            if keeper.wait(self.stop_event) is None:
                break
            # the deadline just served: every earlier step is due, missed ones included
            due = first_step + (keeper.next_deadline_ns - start_ns) // self.period_ns - 1
            if max_steps is not None:
                due = min(due, first_step + max_steps)
            received = self.port.drain()
            t_ns = self.clock.now_ns()  # after the drain: every frame taken arrived before it
            for rx in received:
                self.core.on_frame(rx.t_ns, rx)
            late = due - self.core.step - 1
            while self.core.step < due:
                self.core.advance(t_ns)
                self.steps += 1
            self.late_steps += max(0, late)
            frames = self.core.emit(t_ns)
            self._send(frames, t_ns)
            if self.on_step is not None:
                self.on_step(self.core.step, frames)

    def summary(self) -> dict[str, Any]:
        s = self.core.state[0]
        lat = sorted(self.latencies_ns)

        def pct(q: float) -> float:
            return lat[min(len(lat) - 1, int(q * len(lat)))] * 1e-9 if lat else 0.0

        return {
            "steps": self.steps,
            "sim_time_s": float(s["t_s"]),
            "sync_timeouts": self.sync_timeouts,
            "late_steps": self.late_steps,
            "answered_steps": self.answered_steps,
            "gateway_wait_timed_out": self.gateway_wait_timed_out,
            "send_failures": self.send_failures,
            "frames_sent": self.core.frames_sent,
            "error_frames_sent": self.core.error_frames_sent,
            "demand_frames": self.core.demand_frames,
            "stale_demand_steps": self.core.stale_demand_steps,
            "fuel_used_kg": float(s["fuel_used_kg"]),
            "fuel_level_l": self.core.fuel_level_l,
            "soc_end_frac": float(s["soc_frac"]),
            "soc_min_frac": float(s["soc_min"]),
            "soc_max_frac": float(s["soc_max"]),
            "distance_m": float(s["distance_m"]),
            "apu_starts": int(s["apu_starts"]),
            "latency_p50_s": pct(0.50),
            "latency_p99_s": pct(0.99),
            "latency_samples": len(lat),
        }
