"""The emulator core: the plant model behind the BMS, APU and VCU frames. No bus.

PURE: time comes in as integer ns with every call. Per plant step ``k`` the shell calls
:meth:`EmulatorCore.emit` (frames describing the plant after ``k`` steps, with counters,
CRCs and any injected faults; ``SIM_Step(k)`` last in lock-step), hands every received
frame to :meth:`on_frame`, then :meth:`advance` (one ``plant_step`` of ``dt_s`` with the
demand valid at that time, towards ``profile[k + 1]``). That is the offline simulator's
order (gateway/simulator/loop.py), so a lock-step run reproduces it up to the DBC's
quantisation.

The APU demand frame gets the gateway's checks (CRC, counter, range, freshness of 3
periods); a stale, invalid or disabled demand is 0 W, and the plant's APU model then ramps
down and stops on its own dynamics (slew limit, first-order lag, minimum power).
Units: SI inside; frames carry the DBC's units (kW, km/h, %, L).

The emulator speaks the codec's bus map: it sends each rig message carrying fields the
gateway reads, every ``cycle time / dt`` steps (a whole number, else it refuses to start),
and obeys the mapped demand message(s); a map without an enable field is obeyed on the
demand alone.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np

from dbc.checks import FrameVerdict, InputMonitor
from dbc.codec import VehicleCodec
from dbc.frames import OutFrame, RxFrame
from dbc.messages import STEP_MESSAGE, STEP_MODE_LOCKSTEP, STEP_MODE_REALTIME
from plant_emulator.faults import FaultPlan, encode_with_faults
from plant_emulator.model.plant_step import (
    PLANT_STATE_DTYPE,
    make_plant_params,
    plant_init,
    plant_step,
)
from runtime.telemetry.publisher import NullPublisher, Publisher
from runtime.telemetry.registry import RUN_START_FIELD
from runtime.timebase import RunTimeBase
from vehicle.params import PlantParams
from vehicle.units import KMH_PER_MPS


class EmulatorCore:
    """Plant state, per-message alive counters, demand monitor and fault plan."""

    def __init__(
        self,
        codec: VehicleCodec,
        plant: PlantParams,
        profile_mps: np.ndarray,
        *,
        soc_start_frac: float,
        dt_s: float = 0.1,
        send_step_frame: bool = True,
        faults: FaultPlan | None = None,
        publisher: Publisher | None = None,
        timeout_periods: float = 3.0,
        charger_power_w: float = 0.0,
        epoch_offset_ns: int = 0,
    ) -> None:
        if not 0.0 < soc_start_frac <= 1.0:
            raise ValueError(f"soc_start_frac = {soc_start_frac!r}: must be in (0, 1]")
        profile = np.ascontiguousarray(profile_mps, dtype=np.float64)
        if profile.ndim != 1 or profile.shape[0] < 3:
            raise ValueError("profile_mps: need a 1-D speed profile of at least 3 samples")
        self.codec = codec
        self.plant = plant
        self.dt_s = float(dt_s)
        self.profile = profile
        self.send_step_frame = send_step_frame
        self.faults = faults or FaultPlan()
        self.publisher: Publisher = publisher if publisher is not None else NullPublisher()
        self._publishing = not isinstance(self.publisher, NullPublisher)
        self.charger_power_w = float(charger_power_w)
        self.soc_start_frac = float(soc_start_frac)
        self.epoch_offset_ns = int(epoch_offset_ns)
        # sim_time is the plant's own k * dt; in real time the shell sets the origin (step 0)
        self.time_base = RunTimeBase(epoch_offset_ns=self.epoch_offset_ns)
        self.step_mode = STEP_MODE_LOCKSTEP  # SIM_StepMode sent: the shell sets real time
        self.params = make_plant_params(plant)
        self.state = np.zeros(1, PLANT_STATE_DTYPE)
        plant_init(self.state, self.params, float(soc_start_frac), float(profile[0]))
        self._demand_messages = codec.demand_messages
        self.monitor = InputMonitor({m: codec.period_ms[m] for m in self._demand_messages},
                                    timeout_periods=timeout_periods,
                                    counter_modulus={m: codec.counter_modulus[m] for m in self._demand_messages})
        self._demand_keys = {codec.frame_key(m): m for m in self._demand_messages}
        self._demand_of = codec.field_message["apu_power_demand_w"]
        self._enable_of = codec.field_message.get("apu_enable")  # None: obey the demand alone
        self._every = send_every(codec, self.dt_s)
        self._counters = dict.fromkeys((*codec.inbound_messages, STEP_MESSAGE), 0)
        self._frozen: dict[str, int] = {}
        self._demand_fields: dict[str, Mapping[str, float]] = {}
        self._tank_l = plant.fuel.tank_volume_l
        self._density = plant.fuel.density_kg_per_l
        self.frames_sent = 0
        self.error_frames_sent = 0
        self.demand_frames = 0
        self.applied_demand_w = 0.0
        self.stale_demand_steps = 0

    def start_real_time(self, t_ns: int) -> None:
        """Real time: step 0 is at shell-clock ``t_ns``; SIM_Step says so (``SIM_StepMode`` 1)."""
        self.step_mode = STEP_MODE_REALTIME
        self.time_base.start(t_ns - self.step * round(self.dt_s * 1e9))

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the plant kernel on a scratch copy of the state,
        so the first real step does not stall for seconds."""
        scratch = self.state.copy()
        plant_step(scratch, self.params, 0.0, float(self.profile[1]), self.charger_power_w, self.dt_s)

    def _times(self, clock_ns: int) -> dict[str, object]:
        """``sim_time_s`` (k * dt), bus ``t_ns`` and in real time ``run_start_ns`` of a record."""
        out: dict[str, object] = {"sim_time_s": self.sim_time_s, "t_ns": clock_ns + self.epoch_offset_ns}
        run_start = self.time_base.run_start_ns
        if run_start is not None:
            out[RUN_START_FIELD] = run_start
        return out

    def publish_config(self, t_ns: int = 0, **extra: object) -> None:
        """Publish the resolved configuration once (stream ``emulator/config``) at shell-clock
        time ``t_ns``."""
        config = {"plant": self.plant.as_dict(), "dt_s": self.dt_s, "dbc": str(self.codec.path),
                  "soc_start_frac": self.soc_start_frac,
                  "faults": [f.describe() for f in self.faults.faults],
                  "send_step_frame": self.send_step_frame, **extra}
        self.publisher.publish("emulator/config", {
            **self._times(t_ns), "step": self.step,
            "config": json.dumps(config, default=str, sort_keys=True)})

    @property
    def step(self) -> int:
        return int(self.state[0]["step"])

    @property
    def sim_time_s(self) -> float:
        return float(self.state[0]["t_s"])

    def measurements(self) -> dict[str, dict[str, float]]:
        """What the BMS, APU and VCU report now (codec field names and units)."""
        s = self.state[0]
        return {
            "BMS_PackStatus": {
                "pack_voltage_v": float(s["pack_voltage_v"]),
                "pack_current_a": float(s["pack_current_a"]),
                "soc_pct": float(s["soc_frac"]) * 100.0,
            },
            "BMS_CellStatus": {
                "min_cell_voltage_v": float(s["min_cell_v"]),
                "max_cell_voltage_v": float(s["max_cell_v"]),
                "discharge_power_limit_kw": float(s["discharge_limit_w"]) / 1000.0,
                "charge_power_limit_kw": float(s["charge_limit_w"]) / 1000.0,
            },
            "APU_Status": {
                "apu_state": float(s["apu_state"]),
                "gen_current_a": float(s["apu_current_a"]),
                "dc_bus_voltage_v": float(s["pack_voltage_v"]),  # one DC node in the 414E
                "fuel_level_l": self.fuel_level_l,
            },
            "VCU_Vehicle": {
                "vehicle_speed_kmh": float(s["speed_mps"]) * KMH_PER_MPS,
                "traction_power_req_kw": float(s["traction_power_w"]) / 1000.0,
                "charger_power_kw": float(s["charger_power_w"]) / 1000.0,
            },
        }

    @property
    def fuel_level_l(self) -> float:
        return max(0.0, self._tank_l - float(self.state[0]["fuel_used_kg"]) / self._density)

    def emit(self, t_ns: int, bus_clock_ns: int | None = None) -> list[OutFrame]:
        """Frames for the plant's present state (step ``k``), faults applied. ``bus_clock_ns``:
        the shell-clock time of the emission when ``t_ns`` is not one (lock-step: ``k * dt``);
        the telemetry's bus time."""
        step = self.step
        frames = self.faults.error_frames(step)
        n_error = len(frames)
        self.error_frames_sent += n_error
        flat = {f: v for group in self.measurements().values() for f, v in group.items()}
        fields = {m: {f: flat[f] for f in self.codec.fields_of(m)} for m in self.codec.inbound_messages
                  if step % self._every[m] == 0}
        if self.send_step_frame:
            fields[STEP_MESSAGE] = {"step_mode": float(self.step_mode), "step_number": float(step),
                                    "step_period_ms": float(round(self.dt_s * 1000))}
        for message, values in fields.items():
            data = self._encode(step, message, values)
            if data is not None:
                frames.append(self.codec.out_frame(message, data))
        self.frames_sent += len(frames) - n_error
        self._publish(t_ns if bus_clock_ns is None else bus_clock_ns)
        return frames

    def _encode(self, step: int, message: str, values: dict[str, float]) -> bytes | None:
        counter = self._counters[message]
        self._counters[message] = self.codec.next_counter(message, counter)
        return encode_with_faults(self.codec, message, values, counter,
                                  self.faults.for_message(step, message), self._frozen)

    def on_frame(self, t_ns: int, rx: RxFrame) -> FrameVerdict | None:
        """Judge a received frame; only EMS_ApuDemand matters to the plant."""
        message = self._demand_keys.get((rx.arbitration_id, rx.is_extended_id))
        if message is None or rx.is_error_frame or rx.is_remote_frame:
            return None
        self.demand_frames += 1
        decoded = self.codec.decode(rx.arbitration_id, rx.data, rx.is_extended_id)
        verdict = self.monitor.on_frame(t_ns, decoded)
        if verdict.accepted:
            self._demand_fields[message] = decoded.fields
        return verdict

    def _demand_fresh(self, t_ns: int) -> bool:
        return all(self.monitor.is_fresh(m, t_ns) for m in self._demand_messages)

    def demand_w(self, t_ns: int) -> float:
        """The APU demand the plant obeys at ``t_ns``: 0 W unless a fresh, enabled demand."""
        if not self._demand_fresh(t_ns):
            return 0.0
        if self._enable_of is not None and self._demand_fields[self._enable_of].get("apu_enable", 0.0) < 0.5:
            return 0.0
        return float(self._demand_fields[self._demand_of]["apu_power_demand_w"])

    def advance(self, t_ns: int) -> float:
        """One plant step with the demand valid at ``t_ns``; returns that demand in W."""
        fresh = self._demand_fresh(t_ns)
        if not fresh:
            self.stale_demand_steps += 1
        demand = self.demand_w(t_ns)
        k = self.step % (self.profile.shape[0] - 1)
        plant_step(self.state, self.params, demand, float(self.profile[k + 1]),
                   self.charger_power_w, self.dt_s)
        self.applied_demand_w = demand
        return demand

    def _publish(self, clock_ns: int) -> None:
        if not self._publishing:
            return
        s = self.state[0]
        times = self._times(clock_ns)
        self.publisher.publish("emulator/plant", {
            **times,
            "step": int(s["step"]),
            "soc_frac": float(s["soc_frac"]),
            "min_cell_voltage_v": float(s["min_cell_v"]),
            "max_cell_voltage_v": float(s["max_cell_v"]),
            "pack_voltage_v": float(s["pack_voltage_v"]),
            "pack_current_a": float(s["pack_current_a"]),
            "soh_frac": float(s["soh_frac"]),
            "cell_temperature_c": float(s["cell_temp_c"]),
            "apu_power_w": float(s["apu_power_w"]),
            "fuel_used_kg": float(s["fuel_used_kg"]),
            "fuel_level_l": self.fuel_level_l,
            "speed_mps": float(s["speed_mps"]),
            "traction_power_w": float(s["traction_power_w"]),
            "distance_m": float(s["distance_m"]),
        })
        step = int(s["step"])
        for f in self.faults.starting(step):
            self.publisher.publish("emulator/event", {**times, "step": step,
                                                      "text": f"fault injected: {f.describe()}", "level": "WARN"})
        for f in self.faults.ending(step):
            self.publisher.publish("emulator/event", {**times, "step": step,
                                                      "text": f"fault cleared: {f.kind.value}", "level": "INFO"})


def send_every(codec: VehicleCodec, dt_s: float) -> dict[str, int]:
    """Steps between two frames of each inbound message: its cycle time in whole plant steps.

    The plant moves in steps of ``dt_s``, so a message whose cycle time is not a multiple of
    it cannot be played faithfully: ValueError naming it (set ``cycle_time_ms`` in the map).
    A state field needs a rig value for each of our states, or the plant could not report it.
    """
    step_ms = round(dt_s * 1000)
    out: dict[str, int] = {}
    for m in codec.inbound_messages:
        period = codec.period_ms[m]
        if period % step_ms:
            raise ValueError(f"{codec.bound(m).path}: message {m}: cycle time {period} ms is not a whole "
                             f"number of plant steps ({step_ms} ms); the emulator cannot send it (set "
                             "cycle_time_ms in the bus map)")
        for spec in codec.signal_specs(m):
            states = codec.choices.get(spec.field, {})
            missing = [name for value, name in states.items()
                       if spec.to_raw is not None and value not in spec.to_raw]
            if missing:
                raise ValueError(f"{codec.bound(m).path}: message {m}: the bus map gives no rig value for our "
                                 f"{spec.field} {missing[0]}: the emulator cannot report it")
        out[m] = period // step_ms
    return out
