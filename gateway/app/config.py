"""Every setting of the app, from four sources, with where each value came from.

Sections: the vehicle's (``vehicle``, ``motors``, ``battery``, ``apu``, ``fuel``, ``charger``:
vehicle/params.py), ``ems`` (gateway/ems/config.py), ``dp`` (gateway/simulator/dp_model.py),
``gateway`` (gateway/core.py), ``mode`` (gateway/mode.py), ``telemetry``
(runtime/telemetry/settings.py) and ``recorder`` (dashboards/recorder_settings.py). Each
field's unit, range and meaning sit on the field itself (``runtime.config.setting``).

Precedence, highest first:

1. ``--set section.key=value`` and the flags that name one setting (:data:`FLAGS`: ``--strategy
   X`` is ``--set ems.strategy=X``, ``--connect E`` is ``--set telemetry.connect=E``, and
   ``hil record``'s own flags); a flag and a ``--set`` of the same key that disagree are an error;
2. environment ``HIL_<SECTION>__<KEY>`` (e.g. ``HIL_EMS__SOCL_FRAC=0.36``);
3. ``--config FILE.toml`` (repeatable, later files win; partial files override only what
   they write);
4. shipped defaults: the vehicle file (``--vehicle FILE`` or vehicle/lotus_414e.toml) for the
   vehicle's sections, the records' defaults for the others. Two defaults are zenoh's and the
   rig's own variables, below every layer here: an empty ``telemetry.rig`` is ``$HIL_RIG`` or
   ``rig-<user>``, an empty ``telemetry.zenoh_config`` is ``$ZENOH_CONFIG``.

No setting can switch zenoh multicast scouting on: any ``*multicast*``/``*scouting*`` key is
rejected by name, and a multicast endpoint fails the endpoint check.

Errors name the source that set the bad value: ``my.toml:12``, ``HIL_EMS__SOCL_FRAC``,
``--set vehicle.foo``. ``hil config show`` prints the result; ``hil config default`` a
complete file to edit.

The bus map (``[bus_map]``, runtime/busmap_file.py) is one unit, not key by key: the last
``--config`` file holding a ``[bus_map]`` table sets it, ``--bus-map FILE`` beats them, and
without either the gateway runs on our own DBC's map (``hil bus-map show`` prints it).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from dashboards.recorder_settings import RecorderConfigError, RecorderSettings
from dbc.busmap import BusMap
from gateway.config import GatewayConfig
from gateway.ems.config import EmsConfig, make_ems_config
from gateway.mode import ModeConfig
from gateway.simulator.dp_model import DpConfig, make_dp_config
from runtime.busmap_file import SECTION as BUS_MAP_SECTION
from runtime.busmap_file import bus_map_from_table, read_bus_map
from runtime.config import (
    ConfigError,
    env_assignments,
    parse_assignment,
    read_toml,
    setting_fields,
    spec_of,
)
from runtime.config import build as build_record
from runtime.telemetry.settings import TelemetrySectionError, TelemetrySettings, default_rig
from vehicle.params import DEFAULT_VEHICLE_TOML, PLANT_SECTIONS, PlantParams, plant_params_from_dict

APP_SECTIONS: dict[str, type] = {"ems": EmsConfig, "dp": DpConfig, "gateway": GatewayConfig, "mode": ModeConfig,
                                  "telemetry": TelemetrySettings, "recorder": RecorderSettings}
SECTIONS: dict[str, type] = {**PLANT_SECTIONS, **APP_SECTIONS}
DEFAULT = "default"
# Flags that are one setting each: (argparse dest, flag, section, key). None or an empty list:
# the flag was not given. hil record's flags are its own (dashboards/record_cli.py).
FLAGS: tuple[tuple[str, str, str, str], ...] = (
    ("rig", "--rig", "telemetry", "rig"),
    ("telemetry", "--telemetry", "telemetry", "publish"),
    ("zenoh_config", "--zenoh-config", "telemetry", "zenoh_config"),
    ("zenoh_mode", "--zenoh-mode", "telemetry", "zenoh_mode"),
    ("connect", "--connect", "telemetry", "connect"),
    ("listen", "--listen", "telemetry", "listen"),
)
Flag = tuple[str, str, Any, str]  # (section, key, value, the flag that set it)


@dataclass
class Layers:
    """Raw values per section and the origin of each ``section.key`` (highest source wins)."""

    values: dict[str, dict[str, Any]] = field(default_factory=dict)
    origins: dict[str, str] = field(default_factory=dict)
    vehicle_file: Path = DEFAULT_VEHICLE_TOML
    bus_map: BusMap | None = None  # None: our own DBC's map

    def put(self, section: str, key: str, value: Any, origin: str) -> None:
        if section == "ems" and key.startswith("dp_"):  # the older spelling of [dp]
            section, key = "dp", key[3:]
        if section == BUS_MAP_SECTION:
            raise ConfigError(f"{origin}: the bus map is set whole, by --bus-map FILE or a [bus_map] table "
                              "in a --config file, not key by key")
        if section not in SECTIONS:
            raise ConfigError(f"{origin}: unknown section [{section}] (sections: {', '.join(SECTIONS)})")
        if "multicast" in key or "scouting" in key:  # policy: NOTES.md section 4
            label = origin if origin.endswith(f"{section}.{key}") else f"{origin}: {section}.{key}"
            raise ConfigError(f"{label}: zenoh multicast scouting is always off on these "
                              "rigs and no setting can switch it on; reach other hosts with telemetry.connect")
        self.values.setdefault(section, {})[key] = value
        self.origins[f"{section}.{key}"] = origin

    def origin(self, section: str, key: str) -> str:
        return self.origins.get(f"{section}.{key}", DEFAULT)

    def section_origins(self, section: str) -> dict[str, str]:
        prefix = section + "."
        return {k[len(prefix):]: v for k, v in self.origins.items() if k.startswith(prefix)}


@dataclass(frozen=True)
class Resolved:
    layers: Layers
    plant: PlantParams
    ems: EmsConfig
    dp: DpConfig
    gateway: GatewayConfig
    bus_map: BusMap | None = None
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)

    def rows(self) -> list[tuple[str, Any, str, str]]:
        """(section.key, value, origin, unit and range) for every setting, in section order."""
        records: dict[str, Any] = {name: getattr(self.plant, name) for name in PLANT_SECTIONS}
        records.update(ems=self.ems, dp=self.dp, gateway=self.gateway, mode=self.gateway.mode,
                       telemetry=self.telemetry, recorder=self.recorder)
        out = []
        for section, record in records.items():
            for f in setting_fields(type(record)):
                out.append((f"{section}.{f.name}", getattr(record, f.name),
                            self.layers.origin(section, f.name), spec_of(f).describe()))
        return out


def layer(*, vehicle: str | Path | None = None, config_files: Sequence[str | Path] = (),
          environ: Mapping[str, str] | None = None, sets: Sequence[str] = (),
          strategy: str | None = None, bus_map: str | Path | None = None,
          flags: Sequence[Flag] = ()) -> Layers:
    """The sources in precedence; ``strategy`` is the ``--strategy`` flag, ``flags`` the others
    that name one setting each (:func:`flags_of`)."""
    layers = Layers(vehicle_file=Path(vehicle) if vehicle is not None else DEFAULT_VEHICLE_TOML)
    raw, lines = read_toml(layers.vehicle_file, "vehicle file")
    for section, table in raw.items():
        if section not in PLANT_SECTIONS or not isinstance(table, dict):
            raise ConfigError(f"{layers.vehicle_file}: [{section}] is not a vehicle section (vehicle "
                              f"sections: {', '.join(PLANT_SECTIONS)}); other settings go in a --config file")
        for key, value in table.items():
            layers.put(section, key, value, f"{layers.vehicle_file}:{lines.get(f'{section}.{key}', '?')}")
    for path in config_files:
        data, lines = read_toml(path)
        for section, table in data.items():
            if not isinstance(table, dict):
                raise ConfigError(f"{path}: {section} = ... must be inside a [section] table")
            if section == BUS_MAP_SECTION:
                layers.bus_map = bus_map_from_table(table, lines, Path(path))
                continue
            for key, value in table.items():
                layers.put(section, key, value, f"{path}:{lines.get(f'{section}.{key}', '?')}")
    for variable, section, key, value in env_assignments(os.environ if environ is None else environ):
        layers.put(section, key, value, variable)
    for text in sets:
        section, key, value = parse_assignment(text)
        layers.put(section, key, value, f"--set {section}.{key}")
    if strategy is not None:
        flags = [("ems", "strategy", strategy, "--strategy"), *flags]
    for section, key, value, flag in flags:
        given = layers.origins.get(f"{section}.{key}", "")
        if given.startswith("--set") and not _same(layers.values[section][key], value):
            shown = " ".join(value) if isinstance(value, list | tuple) else value
            raise ConfigError(f"{flag} {shown} and {given}={layers.values[section][key]} disagree")
        layers.put(section, key, value, flag)
    if bus_map is not None:
        layers.bus_map = read_bus_map(bus_map)
    return layers


def _same(set_value: Any, flag_value: Any) -> bool:
    if isinstance(flag_value, tuple):  # --set telemetry.connect=E (one string) is the list [E]
        set_value = tuple(set_value) if isinstance(set_value, list | tuple) else (set_value,)
    return bool(set_value == flag_value)


def plant_of(layers: Layers) -> PlantParams:
    return plant_params_from_dict(layers.values, str(layers.vehicle_file),
                                  {k: v for k, v in layers.origins.items() if k.split(".")[0] in PLANT_SECTIONS})


def ems_of(layers: Layers) -> EmsConfig:
    return make_ems_config(layers.section_origins("ems"), **layers.values.get("ems", {}))


def dp_of(layers: Layers) -> DpConfig:
    return make_dp_config(layers.section_origins("dp"), **layers.values.get("dp", {}))


def gateway_of(layers: Layers) -> GatewayConfig:
    mode = build_record(ModeConfig, "mode", layers.values.get("mode", {}), layers.section_origins("mode"))
    return build_record(GatewayConfig, "gateway", layers.values.get("gateway", {}),
                        layers.section_origins("gateway"), mode=mode)


def telemetry_of(layers: Layers, environ: Mapping[str, str] | None = None) -> TelemetrySettings:
    """``[telemetry]``; an empty rig becomes the default one ($HIL_RIG or rig-<user>), and
    ``hil config show`` says which."""
    record = build_record(TelemetrySettings, "telemetry", layers.values.get("telemetry", {}),
                          layers.section_origins("telemetry"), error=TelemetrySectionError)
    if record.rig:
        return record
    env = os.environ if environ is None else environ
    if "telemetry.rig" not in layers.origins:
        layers.origins["telemetry.rig"] = "default ($HIL_RIG)" if env.get("HIL_RIG") else "default (rig-<user>)"
    return replace(record, rig=default_rig(env))


def recorder_of(layers: Layers) -> RecorderSettings:
    return build_record(RecorderSettings, "recorder", layers.values.get("recorder", {}),
                        layers.section_origins("recorder"), error=RecorderConfigError)


def resolve(layers: Layers) -> Resolved:
    return Resolved(layers, plant_of(layers), ems_of(layers), dp_of(layers), gateway_of(layers), layers.bus_map,
                    telemetry_of(layers), recorder_of(layers))


def flags_of(args: Any) -> list[Flag]:
    """The :data:`FLAGS` given on ``args``'s command line, as (section, key, value, flag)."""
    out: list[Flag] = []
    for dest, flag, section, key in FLAGS:
        value = getattr(args, dest, None)
        if value is None or (isinstance(value, list) and not value):
            continue
        out.append((section, key, tuple(value) if isinstance(value, list) else value, flag))
    return out


