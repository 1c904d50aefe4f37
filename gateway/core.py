"""The gateway core: received frames in, one EMS decision and two frames out per tick. No bus.

PURE: time comes in as integer ns (``t_ns``) with every call; nothing here reads a clock,
touches python-can or raises on bad input. The same object runs live (``gateway.service``),
in lock-step (``gateway.sync.SyncSequencer``, driven by the emulator's ``SIM_Step`` frame)
and in replay (``gateway.replay``).

Per frame (:meth:`GatewayCore.on_frame`): error frames are counted by class (bus-off is
remembered until a ``restarted`` error frame or a later valid frame); frames that are not
one of our inbound messages are counted as ignored; inbound frames go through the codec
and the :class:`~dbc.checks.InputMonitor` (CRC, counter, range, freshness).

The telemetry record of a tick is built in ``gateway.records``.

Per tick (:meth:`GatewayCore.tick`): if both essential inputs (BMS_PackStatus, APU_Status)
are fresh, the EMS steps on the latest valid values (P_dem per Fig. 6 inside the EMS);
auxiliary inputs that are stale are replaced by 0 m/s and 0 W (no kinetic SoCL credit, no
plug-in power). Events go to the mode machine (``gateway.mode``), whose mode fixes the
command; EMS_ApuDemand and EMS_Status are encoded and returned, a telemetry record is
published. Units: W, V, A, s; fields as named in the codec.

With a bus map (a rig's own DBC, dbc/busmap.py) the names above are groups of fields: the
codec turns the monitor's per-message view into the per-group one (``codec.by_group``: a
group is fresh when every rig message carrying its fields is, absent fields read their
documented fallback) and sends each mapped output message with the output fields it carries.

Section 6 weights (``gateway.weights``): each tick first picks the weights in effect -- the
fresh ``EMS_WeightCmd`` frame's (judged by the monitor like any input), else the base ones
(configured, or the rig's last zenoh command, :meth:`GatewayCore.on_rig_weights`) -- and sets
them on the strategy before it steps; they go into the ``gateway/ems`` record and the counts.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from enum import IntFlag
from typing import Any

from dbc.checks import FrameError, FrameNote, FrameVerdict, InputMonitor, InputSnapshot
from dbc.codec import Decoded, VehicleCodec
from dbc.frames import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    ERROR_CLASS_NAMES,
    OutFrame,
    RxFrame,
)
from dbc.messages import (
    APU_STATE_FAULT,
    AUXILIARY,
    ESSENTIAL,
    INBOUND,
    STEP_MESSAGE,
    STEP_MODE_REALTIME,
    WEIGHT_MESSAGE,
    WINDOW_NONE,
)
from gateway.config import GatewayConfig, GatewayConfigError
from gateway.ems.config import WEAR_WEIGHT_MAX_KG_PER_PCT, ZONE_WEIGHT_MAX, EmsConfig
from gateway.ems.strategy import EmsDecision, EmsInputs, make_strategy
from gateway.mode import Event, Mode, ModeState, output_for, update
from gateway.records import ems_record
from gateway.weights import WeightControl, Weights
from runtime.ratelimit import RateLimiter
from runtime.telemetry.publisher import NullPublisher, Publisher
from runtime.telemetry.registry import RUN_START_FIELD
from runtime.timebase import RunTimeBase
from vehicle.params import PlantParams
from vehicle.units import KMH_PER_MPS

MONITORED = INBOUND + (STEP_MESSAGE, WEIGHT_MESSAGE)  # our own DBC's; with a bus map: ``codec.monitored``


class FaultBit(IntFlag):
    """EMS_FaultBits: bits 0-7 active this tick; bits 8-15 the same faults latched since start."""

    PACK_STATUS_LOST = 0x01
    APU_STATUS_LOST = 0x02
    CELL_STATUS_LOST = 0x04
    VEHICLE_LOST = 0x08
    IMPLAUSIBLE_VOLTAGE = 0x10
    APU_FAULT = 0x20
    BUS_OFF = 0x40
    SHUTDOWN = 0x80


LOST_BIT = {
    "BMS_PackStatus": FaultBit.PACK_STATUS_LOST,
    "APU_Status": FaultBit.APU_STATUS_LOST,
    "BMS_CellStatus": FaultBit.CELL_STATUS_LOST,
    "VCU_Vehicle": FaultBit.VEHICLE_LOST,
}
# EMS protection bits 0..2 are the DBC's EMS_ActiveProtection bits 0..2; DBC bit 3 (battery
# power limit) is not produced by this EMS.
DBC_PROTECTION_MASK = 0x7


@dataclass(frozen=True, slots=True)
class TickOutput:
    step: int  # gateway tick index from 0
    t_ns: int
    mode: Mode
    apu_enable: bool
    apu_demand_w: float  # commanded, before the 1 W encoding
    frames: tuple[OutFrame, ...]
    decision: EmsDecision | None  # None when the EMS could not run
    inputs: EmsInputs | None  # what the EMS was given (None when it did not run)
    events: frozenset[Event]
    fault_bits: int  # as sent in EMS_FaultBits
    protections: int  # as sent in EMS_ActiveProtection
    notices: tuple[tuple[str, str], ...]  # (level, text), already published


class GatewayCore:
    """One gateway: codec, input monitor, EMS strategy and mode machine. Never raises per tick."""

    def __init__(
        self,
        codec: VehicleCodec,
        ems_config: EmsConfig,
        plant: PlantParams,
        config: GatewayConfig | None = None,
        publisher: Publisher | None = None,
    ) -> None:
        self.codec = codec
        self.config = config or GatewayConfig()
        self.publisher: Publisher = publisher if publisher is not None else NullPublisher()
        # a NullPublisher would drop the records anyway: do not build them
        self._publishing = not isinstance(self.publisher, NullPublisher)
        self.period_ms = codec.tick_period_ms  # every output message is sent once per tick
        if round(ems_config.dt_s * 1000) != self.period_ms:
            raise GatewayConfigError(
                f"ems.dt_s = {ems_config.dt_s} s but {codec.path} sends {codec.output_messages[0]} every "
                f"{self.period_ms} ms: they must agree"
            )
        self.apu_max_w = float(plant.apu.max_power_w)
        demand_spec = codec.spec_of_field("apu_power_demand_w")
        if demand_spec.maximum < self.apu_max_w:
            raise GatewayConfigError(
                f"{codec.path}: signal {demand_spec.name} holds at most {demand_spec.maximum:g} W, but the "
                f"vehicle's APU gives {self.apu_max_w:g} W")
        self.ems_config = ems_config
        self.strategy = make_strategy(ems_config, plant, 1.0)
        self.monitor = InputMonitor(
            {name: codec.period_ms[name] for name in codec.monitored},
            timeout_periods=self.config.timeout_periods,
            max_counter_jump=self.config.max_counter_jump,
            resync_frames=self.config.resync_frames,
            counter_modulus={name: codec.counter_modulus[name] for name in codec.monitored},
        )
        self._monitored_ids = {codec.frame_key(name): name for name in codec.monitored}
        self.mode_state = ModeState()
        # sim_time of every record: the run's time base, learnt from the emulator's SIM_Step
        self.time_base = RunTimeBase(epoch_offset_ns=self.config.epoch_offset_ns,
                                     rebase_steps=self.config.sync_resync_steps)
        self._last_tick_ns = 0
        self.ticks = 0
        self.resolved_config: dict[str, object] | None = None
        self.received = 0
        self.ignored: dict[str, int] = dict.fromkeys(
            ("unknown_id", "not_inbound", "extended_id", "remote_frame"), 0
        )
        self.error_frames = 0
        self.error_classes: dict[str, int] = dict.fromkeys(ERROR_CLASS_NAMES.values(), 0)
        self.fault_count = 0
        self.mode_ticks: dict[str, int] = {m.label: 0 for m in Mode}
        self._counters = dict.fromkeys(codec.output_messages, 0)
        self._out_specs = {m: codec.signal_specs(m) for m in codec.output_messages}
        self._frame_cache: dict[tuple[object, ...], bytes] = {}
        self._ems_started = False
        self._charge_sustaining = False
        self._implausible_ticks = 0
        self._bus_off_ns: int | None = None
        self._bus_down = False
        self.log_failures = 0  # failures of the shell's CAN log, as it reported them
        self.telemetry_errors = 0  # publish() calls that raised (telemetry never stops a tick)
        self._active_bits = 0
        self._latched_bits = 0
        self._bad_pending: dict[str, int] = {}
        self._limiter = RateLimiter(round(self.config.warn_interval_s * 1e9))
        self._notices: list[tuple[str, str]] = []
        self.weights = WeightControl(Weights(ems_config.wear_weight_kg_per_pct, ems_config.zone_weight),
                                     self.strategy, codec.weight_message, WEAR_WEIGHT_MAX_KG_PER_PCT, ZONE_WEIGHT_MAX)

    def publish_config(self, clock_ns: int = 0, **extra: object) -> None:
        """Publish the resolved configuration once (stream ``gateway/config``) at shell-clock
        time ``clock_ns``; in lock-step it belongs to the last step (0 before the first)."""
        config = {"gateway": asdict(self.config), "ems": self.ems_config.as_dict(),
                  "dbc": str(self.codec.path), **extra}
        self.resolved_config = json.loads(json.dumps(config, default=str))  # for the status query
        t_ns = self._last_tick_ns if self.time_base.lockstep else clock_ns
        self.publisher.publish("gateway/config", {
            **self._times(t_ns, clock_ns), "step": self.ticks,
            "config": json.dumps(config, default=str, sort_keys=True)})

    # -- frames ---------------------------------------------------------------------------
    def on_frame(self, t_ns: int, rx: RxFrame) -> FrameVerdict | None:
        """Take one received frame at ``t_ns``; returns the monitor's verdict if it judged it."""
        self.received += 1
        if rx.is_error_frame:
            self._on_error_frame(t_ns, rx.arbitration_id)
            return None
        name = self._monitored_ids.get((rx.arbitration_id, rx.is_extended_id))
        if name is None or rx.is_remote_frame:
            known = self.codec.message_of_id(rx.arbitration_id, rx.is_extended_id) is not None
            if rx.is_extended_id and not known:
                self.ignored["extended_id"] += 1
            elif rx.is_remote_frame and name is not None:
                self.ignored["remote_frame"] += 1
            elif not known:
                self.ignored["unknown_id"] += 1
            else:
                self.ignored["not_inbound"] += 1
            return None
        return self.judge(t_ns, name, self.codec.decode(rx.arbitration_id, rx.data, rx.is_extended_id))

    def judge(self, t_ns: int, name: str, decoded: Decoded) -> FrameVerdict:
        """Monitor one decoded inbound frame (``on_frame`` after classification and decoding)."""
        verdict = self.monitor.on_frame(t_ns, decoded)
        if verdict.accepted:
            if self._bus_off_ns is not None and t_ns > self._bus_off_ns:
                self._bus_off_ns = None  # frames get through again: the controller recovered
            if name == STEP_MESSAGE and decoded.fields.get("step_mode") == STEP_MODE_REALTIME:
                ignored = self.time_base.ignored_steps
                notice = self.time_base.follow_step(t_ns, int(decoded.fields["step_number"]),
                                                    int(decoded.fields["step_period_ms"]) * 1_000_000)
                if notice is not None:
                    self.notice("INFO", notice)
                if self.time_base.ignored_steps != ignored:  # counted in the rate-limited report
                    self.report_rejected("SIM_Step off the run's time base")
        elif isinstance(verdict.reason, FrameError):
            key = f"{name} {verdict.reason.value}"
            self._bad_pending[key] = self._bad_pending.get(key, 0) + 1
        return verdict

    def _on_error_frame(self, t_ns: int, error_class: int) -> None:
        self.error_frames += 1
        for bit, label in ERROR_CLASS_NAMES.items():
            if error_class & bit:
                self.error_classes[label] += 1
        if error_class & CAN_ERR_BUSOFF:
            self._bus_off_ns = t_ns
        elif error_class & CAN_ERR_RESTARTED:
            self._bus_off_ns = None
        self._bad_pending["error frames"] = self._bad_pending.get("error frames", 0) + 1

    def on_bus_state(self, t_ns: int, up: bool) -> None:
        """The shell reports the interface lost (``up`` False) or reopened."""
        if up != (not self._bus_down):
            self._bus_down = not up
            self.notice("ERROR" if self._bus_down else "INFO",
                        "CAN interface lost" if self._bus_down else "CAN interface reopened")

    def on_log_failures(self, t_ns: int, failures: int, detail: str) -> None:
        """The shell's CAN log failed ``failures`` times so far: latch EMS_LogFault, report it.
        Control is not affected; the shell closes and retries the log (runtime/canlog.py)."""
        if failures > self.log_failures:
            self.notice("ERROR", f"CAN log failed ({failures} so far): {detail}; log closed and "
                        "retried, control goes on")
            self.log_failures = failures

    # -- tick -----------------------------------------------------------------------------
    def tick(self, t_ns: int, lag_s: float = 0.0, bus_clock_ns: int | None = None) -> TickOutput:
        """One decision at ``t_ns``. ``bus_clock_ns``: the tick's time on the shell's clock when
        ``t_ns`` is not (lock-step: ``t_ns`` is ``k * period``); it makes the telemetry's bus
        time, so that equals the CAN log's time of the tick's frames."""
        self.time_base.start(t_ns)
        self._last_tick_ns = t_ns
        snap = self.monitor.snapshot(t_ns)
        weight_notice = self.weights.select(snap.fresh, snap.fields)  # before the EMS steps
        if weight_notice is not None:  # rate limited: a mad sender may change them every tick
            level, text = weight_notice  # (every change is in the gateway/ems records anyway)
            suppressed = self._limiter.allow(f"weights {level}", t_ns)
            if suppressed is not None:
                self.notice(level, text + (f" ({suppressed} earlier changes not reported)" if suppressed else ""))
        fresh, values = self.codec.by_group(snap.fresh, snap.fields)  # per group, fallbacks filled in
        essential_ok = all(fresh[name] for name in ESSENTIAL)
        decision: EmsDecision | None = None
        inputs: EmsInputs | None = None
        if essential_ok:
            pack, apu = values["BMS_PackStatus"], values["APU_Status"]
            vehicle = values["VCU_Vehicle"] if fresh["VCU_Vehicle"] else None
            inputs = EmsInputs(
                pack_voltage_v=pack["pack_voltage_v"],
                pack_current_a=pack["pack_current_a"],
                dc_bus_voltage_v=apu["dc_bus_voltage_v"],
                apu_current_a=apu["gen_current_a"],
                soc_frac=pack["soc_pct"] / 100.0,
                vehicle_speed_mps=vehicle["vehicle_speed_kmh"] / KMH_PER_MPS if vehicle else 0.0,
                charger_power_w=vehicle["charger_power_kw"] * 1000.0 if vehicle else 0.0,
            )
            if not self._ems_started:
                self.strategy.reset(inputs.soc_frac)
                self._ems_started = True
            decision = self.strategy.step(inputs)
            self._charge_sustaining = decision.charge_sustaining
            gap_v = abs(inputs.dc_bus_voltage_v - inputs.pack_voltage_v)
            self._implausible_ticks = self._implausible_ticks + 1 if gap_v > self.config.plausibility_voltage_v else 0
        else:
            self._implausible_ticks = 0

        events: set[Event] = set()
        bits = 0
        for name in INBOUND:
            if not fresh[name]:
                bits |= LOST_BIT[name]
        if not essential_ok:
            events.add(Event.ESSENTIAL_INPUT_LOST)
        if not all(fresh[name] for name in AUXILIARY):
            events.add(Event.AUXILIARY_INPUT_LOST)
        if self._implausible_ticks >= self.config.plausibility_ticks:
            events.add(Event.IMPLAUSIBLE_INPUT)
            bits |= FaultBit.IMPLAUSIBLE_VOLTAGE
        if fresh["APU_Status"] and int(values["APU_Status"]["apu_state"]) == APU_STATE_FAULT:
            events.add(Event.APU_FAULT)
            bits |= FaultBit.APU_FAULT
        if self._bus_off_ns is not None or self._bus_down:
            events.add(Event.BUS_OFF)
            bits |= FaultBit.BUS_OFF
        if self._charge_sustaining:
            events.add(Event.CHARGE_SUSTAINING)
        old_mode = self.mode_state.mode
        self.mode_state = update(self.mode_state, events, t_ns, self.config.mode)
        mode = self.mode_state.mode
        self.mode_ticks[mode.label] += 1
        if mode is Mode.STARTUP:
            active = bits  # reported, but inputs not seen yet are not counted as faults
        else:
            self._track_faults(bits)
            active = self._active_bits
        if mode is not old_mode:
            reason = ", ".join(sorted(e.value for e in events if e is not Event.CHARGE_SUSTAINING))
            level = "INFO" if mode in (Mode.CHARGE_DEPLETING, Mode.CHARGE_SUSTAINING) else "WARN"
            self.notice(level, f"mode {old_mode.label} -> {mode.label}" + (f" ({reason})" if reason else ""))
        out = output_for(mode, decision.apu_demand_w if decision else None, self.apu_max_w)
        protections = (decision.protections & DBC_PROTECTION_MASK) if decision else 0
        fault_bits = active | (self._latched_bits << 8)
        frames = self._encode(mode, out.apu_enable, out.apu_demand_w, protections, fault_bits, decision)
        self._warn_bad_frames(t_ns)
        notices = tuple(self._notices)
        self._notices.clear()
        self._publish(t_ns, t_ns if bus_clock_ns is None else bus_clock_ns, lag_s, snap, inputs,
                      decision, mode, out.apu_demand_w, notices)
        result = TickOutput(self.ticks, t_ns, mode, out.apu_enable, out.apu_demand_w, frames,
                            decision, inputs, frozenset(events), fault_bits, protections, notices)
        self.ticks += 1
        return result

    def skip_idle_ticks(self, n: int) -> None:
        """Account for ``n`` ticks that would repeat the last one (replay of an idle log gap):
        the tick index, mode timers and alive counters advance as if they had been run."""
        self.ticks += n
        self.mode_ticks[self.mode_state.mode.label] += n
        self.mode_state = replace(self.mode_state, ticks_in_mode=self.mode_state.ticks_in_mode + n)
        for message, counter in self._counters.items():
            modulus = self.codec.counter_modulus[message]  # per mapped message; None: no counter
            self._counters[message] = (counter + n) % modulus if modulus else 0

    def shutdown_frames(self) -> tuple[OutFrame, ...]:
        """The final safe command: APU disabled, 0 W, mode fault, shutdown bit set."""
        bits = FaultBit.SHUTDOWN | (self._latched_bits << 8)
        return self._encode(Mode.FAULT, False, 0.0, 0, int(bits), None)

    def _encode(self, mode: Mode, enable: bool, demand_w: float, protections: int,
                fault_bits: int, decision: EmsDecision | None) -> tuple[OutFrame, ...]:
        window = decision.chosen_window_s if decision else -1
        socl_pct = decision.socl_frac * 100.0 if decision else 0.0
        fields = {  # every output field; each mapped output message takes its own (codec.fields_of)
            "apu_enable": 1.0 if enable else 0.0, "apu_power_demand_w": demand_w,
            "ems_mode": float(int(mode)),
            "log_fault": 1.0 if self.log_failures else 0.0,
            "active_protection_bits": float(protections),
            "fault_bits": float(fault_bits & 0xFFFF),
            "chosen_window_s": float(window if 0 <= window <= 20 else WINDOW_NONE),
            "socl_pct": socl_pct if math.isfinite(socl_pct) else 0.0,
        }
        return tuple(self.codec.out_frame(m, self._encode_cached(m, fields)) for m in self.codec.output_messages)

    def _encode_cached(self, message: str, fields: dict[str, float]) -> bytes:
        """Encode the message's fields with the next counter. Frames are cached by their raw
        signal values (exactly what the codec puts on the wire, ``SignalSpec.raw``), so equal
        raw values give the same bytes; most ticks repeat one (bounded to 4096 entries)."""
        counter = self._next_counter(message)
        specs = self._out_specs[message]
        key = (message, counter, *(spec.raw(fields[spec.field]) for spec in specs))
        data = self._frame_cache.get(key)
        if data is None:
            if len(self._frame_cache) >= 4096:
                self._frame_cache.clear()
            own = {spec.field: fields[spec.field] for spec in specs}
            data = self._frame_cache[key] = self.codec.encode(message, own, counter)
        return data

    def _next_counter(self, message: str) -> int:
        value = self._counters[message]
        self._counters[message] = self.codec.next_counter(message, value)
        return value

    # -- section 6 weights -----------------------------------------------------------------
    def on_rig_weights(self, t_ns: int, command: Mapping[str, float]) -> bool:
        """A rig command (zenoh, ``runtime.telemetry.commands``) between ticks: checked again
        here, the new base weights from the next tick on; a bad one is counted, reported (rate
        limited) and changes nothing."""
        problem = self.weights.on_rig(command)
        if problem is not None:
            self.report_rejected("zenoh cmd/ems_weights out_of_range")
        return problem is None

    # -- faults, notices, telemetry -------------------------------------------------------
    def _track_faults(self, bits: int) -> None:
        rising = bits & ~self._active_bits
        self._active_bits = bits
        self._latched_bits |= bits
        if rising:
            self.fault_count += bin(rising).count("1")
            names = ", ".join(b.name.lower() for b in FaultBit if rising & b and b.name)
            self.notice("ERROR", f"fault: {names}")

    def _warn_bad_frames(self, t_ns: int) -> None:
        if not self._bad_pending:
            return
        suppressed = self._limiter.allow("bad_frames", t_ns)
        if suppressed is None:
            return
        text = ", ".join(f"{key} x{n}" for key, n in sorted(self._bad_pending.items()))
        self._bad_pending.clear()
        self.notice("WARN", f"rejected frames since last report: {text}")

    def notice(self, level: str, text: str) -> None:
        """Queue a notice (INFO/WARN/ERROR): returned and published with the next tick."""
        self._notices.append((level, text))

    def _times(self, t_ns: int, clock_ns: int) -> dict[str, Any]:
        """``sim_time_s``, ``t_ns`` (bus time) and, in real time, ``run_start_ns`` of a record
        at core time ``t_ns`` / shell-clock time ``clock_ns`` (docs/TELEMETRY.md, Time)."""
        tb = self.time_base
        bus_ns = tb.bus_ns(clock_ns)
        if tb.lockstep:
            return {"sim_time_s": t_ns * 1e-9, "t_ns": bus_ns}
        if tb.origin_ns is None:  # before the first tick (the config record): it starts now
            return {"sim_time_s": 0.0, "t_ns": bus_ns, RUN_START_FIELD: bus_ns}
        return {"sim_time_s": tb.sim_time_s(t_ns), "t_ns": bus_ns, RUN_START_FIELD: tb.run_start_ns}

    def report_rejected(self, label: str, count: int = 1) -> None:
        """Count ``count`` rejected frames (or samples) under ``label`` for the next
        (rate-limited) report."""
        self._bad_pending[label] = self._bad_pending.get(label, 0) + count

    def _publish(self, t_ns: int, clock_ns: int, lag_s: float, snap: InputSnapshot,
                 inputs: EmsInputs | None, decision: EmsDecision | None, mode: Mode,
                 demand_w: float, notices: tuple[tuple[str, str], ...]) -> None:
        if not self._publishing:
            return
        common = {**self._times(t_ns, clock_ns), "step": self.ticks}
        try:
            for level, text in notices:
                self.publisher.publish("gateway/event", {**common, "text": text, "level": level})
            trials = self.strategy.trials() if decision is not None else None
            self.publisher.publish("gateway/ems", ems_record(
                common, inputs, decision, trials, mode.label, demand_w, self.fault_count,
                sum(snap.accepted_counts.values()), snap.total_errors, lag_s,
                self.weights.record()))
        except Exception:  # telemetry is not control: a failing publisher costs a record, not a tick
            self.telemetry_errors += 1

    # -- counts ---------------------------------------------------------------------------
    @property
    def frames_ok(self) -> int:
        return sum(self.monitor.snapshot(0).accepted_counts.values())

    @property
    def frames_bad(self) -> int:
        return self.monitor.snapshot(0).total_errors

    def counts(self) -> dict[str, Any]:
        snap = self.monitor.snapshot(0)
        return {
            "received": self.received,
            "accepted": sum(snap.accepted_counts.values()),
            "rejected": snap.total_errors,
            "rejected_by_reason": {k: v for k, v in snap.error_counts.items() if v},
            "resync": snap.note_counts[FrameNote.RESYNC],
            "ignored": dict(self.ignored),
            "error_frames": self.error_frames,
            "error_classes": {k: v for k, v in self.error_classes.items() if v},
            "lost_frames": sum(snap.lost_frames.values()),
            "ticks": self.ticks,
            "mode_ticks": dict(self.mode_ticks),
            "fault_count": self.fault_count,
            "latched_fault_bits": self._latched_bits,
            "log_failures": self.log_failures,
            "telemetry_errors": self.telemetry_errors,
            "weights": self.weights.status(snap.accepted_counts, snap.message_error_counts),
        }
