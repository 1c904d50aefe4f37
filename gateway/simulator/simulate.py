"""Offline simulator shell: set up cycle, plant and EMS, run the compiled loop, summarise.

Modes (paper section 5): ``aer`` repeats the cycle from 100 % SoC until the battery reaches
the 40 % CS boundary and reports that distance as the electric range; ``cs`` starts at 40 %
and runs until the 30 L tank is empty. Units: SI inside; the summary names its units.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gateway.ems.config import EmsConfig, build_ems_params, new_ems_state
from gateway.ems.equations import ems_init
from gateway.simulator import RANGE_TESTS
from gateway.simulator.loop import (
    STOP_FUEL,
    STOP_NONE,
    STOP_SOC,
    STOP_STEPS,
    TRACE_COLUMNS,
    run_chunk,
)
from gateway.simulator.soc_correction import corrected_co2_g_per_km
from plant_emulator.cycles import DriveCycle, resample_speed_mps
from plant_emulator.model.plant_step import PLANT_STATE_DTYPE, make_plant_params, plant_init
from vehicle.params import PlantParams

CHUNK_STEPS = 50_000
TRACE_EVERY_STEPS = 10  # 1 s rows at 10 Hz


@dataclass
class SimResult:
    summary: dict[str, Any]
    trace: dict[str, np.ndarray] = field(repr=False)
    plant_state: np.ndarray = field(repr=False)


def run_simulation(
    cycle: DriveCycle,
    plant: PlantParams,
    ems: EmsConfig,
    mode: str,
    *,
    soc_start_frac: float | None = None,
    max_steps: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Run one simulation; ``progress(done_steps, expected_steps)`` is called per chunk."""
    if mode not in RANGE_TESTS:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(RANGE_TESTS)}")
    dt_s = ems.dt_s
    soc0 = soc_start_frac if soc_start_frac is not None else (1.0 if mode == "aer" else ems.cs_entry_soc_frac)
    profile, pl_pr, pl_st = new_plant_run(cycle, plant, dt_s, soc0)
    em_pr = build_ems_params(ems, plant)
    em_st = new_ems_state()
    ems_init(em_st, em_pr, soc0)
    stop_soc = ems.cs_entry_soc_frac if mode == "aer" else -1.0
    stop_fuel = plant.fuel.tank_mass_kg if mode == "cs" else -1.0
    expected = expected_steps(cycle, plant, mode, dt_s)
    limit = max_steps if max_steps is not None else max(20 * expected, 2_000_000)
    trace, trace_row = new_trace(limit)
    t0 = time.perf_counter()
    code = STOP_NONE
    done = 0
    while code == STOP_NONE:
        n = min(CHUNK_STEPS, limit - done)
        if n <= 0:
            code = STOP_STEPS
            break
        code = run_chunk(em_st, em_pr, pl_st, pl_pr, profile, n, stop_soc, stop_fuel, trace,
                         TRACE_EVERY_STEPS, trace_row)
        done = int(pl_st[0]["step"])
        if progress is not None:
            progress(done, max(expected, done))
    wall_s = time.perf_counter() - t0
    rows = int(trace_row[0])
    tr = {name: trace[:rows, i].copy() for i, name in enumerate(TRACE_COLUMNS)}
    summary = summarise(cycle, plant, ems, mode, pl_st[0], soc0, code, wall_s)
    summary.update(ems_means(ems, em_st[0]))
    return SimResult(summary, tr, pl_st)


def ems_means(ems: EmsConfig, e: Any) -> dict[str, Any]:
    """The EMS's own trip mean of the APU's specific cost at the end of the run, in
    physical units (g of fuel per kWh of DC output; docs/EMS.md, eq. 2)."""
    return {"ems_mean_apu_specific_cost_g_per_kwh": float(e["out_s_apu"]) * 3.6e9}


