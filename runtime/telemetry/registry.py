"""The one table of telemetry keys: every stream, its rate, its fields, their units and Rerun paths.

A record published on stream ``S`` by rig ``R`` travels on the zenoh key ``hil/R/S`` (see
:func:`key_for`). Producers (gateway, emulator) and the recorder both read this table, so a
field is renamed in one place. Pure: imports neither zenoh nor rerun.

Units are in the field names (``_v`` volts, ``_a`` amperes, ``_w`` watts, ``_frac`` 0..1,
``_s`` seconds, ``_kg_s`` kg/s, ``_kg_j`` kg/J, ``_mps`` m/s, ``_m`` metres, ``_l`` litres);
``unit`` repeats them for people reading the docs. Every record also carries the common
fields ``sim_time_s`` (float, seconds since the run's first tick), ``t_ns`` (int, bus time:
ns since the Unix epoch, the clock of the CAN logs) and ``step`` (int, the producer's tick
counter); real-time records also ``run_start_ns`` (runtime/timebase.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from dbc.messages import TRIAL_WINDOWS_S

KEY_ROOT = "hil"
APPLICATION_ID = "series-hybrid-hil"  # Rerun application id of every recording and blueprint

FieldKind = Literal["float", "int", "str", "list", "text"]
StreamKind = Literal["timeseries", "textlog", "config"]

# Common fields present in every record; they become timelines, not entities.
SIM_TIME_FIELD = "sim_time_s"
BUS_TIME_FIELD = "t_ns"
# Real-time records only: the bus time (ns since the Unix epoch) of the producer's sim_time 0;
# the recorder uses it to put every process on one timeline (docs/TELEMETRY.md, Time).
RUN_START_FIELD = "run_start_ns"
STEP_FIELD = "step"
SIM_TIMELINE = "sim_time"  # Rerun duration timeline, ns resolution
BUS_TIMELINE = "bus_time"  # Rerun timestamp timeline, ns since the Unix epoch
RECORDER_TIMELINE = "recorder_time"  # wall clock of the recorder, only on /recorder/events

# Reference lines drawn in the dashboards.
# Paper (seed 000_57fb1f3410cd15e4, "lower SoC boundary of 40% ... charge-sustaining
# operation is initiated"): the charge-depleting / charge-sustaining boundary.
CS_BOUNDARY_SOC_FRAC = 0.40
# Same paper ("battery voltage would drop below a defined limit (2.1 volts per cell)").
MIN_CELL_VOLTAGE_LIMIT_V = 2.1



@dataclass(frozen=True)
class Field:
    """One field of a record and where the recorder puts it."""

    name: str
    kind: FieldKind
    unit: str
    entity_path: str
    label: str  # legend / series name in the viewer
    length: int | None = None  # for kind "list": the expected number of elements


@dataclass(frozen=True)
class Derived:
    """A series the recorder computes from one record (documented, never published)."""

    name: str
    unit: str
    entity_path: str
    label: str
    formula: str


@dataclass(frozen=True)
class Stream:
    """One stream: a zenoh key suffix and the schema of its records."""

    name: str  # e.g. "gateway/ems"; the zenoh key is hil/<rig>/<name>
    kind: StreamKind
    rate_hz: float | None  # None: irregular or once
    entity_root: str  # where unknown extra fields of this stream go
    fields: tuple[Field, ...]
    derived: tuple[Derived, ...] = ()
    description: str = ""

    def field(self, name: str) -> Field | None:
        for f in self.fields:
            if f.name == name:
                return f
        return None


def _f(name: str, kind: FieldKind, unit: str, group: str, label: str, length: int | None = None) -> Field:
    return Field(name, kind, unit, f"{group}/{name}", label, length)


_G = "/gateway"
_P = "/plant"
_N = len(TRIAL_WINDOWS_S)

GATEWAY_EMS = Stream(
    name="gateway/ems",
    kind="timeseries",
    rate_hz=10.0,
    entity_root=f"{_G}/other",
    description="Every EMS tick: inputs as decoded, the optimisation, the command, the status.",
    fields=(
        _f("pack_voltage_v", "float", "V", f"{_G}/inputs", "pack voltage (decoded)"),
        _f("pack_current_a", "float", "A", f"{_G}/inputs", "pack current (decoded)"),
        _f("dc_bus_voltage_v", "float", "V", f"{_G}/inputs", "DC bus voltage"),
        _f("apu_current_a", "float", "A", f"{_G}/inputs", "APU current"),
        _f("vehicle_speed_mps", "float", "m/s", f"{_G}/inputs", "vehicle speed"),
        _f("soc_frac", "float", "1", f"{_G}/soc", "SoC (decoded)"),
        _f("socl_frac", "float", "1", f"{_G}/soc", "SoCL (advisory lower limit)"),
        _f("p_dem_w", "float", "W", f"{_G}/power", "P_dem"),
        _f("p_dem_perceived_w", "float", "W", f"{_G}/power", "P_dem perceived"),
        _f("apu_demand_raw_w", "float", "W", f"{_G}/power", "APU demand (raw)"),
        _f("apu_demand_w", "float", "W", f"{_G}/power", "APU demand (3 s filter)"),
        _f("trial_power_w", "list", "W", f"{_G}/windows", "trial power", _N),
        _f("trial_cost_kg_s", "list", "kg/s", f"{_G}/windows", "trial cost", _N),
        _f("chosen_window_s", "int", "s", f"{_G}/windows", "chosen window (-1 none)"),
        _f("delta", "float", "1", f"{_G}/means", "delta"),
        _f("mean_apu_specific_cost_kg_j", "float", "kg/J", f"{_G}/means", "mean APU specific cost"),
        _f("mean_chg_specific_cost_kg_j", "float", "kg/J", f"{_G}/means", "mean charge specific cost"),
        _f("mean_eta_dis", "float", "1", f"{_G}/means", "mean discharge efficiency"),
        _f("mean_eta_chg", "float", "1", f"{_G}/means", "mean charge efficiency"),
        _f("mode", "str", "", f"{_G}/status", "mode"),
        _f("protections", "str", "", f"{_G}/status", "active protections"),
        _f("fault_count", "int", "1", f"{_G}/status", "faults"),
        _f("frames_ok", "int", "1", f"{_G}/status", "frames ok"),
        _f("frames_bad", "int", "1", f"{_G}/status", "frames bad"),
        _f("tick_lag_s", "float", "s", f"{_G}/status", "tick lag"),
        # section 6 weights in effect (docs/FAULTS.md rows 30-37): a recording shows each change
        _f("wear_weight_kg_per_pct", "float", "kg/%", f"{_G}/weights", "wear weight"),
        _f("zone_weight", "float", "1", f"{_G}/weights", "emissions-zone weight"),
        _f("weights_source", "str", "", f"{_G}/status", "weights from (config, zenoh, bus)"),
        _f(STEP_FIELD, "int", "1", f"{_G}/status", "gateway step"),
    ),
    derived=(
        Derived("battery_power_w", "W", f"{_G}/power/battery_power_w", "battery power (decoded V*I)",
                "pack_voltage_v * pack_current_a"),
        Derived("chosen_cost_kg_s", "kg/s", f"{_G}/windows/chosen_cost_kg_s", "chosen window cost",
                "trial_cost_kg_s[chosen_window_s], NaN when chosen_window_s is -1"),
    ),
)

EMULATOR_PLANT = Stream(
    name="emulator/plant",
    kind="timeseries",
    rate_hz=10.0,
    entity_root=f"{_P}/other",
    description="The plant's truth, every emulator step.",
    fields=(
        _f("soc_frac", "float", "1", f"{_P}/soc", "SoC (plant truth)"),
        _f("min_cell_voltage_v", "float", "V", f"{_P}/cell", "min cell voltage"),
        _f("max_cell_voltage_v", "float", "V", f"{_P}/cell", "max cell voltage"),
        _f("pack_voltage_v", "float", "V", f"{_P}/battery", "pack voltage (truth)"),
        _f("pack_current_a", "float", "A", f"{_P}/battery", "pack current (truth)"),
        _f("soh_frac", "float", "1", f"{_P}/battery", "state of health (capacity fade model)"),
        _f("cell_temperature_c", "float", "°C", f"{_P}/cell", "cell temperature (lumped model)"),
        _f("apu_power_w", "float", "W", f"{_P}/power", "APU power (actual)"),
        _f("traction_power_w", "float", "W", f"{_P}/power", "traction power"),
        _f("fuel_used_kg", "float", "kg", f"{_P}/fuel", "fuel used"),
        _f("fuel_level_l", "float", "L", f"{_P}/fuel", "fuel level"),
        _f("speed_mps", "float", "m/s", f"{_P}/vehicle", "speed (truth)"),
        _f("distance_m", "float", "m", f"{_P}/vehicle", "distance"),
        _f(STEP_FIELD, "int", "1", f"{_P}/status", "emulator step"),
    ),
    derived=(
        Derived("battery_power_w", "W", f"{_P}/power/battery_power_w", "battery power (truth V*I)",
                "pack_voltage_v * pack_current_a"),
    ),
)


def _event_stream(name: str, path: str, who: str) -> Stream:
    return Stream(
        name=name,
        kind="textlog",
        rate_hz=None,
        entity_root=path,
        description=f"Irregular {who} events (mode changes, faults, warnings) as a Rerun TextLog.",
        fields=(
            Field("text", "text", "", path, "text"),
            Field("level", "str", "", path, "level (INFO, WARN, ERROR, ...)"),
        ),
    )


def _config_stream(name: str, path: str, who: str) -> Stream:
    return Stream(
        name=name,
        kind="config",
        rate_hz=None,
        entity_root=path,
        description=f"The {who}'s resolved configuration, once at start, as a Rerun TextDocument.",
        fields=(Field("config", "text", "", path, "configuration (JSON)"),),
    )


GATEWAY_EVENT = _event_stream("gateway/event", f"{_G}/events", "gateway")
EMULATOR_EVENT = _event_stream("emulator/event", f"{_P}/events", "emulator")
GATEWAY_CONFIG = _config_stream("gateway/config", "/config/gateway", "gateway")
EMULATOR_CONFIG = _config_stream("emulator/config", "/config/emulator", "emulator")

STREAMS: dict[str, Stream] = {
    s.name: s
    for s in (GATEWAY_EMS, EMULATOR_PLANT, GATEWAY_EVENT, EMULATOR_EVENT, GATEWAY_CONFIG, EMULATOR_CONFIG)
}

# Written by the recorder itself (liveliness changes, rotation, undecodable samples).
RECORDER_EVENTS_PATH = "/recorder/events"
# The recorder also writes every change of a string field (mode, protections) here as text.
STATUS_LOG_PATH = f"{_G}/status/changes"
# Reference lines (constant series) the recorder draws next to the data.
CS_BOUNDARY_PATH = f"{_G}/soc/cs_boundary_frac"
MIN_CELL_VOLTAGE_LIMIT_PATH = f"{_P}/cell/min_cell_voltage_limit_v"

_BAD_RIG_CHARS = set("/*$#?@ ")


def check_rig(rig: str) -> str:
    """Return ``rig`` if it is one zenoh key chunk, else raise ValueError naming it."""
    if not rig or _BAD_RIG_CHARS & set(rig):
        raise ValueError(f"rig name {rig!r} must be non-empty without any of '/*$#?@ '")
    return rig


def key_for(rig: str, stream: str) -> str:
    """The zenoh key of ``stream`` for ``rig``: ``hil/<rig>/<stream>``."""
    return f"{KEY_ROOT}/{check_rig(rig)}/{stream}"


def liveliness_key(rig: str, process: str) -> str:
    """Liveliness token of one process: ``hil/<rig>/alive/<process>``."""
    return f"{KEY_ROOT}/{check_rig(rig)}/alive/{check_rig(process)}"


def status_key(rig: str, process: str) -> str:
    """Read-only queryable answering a process's status: ``hil/<rig>/<process>/status``."""
    return f"{KEY_ROOT}/{check_rig(rig)}/{check_rig(process)}/status"


def split_key(key: str) -> tuple[str, str] | None:
    """``hil/<rig>/<stream...>`` -> ``(rig, stream)``; None for keys outside ``hil/``."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != KEY_ROOT or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]


def fallback_entity_path(stream: str, field: str) -> str:
    """Entity path for a field of a stream the registry does not know."""
    known = STREAMS.get(stream)
    root = known.entity_root if known is not None else f"/other/{stream}"
    return f"{root}/{field}"


def all_entity_paths() -> list[str]:
    """Every entity path the registry names (fields, derived series, reference lines)."""
    paths: list[str] = []
    for s in STREAMS.values():
        paths.extend(f.entity_path for f in s.fields)
        paths.extend(d.entity_path for d in s.derived)
    paths.extend([RECORDER_EVENTS_PATH, STATUS_LOG_PATH, CS_BOUNDARY_PATH, MIN_CELL_VOLTAGE_LIMIT_PATH])
    return sorted(set(paths))