def from_args(args: Any, *, strategy: str | None = None) -> Resolved:
    """The settings a command runs with: ``--vehicle``, ``--config``, environment, ``--set``
    and the flags of :data:`FLAGS`."""
    return resolve(layer(vehicle=getattr(args, "vehicle", None), config_files=getattr(args, "config", None) or (),
                         sets=getattr(args, "set", None) or (), strategy=strategy,
                         bus_map=getattr(args, "bus_map", None), flags=flags_of(args)))


def record_settings(config_files: Sequence[str], sets: Sequence[str], flags: Sequence[Flag],
                    environ: Mapping[str, str] | None = None) -> tuple[TelemetrySettings, RecorderSettings]:
    """``hil record``'s two sections from every source (dashboards/record_cli.py calls this
    through ``hil``; the other sections of a shared file are read but not built)."""
    layers = layer(config_files=config_files, environ=environ, sets=sets, flags=flags)
    return telemetry_of(layers, environ), recorder_of(layers)


def default_file() -> str:
    """A complete config file: the shipped vehicle file, then every other section's defaults,
    each key with its unit, range and meaning as a comment."""
    lines = [
        "# hil config: every setting with its shipped default (hil config default > my.toml).",
        "# Precedence: --set > HIL_<SECTION>__<KEY> environment > --config FILE > these defaults.",
        "# Keep only the keys you change: a partial file overrides just what it writes.",
        "",
        DEFAULT_VEHICLE_TOML.read_text().rstrip(),
    ]
    for section, cls in APP_SECTIONS.items():
        record = cls()
        lines += ["", f"[{section}]"]
        for f in setting_fields(cls):
            spec = spec_of(f)
            note = "; ".join(x for x in (spec.describe(), spec.doc) if x)
            if note:
                lines.append(f"# {note}")
            lines.append(f"{f.name} = {toml_value(getattr(record, f.name))}")
    return "\n".join(lines) + "\n"


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)
