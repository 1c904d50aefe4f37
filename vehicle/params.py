"""Plant parameters: load the vehicle TOML, validate it, and pack it for the compiled step.

Units are SI unless the name says otherwise (``_kw``, ``_rpm``, ``_ah``, ``_l``). Every
value's source lives next to it in the TOML file (``lotus_414e.toml``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from runtime.config import ConfigError, build, parse_assignment, read_toml, setting
from vehicle.ageing import (
    KELVIN,
    calendar_fade_after,
    calendar_stress,
    cycle_fade_after,
    cycle_stress,
)
from vehicle.apu import ApuLocus, idle_fuel_power_w, optimal_locus

DEFAULT_VEHICLE_TOML = Path(__file__).with_name("lotus_414e.toml")

# Uniform grids used by the compiled step for O(1) table look-ups.
SOC_GRID_POINTS = 101
APU_GRID_STEP_W = 250.0


@dataclass(frozen=True)
class VehicleParams:
    test_mass_kg: float = setting(lo=300.0, hi=5000.0, unit='kg')
    rotating_mass_factor: float = setting(lo=1.0, hi=1.3)
    drag_coefficient: float = setting(lo=0.1, hi=1.5)
    frontal_area_m2: float = setting(lo=0.5, hi=10.0, unit='m²')
    air_density_kg_m3: float = setting(lo=0.8, hi=1.5, unit='kg/m³')
    rolling_resistance_coeff: float = setting(lo=0.0, hi=0.05)
    gravity_m_s2: float = setting(lo=9.7, hi=9.9, unit='m/s²')
    aux_power_w: float = setting(lo=0.0, hi=20000.0, unit='W')


@dataclass(frozen=True)
class MotorParams:
    count: int = setting(lo=1, hi=4)
    max_power_each_w: float = setting(lo=1000.0, hi=1000000.0, unit='W')
    inverter_efficiency: float = setting(lo=0.5, hi=1.0)
    motor_efficiency: float = setting(lo=0.5, hi=1.0)
    regen_share: float = setting(lo=0.0, hi=1.0)
    regen_max_power_w: float = setting(lo=0.0, hi=1000000.0, unit='W')
    regen_min_speed_mps: float = setting(lo=0.0, hi=10.0, unit='m/s')


@dataclass(frozen=True)
class BatteryParams:
    cells_series: int = setting(lo=1, hi=400)
    cells_parallel: int = setting(lo=1, hi=100)
    cell_capacity_ah: float = setting(lo=0.1, hi=500.0, unit='Ah')
    cell_voltage_min_v: float = setting(lo=1.5, hi=3.0, unit='V')
    cell_voltage_max_v: float = setting(lo=3.0, hi=4.5, unit='V')
    cell_current_discharge_max_a: float = setting(lo=0.1, hi=2000.0, unit='A')
    cell_current_charge_max_a: float = setting(lo=0.1, hi=2000.0, unit='A')
    pack_power_max_w: float = setting(lo=1000.0, hi=2000000.0, unit='W')
    soc_breakpoints_frac: tuple[float, ...] = setting(unit='fraction')
    cell_ocv_v: tuple[float, ...] = setting(unit='V')
    cell_r_discharge_ohm: tuple[float, ...] = setting(unit='Ω')
    cell_r_charge_ohm: tuple[float, ...] = setting(unit='Ω')
    cell_rc_resistance_ohm: float = setting(lo=0.0, hi=1.0, unit='Ω')
    rc_time_constant_s: float = setting(lo=0.1, hi=10000.0, unit='s')
    cell_voltage_spread_v: float = setting(lo=0.0, hi=0.5, unit='V')

    @property
    def capacity_as(self) -> float:
        """Pack charge capacity in ampere-seconds."""
        return self.cell_capacity_ah * self.cells_parallel * 3600.0

    @property
    def pack_resistance_factor(self) -> float:
        """Pack resistance = cell resistance * series / parallel."""
        return self.cells_series / self.cells_parallel


@dataclass(frozen=True)
class ApuParams:
    max_power_w: float = setting(lo=1000.0, hi=500000.0, unit='W')
    min_power_w: float = setting(lo=0.0, hi=100000.0, unit='W')
    displacement_m3: float = setting(lo=0.0001, hi=0.02, unit='m³')
    torque_curve_rpm: tuple[float, ...] = setting(unit='rpm')
    torque_curve_nm: tuple[float, ...] = setting(unit='N·m')
    indicated_eff_a: float = setting(lo=0.1, hi=0.6)
    indicated_eff_b: float = setting(lo=0.0, hi=0.3)
    fmep_c0_bar: float = setting(lo=0.0, hi=5.0, unit='bar')
    fmep_c1_bar: float = setting(lo=0.0, hi=5.0, unit='bar')
    fmep_c2_bar: float = setting(lo=0.0, hi=5.0, unit='bar')
    fmep_scale: float = setting(lo=0.1, hi=3.0)
    gen_copper_loss_w_per_nm2: float = setting(lo=0.0, hi=10.0, unit='W/(N·m)²')
    gen_iron_loss_at_3500rpm_w: float = setting(lo=0.0, hi=20000.0, unit='W')
    inverter_efficiency: float = setting(lo=0.5, hi=1.0)
    time_constant_s: float = setting(lo=0.01, hi=60.0, unit='s')
    slew_limit_w_per_s: float = setting(lo=100.0, hi=10000000.0, unit='W/s')
    start_time_s: float = setting(lo=0.0, hi=60.0, unit='s')
    transient_k_per_w_per_s: float = setting(lo=0.0, hi=0.001, unit='1/(W/s)')
    crank_power_w: float = setting(lo=0.0, hi=50000.0, unit='W')
    start_fuel_idle_equivalent_s: float = setting(lo=0.0, hi=120.0, unit='s')


@dataclass(frozen=True)
class FuelParams:
    lower_heating_value_j_per_kg: float = setting(lo=10000000.0, hi=150000000.0, unit='J/kg')
    tank_volume_l: float = setting(lo=0.1, hi=500.0, unit='L')
    density_kg_per_l: float = setting(lo=0.5, hi=1.0, unit='kg/L')
    co2_kg_per_kg: float = setting(lo=0.0, hi=5.0, unit='kg/kg')

    @property
    def tank_mass_kg(self) -> float:
        return self.tank_volume_l * self.density_kg_per_l


@dataclass(frozen=True)
class ChargerParams:
    max_power_w: float = setting(lo=0.0, hi=400000.0, unit='W')
    efficiency: float = setting(lo=0.5, hi=1.0)


@dataclass(frozen=True)
class AgeingParams:
    """Battery ageing and the lumped cell thermal state (issue 15; vehicle/ageing.py).

    They observe the pack and never feed back into it during a run (resistance and capacity
    stay the battery section's), so every other result is unchanged by them.
    """

    # Defaults = the shipped lotus_414e.toml (sources there), so a vehicle file written before
    # issue 15 (e.g. docker/config/vehicle.toml) still loads without an [ageing] section.
    ambient_temp_c: float = setting(25.0, lo=-40.0, hi=60.0, unit='°C')
    cell_mass_kg: float = setting(0.076, lo=0.001, hi=10.0, unit='kg')
    cell_heat_capacity_j_per_kg_k: float = setting(1100.0, lo=100.0, hi=5000.0, unit='J/(kg·K)')
    cell_cooling_w_per_k: float = setting(0.1, lo=0.001, hi=100.0, unit='W/K')
    initial_cell_ah_throughput: float = setting(3000.0, lo=0.0, hi=1.0e6, unit='Ah')
    history_c_rate: float = setting(1.0, lo=0.0, hi=20.0, unit='1/h')
    initial_calendar_age_days: float = setting(1095.0, lo=0.0, hi=36500.0, unit='d')

    @property
    def ambient_k(self) -> float:
        return self.ambient_temp_c + KELVIN

    @property
    def initial_cycle_fade_pct(self) -> float:
        """Cycle fade of the pack's history: its throughput at ``history_c_rate`` and ambient."""
        stress = cycle_stress(self.history_c_rate, self.ambient_k)
        return float(cycle_fade_after(0.0, stress, self.initial_cell_ah_throughput))

    @property
    def initial_calendar_fade_pct(self) -> float:
        """Calendar fade of the pack's age, stored at ambient and 50 % SoC."""
        stress = calendar_stress(self.ambient_k, 0.5)
        return float(calendar_fade_after(0.0, stress, self.initial_calendar_age_days * 86400.0))


@dataclass(frozen=True)
class PlantParams:
    vehicle: VehicleParams
    motors: MotorParams
    battery: BatteryParams
    apu: ApuParams
    fuel: FuelParams
    charger: ChargerParams
    ageing: AgeingParams
    source: str = "defaults"
    locus: ApuLocus = field(default=None, compare=False, repr=False)  # type: ignore[assignment]

    @property
    def start_fuel_kg(self) -> float:
        """Enrichment fuel of one warm start: ``start_fuel_idle_equivalent_s`` of the engine
        model's no-load fuel flow at its lowest speed (vehicle/apu.py), in kg."""
        fuel_w = idle_fuel_power_w(self.apu)
        return self.apu.start_fuel_idle_equivalent_s * fuel_w / self.fuel.lower_heating_value_j_per_kg

    def as_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for f in fields(self):
            if f.name in ("source", "locus"):
                continue
            section = getattr(self, f.name)
            out[f.name] = {sf.name: getattr(section, sf.name) for sf in fields(section)}
        return out


PLANT_SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "motors": MotorParams,
    "battery": BatteryParams,
    "apu": ApuParams,
    "fuel": FuelParams,
    "charger": ChargerParams,
    "ageing": AgeingParams,
}
OPTIONAL_SECTIONS = ("ageing",)  # every key has a default