def new_plant_run(cycle: DriveCycle, plant: PlantParams, dt_s: float,
                  soc0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speed profile at dt_s, plant parameter record, initialised plant state) for a run."""
    profile = np.ascontiguousarray(resample_speed_mps(cycle, dt_s), dtype=np.float64)
    if profile.shape[0] < 3:
        raise ValueError(f"cycle {cycle.name!r} is shorter than two EMS ticks")
    pl_pr = make_plant_params(plant)
    pl_st = np.zeros(1, PLANT_STATE_DTYPE)
    plant_init(pl_st, pl_pr, soc0, float(profile[0]))
    return profile, pl_pr, pl_st


def new_trace(limit_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Trace buffer for ``limit_steps`` (one row per TRACE_EVERY_STEPS) and its row counter."""
    return np.zeros((limit_steps // TRACE_EVERY_STEPS + 2, len(TRACE_COLUMNS))), np.zeros(1, dtype=np.int64)


def expected_steps(cycle: DriveCycle, plant: PlantParams, mode: str, dt_s: float) -> int:
    """Rough step count for the progress bar (not used for any result)."""
    km_per_cycle = max(cycle.distance_m / 1000.0, 1e-3)
    steps_per_cycle = cycle.duration_s / dt_s
    km = 55.0 if mode == "aer" else 520.0
    return int(km / km_per_cycle * steps_per_cycle)


def summarise(cycle: DriveCycle, plant: PlantParams, ems: EmsConfig, mode: str, s: Any,
              soc0: float, code: int, wall_s: float) -> dict[str, Any]:
    distance_km = float(s["distance_m"]) / 1000.0
    fuel_kg = float(s["fuel_used_kg"])
    fuel_l = fuel_kg / plant.fuel.density_kg_per_l
    co2_g = fuel_kg * plant.fuel.co2_kg_per_kg * 1000.0
    steps = int(s["step"])
    e_fuel = float(s["e_fuel_j"])
    reason = {STOP_SOC: "soc_boundary", STOP_FUEL: "tank_empty", STOP_STEPS: "step_limit"}.get(code, "none")
    start_fuel_kg = float(s["start_fuel_kg"])
    e_apu_dc = float(s["e_apu_dc_j"])
    out = {
        "cycle": cycle.name,
        "strategy": ems.strategy,
        "mode": mode,
        "stop_reason": reason,
        "distance_km": distance_km,
        "fuel_kg": fuel_kg,
        "fuel_l": fuel_l,
        "co2_g_per_km": co2_g / distance_km if distance_km > 0 else 0.0,
        "co2_soc_corrected_g_per_km": 0.0,  # filled below (soc_correction.py)
        "aer_km": distance_km if mode == "aer" and code == STOP_SOC else None,
        "soc_start": soc0,
        "soc_end": float(s["soc_frac"]),
        "soc_min": float(s["soc_min"]),
        "soc_max": float(s["soc_max"]),
        "min_cell_voltage_v": float(s["min_cell_v_seen"]),
        "voltage_violations": int(s["low_voltage_steps"]),
        "apu_starts": int(s["apu_starts"]),
        "start_fuel_kg": start_fuel_kg,
        "crank_energy_kwh": float(s["e_crank_j"]) / 3.6e6,
        "apu_on_fraction": int(s["apu_on_steps"]) / steps if steps else 0.0,
        "mean_apu_efficiency": e_apu_dc / e_fuel if e_fuel > 0 else 0.0,
        # fuel per kWh of APU DC output, running fuel only (start enrichment excluded)
        "apu_specific_fuel_g_per_kwh": (fuel_kg - start_fuel_kg) * 3.6e9 / e_apu_dc if e_apu_dc > 0 else 0.0,
        "unmet_traction_kwh": float(s["e_unmet_j"]) / 3.6e6,
        "sim_time_s": float(s["t_s"]),
        "steps": steps,
        "wall_s": wall_s,
        "steps_per_s": steps / wall_s if wall_s > 0 else 0.0,
    }
    out["co2_soc_corrected_g_per_km"] = corrected_co2_g_per_km(plant, out) if mode == "cs" else None
    out.update(ageing_fields(plant, s, distance_km))
    return out


def ageing_fields(plant: PlantParams, s: Any, distance_km: float) -> dict[str, Any]:
    """Battery wear of the run (docs/PLANT.md): per-cell throughput, its charging C-rate, the
    capacity fade the run caused (cycle + calendar, from the pack's history) and per 1000 km."""
    ah = float(s["cell_ah"])
    ah_chg = float(s["cell_ah_charge"])
    cycle = float(s["cycle_fade_pct"]) - plant.ageing.initial_cycle_fade_pct
    fade = cycle + float(s["calendar_fade_pct"]) - plant.ageing.initial_calendar_fade_pct
    per_km = 1000.0 / distance_km if distance_km > 0 else 0.0
    return {
        "cell_ah_throughput": ah,
        "cell_ah_per_100_km": ah * per_km / 10.0,
        "mean_charge_c_rate": float(s["cell_c_rate_ah_charge"]) / ah_chg if ah_chg > 0 else 0.0,
        "capacity_fade_pct": fade,
        "cycle_fade_pct": cycle,
        "capacity_fade_pct_per_1000_km": fade * per_km,
        "cycle_fade_pct_per_1000_km": cycle * per_km,
        "cell_temperature_max_c": float(s["cell_temp_max_c"]),
        "soh_start_frac": 1.0 - (plant.ageing.initial_cycle_fade_pct + plant.ageing.initial_calendar_fade_pct) / 100.0,
        "soh_end_frac": float(s["soh_frac"]),
    }


def energy_balance(s: Any, e_bat_from_soc_j: float | None = None) -> dict[str, float]:
    """Sources and sinks of a finished run in J; ``residual_frac`` = imbalance / sources."""
    e_bat = float(s["e_bat_chem_j"]) if e_bat_from_soc_j is None else e_bat_from_soc_j
    sources = float(s["e_fuel_j"]) + e_bat + float(s["e_charger_j"]) + float(s["e_unmet_j"])
    apu_loss = float(s["e_fuel_j"]) - float(s["e_apu_dc_j"])
    sinks = (
        apu_loss + float(s["e_bat_loss_j"]) + float(s["e_drive_loss_j"]) + float(s["e_aux_j"])
        + float(s["e_brake_j"]) + float(s["e_aero_j"]) + float(s["e_roll_j"]) + float(s["e_kinetic_j"])
        + float(s["e_crank_j"])
    )
    gross = float(s["e_fuel_j"]) + abs(e_bat) + float(s["e_charger_j"])
    return {
        "sources_j": sources,
        "sinks_j": sinks,
        "residual_j": sources - sinks,
        "residual_frac": (sources - sinks) / gross if gross > 0 else 0.0,
    }
