"""The bus map: where each field the gateway reads or writes lives in a rig's DBC, and how.

PURE data (no I/O, no cantools here; ``dbc/binding.py`` checks a map against loaded DBC
messages and ``dbc/codec.py`` encodes and decodes through it). The TOML form is read and
written by ``runtime/busmap_file.py`` with the config system's line numbers.

A map says, per field of :data:`FIELDS` (our names, units in the names):

* the rig's message and signal carrying it, a ``sign`` (-1 where the rig counts the other
  way, e.g. pack current positive on charge) and, if the DBC gives none, the signal's unit.
  The conversion factor to our unit comes from :data:`UNITS` and the DBC's own unit string;
* for state fields (APU state, enable, EMS mode) a value table: each of the rig's values
  (a name from the DBC's value table, or an integer) -> one of our states;
* or ``absent``: the rig does not provide it, and the gateway uses the field's documented
  fallback (:attr:`FieldDef.fallback`). Required fields cannot be absent.

and per message carrying mapped fields: the expected cycle time (0 = the DBC's
``GenMsgCycleTime``) and its protection (:data:`PROTECTIONS`): none; an alive counter (a
DBC signal, or an Intel bit position and length, with its modulus); AUTOSAR E2E profile 2
or 5 (cantools' layout: CRC in byte 0 / bytes 0-1, counter in byte 1 low nibble / byte 2,
data id from the map or the DBC attribute ``E2EDataId``); or a checksum byte (XOR of the
other bytes, or SAE J1850 CRC-8 over them) with an optional counter.

Our own DBC is one such map (:data:`DEFAULT_BUS_MAP`), so there is one code path.
The lock-step frame ``SIM_Step`` is not part of a map: it is our emulator's, taken from the
map's DBCs if one defines it, else from ``dbc/lotus_414e.dbc`` (see ``dbc/binding.py``). The
section 6 weight command ``EMS_WeightCmd`` is bound the same way (our signals, E2E profile 2).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from dbc.messages import (
    APU_MAX_POWER_W,
    APU_STATUS,
    CELL_STATUS,
    DEMAND_MESSAGE,
    PACK_STATUS,
    STATUS_MESSAGE,
    STEP_MESSAGE,
    VEHICLE,
    WEIGHT_MESSAGE,
)

DEFAULT_MAP_SOURCE = "default bus map (dbc/busmap.py)"


class DbcError(ValueError):
    """A DBC problem found at load; ``str()`` is one line naming file, message and signal."""

    def __init__(
        self, path: str | os.PathLike[str], detail: str, message: str = "", signal: str = ""
    ) -> None:
        self.path = str(path)
        self.message = message
        self.signal = signal
        self.detail = detail
        where = self.path
        if message:
            where += f": message {message}"
        if signal:
            where += f": signal {signal}"
        super().__init__(f"{where}: {detail}")


class BusMapError(DbcError):
    """A bus map that does not fit its DBC: one line naming the map line and the DBC."""

    def __init__(self, where: str, path: str | os.PathLike[str], detail: str,
                 message: str = "", signal: str = "") -> None:
        super().__init__(path, detail, message, signal)
        self.where = where
        if where:
            self.args = (f"{where}: {self.args[0]}",)

    def __str__(self) -> str:
        return str(self.args[0])


# -- the fields -------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldDef:
    """One field the gateway reads (``inbound``) or writes, in our unit (``unit``).

    ``group`` is the logical message of our own DBC it belongs to (dbc/messages.py): the
    gateway judges freshness per group (all of the group's rig messages fresh) and raises
    its fault bits per group. ``states`` is our value table (value = index) for state
    fields. ``fallback`` says what happens when the field is absent; ``fallback_value`` or
    ``fallback_field`` (another field's value) is what the gateway then reads, if it reads
    the field at all. ``span`` (outputs): the range the rig's signal must hold.
    """

    name: str
    group: str
    unit: str
    inbound: bool
    required: bool
    fallback: str
    states: tuple[str, ...] = ()
    fallback_value: float | None = None
    fallback_field: str | None = None
    span: tuple[float, float] | None = None
    meaning: str = ""

    @property
    def is_state(self) -> bool:
        return bool(self.states)


_NOT_READ = "not read by the gateway (telemetry of the rig only); nothing changes"
_CELL_GROUP = ("; if the whole cell-status group is absent the gateway cannot see it go "
               "stale (no Degraded mode for it)")
FIELDS: tuple[FieldDef, ...] = (
    FieldDef("pack_voltage_v", PACK_STATUS, "V", True, True, "required: battery power V*I (Fig. 6)",
             meaning="battery pack terminal voltage"),
    FieldDef("pack_current_a", PACK_STATUS, "A", True, True, "required: battery power V*I (Fig. 6)",
             meaning="battery pack current, positive = discharge"),
    FieldDef("soc_pct", PACK_STATUS, "%", True, True, "required: the EMS is driven by SoC",
             meaning="battery state of charge 0..100 %"),
    FieldDef("min_cell_voltage_v", CELL_STATUS, "V", True, False, _NOT_READ + _CELL_GROUP,
             meaning="lowest cell voltage"),
    FieldDef("max_cell_voltage_v", CELL_STATUS, "V", True, False, _NOT_READ + _CELL_GROUP,
             meaning="highest cell voltage"),
    FieldDef("discharge_power_limit_kw", CELL_STATUS, "kW", True, False, _NOT_READ + _CELL_GROUP,
             meaning="allowed battery discharge power"),
    FieldDef("charge_power_limit_kw", CELL_STATUS, "kW", True, False, _NOT_READ + _CELL_GROUP,
             meaning="allowed battery charge power"),
    FieldDef("apu_state", APU_STATUS, "", True, False,
             "taken as Running: an APU fault cannot be seen (no APU-fault event, docs/FAULTS.md row 12)",
             states=("Off", "Starting", "Running", "Stopping", "Fault"), fallback_value=2.0,
             meaning="range-extender state"),
    FieldDef("gen_current_a", APU_STATUS, "A", True, True, "required: APU power V*I (Fig. 6)",
             meaning="generator inverter DC output current"),
    FieldDef("dc_bus_voltage_v", APU_STATUS, "V", True, False,
             "the pack voltage (one DC node in the 414E); the voltage plausibility check is off",
             fallback_field="pack_voltage_v", meaning="DC bus voltage at the generator inverter"),
    FieldDef("fuel_level_l", APU_STATUS, "L", True, False, _NOT_READ, meaning="fuel left in the tank"),
    FieldDef("vehicle_speed_kmh", VEHICLE, "km/h", True, False,
             "0 km/h: no kinetic-energy credit on SoCL (section 3.5.2), as when the VCU is stale",
             fallback_value=0.0, meaning="vehicle speed"),
    FieldDef("traction_power_req_kw", VEHICLE, "kW", True, False, _NOT_READ,
             meaning="electrical traction power, negative = regeneration"),
    FieldDef("charger_power_kw", VEHICLE, "kW", True, False,
             "0 kW: no plug-in power in P_dem, as when the VCU is stale", fallback_value=0.0,
             meaning="on-board charger DC output power"),
    FieldDef("apu_enable", DEMAND_MESSAGE, "", False, False,
             "not sent: the demand alone commands the APU (0 W whenever the gateway commands it off)",
             states=("Disabled", "Enabled"), meaning="APU may run"),
    FieldDef("apu_power_demand_w", DEMAND_MESSAGE, "W", False, True,
             "required: the gateway's one command", span=(0.0, APU_MAX_POWER_W),
             meaning="APU electrical power demand"),
    FieldDef("ems_mode", STATUS_MESSAGE, "", False, False, "not sent",
             states=("Startup", "ChargeDepleting", "ChargeSustaining", "Degraded", "Fault"),
             meaning="gateway mode"),
    FieldDef("log_fault", STATUS_MESSAGE, "", False, False, "not sent: the rig cannot see a failed CAN log",
             states=("Ok", "Failed"), meaning="the gateway's CAN log failed since start (latched; control unaffected)"),
    FieldDef("active_protection_bits", STATUS_MESSAGE, "", False, False, "not sent", span=(0.0, 15.0),
             meaning="bit0 max-APU rule, bit1 SoCL boost, bit2 cell-voltage protection"),
    FieldDef("fault_bits", STATUS_MESSAGE, "", False, False, "not sent", span=(0.0, 65535.0),
             meaning="bits 0-7 active faults, 8-15 latched (docs/FAULTS.md)"),
    FieldDef("chosen_window_s", STATUS_MESSAGE, "s", False, False, "not sent", span=(0.0, 31.0),
             meaning="trailing window chosen, 0..20 s, 31 = none"),
    FieldDef("socl_pct", STATUS_MESSAGE, "%", False, False, "not sent", span=(0.0, 100.0),
             meaning="lower SoC limit SoCL"),
)
FIELD_DEFS: dict[str, FieldDef] = {f.name: f for f in FIELDS}
STEP_FIELDS: dict[str, str] = {"SIM_StepMode": "step_mode", "SIM_StepNumber": "step_number",
                               "SIM_StepPeriodMs": "step_period_ms"}
"""The plant clock frame's signals (our DBC) -> fields; not part of any map."""
WEIGHT_FIELDS: dict[str, str] = {"EMS_WearWeight": "wear_weight_kg_per_pct", "EMS_ZoneWeight": "zone_weight"}
"""The section 6 weight command's signals (our DBC) -> fields (EmsConfig's names and units:
kg of fuel per % capacity fade, dimensionless); like SIM_Step not part of any map."""

# Our unit -> {the rig's unit string: factor to ours}. Dimensionless fields (states, bit
# fields) have unit "" and are not converted.
UNITS: dict[str, dict[str, float]] = {
    "V": {"V": 1.0, "mV": 1e-3, "kV": 1e3},
    "A": {"A": 1.0, "mA": 1e-3, "kA": 1e3},
    "%": {"%": 1.0, "1": 100.0},  # "1": a fraction 0..1
    "kW": {"kW": 1.0, "W": 1e-3, "MW": 1e3},
    "W": {"W": 1.0, "kW": 1e3, "MW": 1e6},
    "km/h": {"km/h": 1.0, "kph": 1.0, "kmh": 1.0, "m/s": 3.6, "mph": 1.609344},  # mph: exact by definition
    "L": {"L": 1.0, "l": 1.0, "mL": 1e-3, "ml": 1e-3},
    "s": {"s": 1.0, "ms": 1e-3},
    "ms": {"ms": 1.0, "s": 1e3},
    "kg/%": {"kg/%": 1.0},  # the wear weight: kg of fuel per % of capacity fade
    "1": {"1": 1.0},  # a dimensionless scaled value (the emissions-zone weight)
}

PROTECTIONS: tuple[str, ...] = ("none", "counter", "e2e_profile2", "e2e_profile5", "xor", "crc8_j1850")


# -- the map ----------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldMap:
    """One mapped field. ``values``: (rig value, our state) pairs of a state field, the rig's
    value as its DBC value-table name or a decimal integer. ``where``: the map line."""

    field: str
    message: str
    signal: str
    unit: str = ""
    sign: int = 1
    values: tuple[tuple[str, str], ...] = ()
    where: str = ""


@dataclass(frozen=True)
class MessageMap:
    """Cycle time and protection of one rig message (see the module docstring).

    ``checksum_signal``: the DBC signal holding the checksum (xor, crc8_j1850) or the E2E
    CRC (optional for E2E, whose position is fixed). ``counter_signal`` or
    ``counter_start_bit`` + ``counter_length`` (Intel bit numbering, for a counter the DBC does
    not declare); ``counter_modulus`` 0 = 2**length. ``data_id`` -1 = the DBC's ``E2EDataId``.
    """

    message: str
    protection: str = "none"
    cycle_time_ms: int = 0
    counter_signal: str = ""
    counter_start_bit: int = -1
    counter_length: int = 0
    counter_modulus: int = 0
    checksum_signal: str = ""
    data_id: int = -1
    where: str = ""


@dataclass(frozen=True)
class BusMap:
    """A whole map. ``absent``: (field, where) pairs. ``dbc``: the DBC files the map names
    (resolved paths; a command line ``--dbc`` overrides them). ``step_frame_id``: the id of
    the lock-step frame, -1 = SIM_Step's own (0x050)."""

    fields: tuple[FieldMap, ...]
    messages: tuple[MessageMap, ...]
    absent: tuple[tuple[str, str], ...] = ()
    dbc: tuple[str, ...] = ()
    step_frame_id: int = -1
    source: str = DEFAULT_MAP_SOURCE

    def field_map(self, name: str) -> FieldMap | None:
        return next((f for f in self.fields if f.field == name), None)

    def message_map(self, name: str) -> MessageMap | None:
        return next((m for m in self.messages if m.message == name), None)


# -- our own DBC as a map ---------------------------------------------------------------
_DEFAULT_SIGNALS: dict[str, dict[str, str]] = {
    PACK_STATUS: {"BMS_PackVoltage": "pack_voltage_v", "BMS_PackCurrent": "pack_current_a",
                  "BMS_SoC": "soc_pct"},
    CELL_STATUS: {"BMS_MinCellVoltage": "min_cell_voltage_v", "BMS_MaxCellVoltage": "max_cell_voltage_v",
                  "BMS_DischargePowerLimit": "discharge_power_limit_kw",
                  "BMS_ChargePowerLimit": "charge_power_limit_kw"},
    APU_STATUS: {"APU_State": "apu_state", "APU_GenCurrent": "gen_current_a",
                 "APU_DCBusVoltage": "dc_bus_voltage_v", "APU_FuelLevel": "fuel_level_l"},
    VEHICLE: {"VCU_VehicleSpeed": "vehicle_speed_kmh", "VCU_TractionPowerReq": "traction_power_req_kw",
              "VCU_ChargerPower": "charger_power_kw"},
    DEMAND_MESSAGE: {"EMS_ApuEnable": "apu_enable", "EMS_ApuPowerDemand": "apu_power_demand_w"},
    STATUS_MESSAGE: {"EMS_Mode": "ems_mode", "EMS_LogFault": "log_fault", "EMS_ActiveProtection": "active_protection_bits",
                     "EMS_FaultBits": "fault_bits", "EMS_ChosenWindow": "chosen_window_s",
                     "EMS_SoCL": "socl_pct"},
}
OUR_SIGNALS: dict[str, dict[str, str]] = {STEP_MESSAGE: STEP_FIELDS, WEIGHT_MESSAGE: WEIGHT_FIELDS,
                                          **_DEFAULT_SIGNALS}
"""Our DBC's messages -> {payload signal: field}, in DBC order (the lock-step frame first)."""


def e2e_message_map(message: str, where: str = DEFAULT_MAP_SOURCE) -> MessageMap:
    """Our DBC's protection of ``message``: profile 2, CRC and counter signals named after it."""
    return MessageMap(message, "e2e_profile2", checksum_signal=f"{message}_CRC",
                      counter_signal=f"{message}_Counter", where=where)


DEFAULT_BUS_MAP = BusMap(
    fields=tuple(FieldMap(field, message, signal, where=DEFAULT_MAP_SOURCE)
                 for message, signals in _DEFAULT_SIGNALS.items() for signal, field in signals.items()),
    messages=tuple(e2e_message_map(m) for m in _DEFAULT_SIGNALS),
)