def load_plant_params(
    path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> PlantParams:
    """Load and validate a vehicle TOML; ``overrides`` are ``section.key=value`` strings.

    The app's config system (``gateway/app/config.py``) layers files, environment and
    ``--set`` on top of this file and calls :func:`plant_params_from_dict` with the origin of
    every value; this shortcut serves tests, benchmarks and the simulator's own scripts.
    """
    file_path = Path(path) if path is not None else DEFAULT_VEHICLE_TOML
    raw, lines = read_toml(file_path, "vehicle file")
    origins = {key: f"{file_path}:{line}" for key, line in lines.items()}
    for text in overrides:
        section, key, value = parse_assignment(text)
        if section not in PLANT_SECTIONS:
            raise ConfigError(f"--set {section}.{key}: unknown section {section!r} (allowed: {', '.join(PLANT_SECTIONS)})")
        raw.setdefault(section, {})[key] = value
        origins[f"{section}.{key}"] = f"--set {section}.{key}"
    return plant_params_from_dict(raw, str(file_path), origins)


def plant_params_from_dict(raw: Mapping[str, Any], source: str,
                           origins: Mapping[str, str] | None = None) -> PlantParams:
    """Validated parameters from ``{section: {key: value}}``; ``origins`` maps ``section.key``
    to where the value was set (errors name it), else every error names ``source``."""
    built: dict[str, Any] = {}
    for section, cls in PLANT_SECTIONS.items():
        table = raw.get(section)
        if table is None and section in OPTIONAL_SECTIONS:
            table = {}
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: missing section [{section}]")
        given = origins or {}
        keys = set(table) | {f.name for f in fields(cls)}
        built[section] = build(cls, section, table, {k: given.get(f"{section}.{k}", source) for k in keys})
    _check_tables(built["battery"], built["apu"], source)
    params = PlantParams(**built, source=source)
    return replace(params, locus=optimal_locus(params.apu, APU_GRID_STEP_W))


def _check_tables(bat: BatteryParams, apu: ApuParams, source: str) -> None:
    soc = np.asarray(bat.soc_breakpoints_frac)
    if soc[0] != 0.0 or soc[-1] != 1.0 or np.any(np.diff(soc) <= 0):
        raise ConfigError(f"{source}: battery.soc_breakpoints_frac must rise strictly from 0.0 to 1.0")
    for name in ("cell_ocv_v", "cell_r_discharge_ohm", "cell_r_charge_ohm"):
        table = getattr(bat, name)
        if len(table) != len(soc):
            raise ConfigError(
                f"{source}: battery.{name} has {len(table)} entries, soc_breakpoints_frac has {len(soc)}"
            )
        if min(table) <= 0.0:
            raise ConfigError(f"{source}: battery.{name} entries must be > 0")
    if np.any(np.diff(bat.cell_ocv_v) < 0):
        raise ConfigError(f"{source}: battery.cell_ocv_v must not fall as SoC rises")
    if bat.cell_voltage_min_v >= bat.cell_voltage_max_v:
        raise ConfigError(f"{source}: battery.cell_voltage_min_v must be below cell_voltage_max_v")
    if len(apu.torque_curve_rpm) != len(apu.torque_curve_nm) or np.any(np.diff(apu.torque_curve_rpm) <= 0):
        raise ConfigError(f"{source}: apu.torque_curve_rpm must rise strictly and match torque_curve_nm")
    if apu.min_power_w >= apu.max_power_w:
        raise ConfigError(f"{source}: apu.min_power_w must be below apu.max_power_w")


def soc_grid() -> np.ndarray:
    return np.linspace(0.0, 1.0, SOC_GRID_POINTS)


def pack_tables(bat: BatteryParams) -> dict[str, np.ndarray]:
    """Pack-level OCV and resistances on the uniform SoC grid (linear interpolation)."""
    grid = soc_grid()
    soc = np.asarray(bat.soc_breakpoints_frac)
    k = bat.pack_resistance_factor
    return {
        "ocv_pack_v": np.interp(grid, soc, bat.cell_ocv_v) * bat.cells_series,
        "r_dis_pack_ohm": np.interp(grid, soc, bat.cell_r_discharge_ohm) * k,
        "r_chg_pack_ohm": np.interp(grid, soc, bat.cell_r_charge_ohm) * k,
    }


def pack_energy_j(bat: BatteryParams) -> float:
    """Stored energy from 0 to 100 % SoC: capacity times the integral of OCV over SoC."""
    grid = soc_grid()
    ocv = pack_tables(bat)["ocv_pack_v"]
    return float(bat.capacity_as * np.trapezoid(ocv, grid))
