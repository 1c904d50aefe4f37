"""Records of the compiled plant step: parameter and state layouts, and the packing of
validated ``PlantParams`` into the parameter record (plant_step.py reads both).

Units: SI (W, J, V, A, s, kg); SoC as a fraction.
"""

from __future__ import annotations

import numpy as np

from vehicle.params import (
    APU_GRID_STEP_W,
    SOC_GRID_POINTS,
    PlantParams,
    pack_tables,
)

_N_APU = 1024  # capacity of the APU table (filled up to apu_n)

PLANT_PARAMS_DTYPE = np.dtype(
    [
        ("mass_kg", "f8"), ("inertia_mass_kg", "f8"), ("drag_area_coeff", "f8"),
        ("roll_force_n", "f8"), ("aux_power_w", "f8"),
        ("traction_max_w", "f8"), ("chain_eff", "f8"), ("regen_share", "f8"),
        ("regen_max_w", "f8"), ("regen_min_speed_mps", "f8"),
        ("n_series", "f8"), ("capacity_as", "f8"), ("cell_v_min", "f8"), ("cell_v_max", "f8"),
        ("i_dis_max_a", "f8"), ("i_chg_max_a", "f8"), ("p_bat_max_w", "f8"),
        ("r1_pack_ohm", "f8"), ("tau_rc_s", "f8"), ("cell_spread_v", "f8"),
        ("ocv_pack_v", "f8", (SOC_GRID_POINTS,)), ("r_dis_pack_ohm", "f8", (SOC_GRID_POINTS,)),
        ("r_chg_pack_ohm", "f8", (SOC_GRID_POINTS,)),
        ("apu_max_w", "f8"), ("apu_min_w", "f8"), ("apu_tau_s", "f8"), ("apu_slew_w_s", "f8"),
        ("apu_start_s", "f8"), ("apu_k_per_w_s", "f8"), ("apu_step_w", "f8"), ("apu_n", "i8"),
        ("apu_crank_w", "f8"), ("apu_start_fuel_kg", "f8"),
        ("apu_eff", "f8", (_N_APU,)),
        ("q_f_j_kg", "f8"), ("tank_kg", "f8"), ("charger_max_w", "f8"),
        # ageing and thermal state (issue 15): observe only, never fed back into the pack
        ("n_cells", "f8"), ("n_parallel", "f8"), ("cell_capacity_ah", "f8"), ("ambient_k", "f8"),
        ("cell_heat_cap_j_k", "f8"), ("cell_cooling_w_k", "f8"),
        ("cycle_fade0_pct", "f8"), ("calendar_fade0_pct", "f8"),
    ]
)

PLANT_STATE_DTYPE = np.dtype(
    [
        ("t_s", "f8"), ("step", "i8"), ("speed_mps", "f8"), ("distance_m", "f8"),
        ("soc_frac", "f8"), ("v_rc_v", "f8"),
        ("apu_state", "i8"), ("apu_timer_s", "f8"), ("apu_power_w", "f8"), ("apu_starts", "i8"),
        ("apu_on_steps", "i8"), ("fuel_used_kg", "f8"),
        # engine starts: 1 while this step cranked, 1 from first fire until its fuel is booked
        ("apu_cranking", "i8"), ("apu_fired", "i8"), ("start_fuel_kg", "f8"),
        # measurements after the step (what the sensors report)
        ("pack_voltage_v", "f8"), ("pack_current_a", "f8"), ("min_cell_v", "f8"),
        ("max_cell_v", "f8"), ("apu_current_a", "f8"), ("traction_power_w", "f8"),
        ("charger_power_w", "f8"), ("discharge_limit_w", "f8"), ("charge_limit_w", "f8"),
        # energy accounts, J
        ("e_fuel_j", "f8"), ("e_apu_dc_j", "f8"), ("e_bat_chem_j", "f8"), ("e_bat_loss_j", "f8"),
        ("e_aero_j", "f8"), ("e_roll_j", "f8"), ("e_brake_j", "f8"), ("e_drive_loss_j", "f8"),
        ("e_aux_j", "f8"), ("e_charger_j", "f8"), ("e_unmet_j", "f8"), ("e_kinetic_j", "f8"),
        ("e_apu_curtailed_j", "f8"), ("e_crank_j", "f8"),
        # statistics
        ("soc_min", "f8"), ("soc_max", "f8"), ("min_cell_v_seen", "f8"), ("low_voltage_steps", "i8"),
        # ageing and thermal state (issue 15, ageing_thermal.py): cell temperature, this run's
        # cell throughput (and its charging part, with its Ah-weighted C-rate), fade in %
        ("cell_temp_c", "f8"), ("cell_temp_max_c", "f8"), ("cell_ah", "f8"),
        ("cell_ah_charge", "f8"), ("cell_c_rate_ah_charge", "f8"),
        ("cycle_fade_pct", "f8"), ("calendar_fade_pct", "f8"), ("soh_frac", "f8"),
    ]
)


def make_plant_params(p: PlantParams) -> np.ndarray:
    """Pack validated parameters into the record the compiled step reads."""
    rec = np.zeros(1, PLANT_PARAMS_DTYPE)
    r = rec[0]
    v, m, b, a = p.vehicle, p.motors, p.battery, p.apu
    r["mass_kg"] = v.test_mass_kg
    r["inertia_mass_kg"] = v.test_mass_kg * v.rotating_mass_factor
    r["drag_area_coeff"] = 0.5 * v.air_density_kg_m3 * v.drag_coefficient * v.frontal_area_m2
    r["roll_force_n"] = v.rolling_resistance_coeff * v.test_mass_kg * v.gravity_m_s2
    r["aux_power_w"] = v.aux_power_w
    r["traction_max_w"] = m.count * m.max_power_each_w
    r["chain_eff"] = m.inverter_efficiency * m.motor_efficiency
    r["regen_share"] = m.regen_share
    r["regen_max_w"] = m.regen_max_power_w
    r["regen_min_speed_mps"] = m.regen_min_speed_mps
    r["n_series"] = b.cells_series
    r["capacity_as"] = b.capacity_as
    r["cell_v_min"] = b.cell_voltage_min_v
    r["cell_v_max"] = b.cell_voltage_max_v
    r["i_dis_max_a"] = b.cell_current_discharge_max_a * b.cells_parallel
    r["i_chg_max_a"] = b.cell_current_charge_max_a * b.cells_parallel
    r["p_bat_max_w"] = b.pack_power_max_w
    r["r1_pack_ohm"] = b.cell_rc_resistance_ohm * b.pack_resistance_factor
    r["tau_rc_s"] = b.rc_time_constant_s
    r["cell_spread_v"] = b.cell_voltage_spread_v
    tables = pack_tables(b)
    r["ocv_pack_v"][:] = tables["ocv_pack_v"]
    r["r_dis_pack_ohm"][:] = tables["r_dis_pack_ohm"]
    r["r_chg_pack_ohm"][:] = tables["r_chg_pack_ohm"]
    r["apu_max_w"] = a.max_power_w
    r["apu_min_w"] = a.min_power_w
    r["apu_tau_s"] = a.time_constant_s
    r["apu_slew_w_s"] = a.slew_limit_w_per_s
    r["apu_start_s"] = a.start_time_s
    r["apu_k_per_w_s"] = a.transient_k_per_w_per_s
    r["apu_crank_w"] = a.crank_power_w
    r["apu_start_fuel_kg"] = p.start_fuel_kg
    locus = p.locus
    if len(locus.efficiency) > _N_APU:
        raise ValueError("APU table too long: raise _N_APU")
    r["apu_step_w"] = APU_GRID_STEP_W
    r["apu_n"] = len(locus.efficiency)
    eff = locus.efficiency.copy()
    eff[0] = eff[1]  # never divide by zero below the first grid power
    r["apu_eff"][: len(eff)] = eff
    r["q_f_j_kg"] = p.fuel.lower_heating_value_j_per_kg
    r["tank_kg"] = p.fuel.tank_mass_kg
    r["charger_max_w"] = p.charger.max_power_w
    g = p.ageing
    r["n_cells"] = b.cells_series * b.cells_parallel
    r["n_parallel"] = b.cells_parallel
    r["cell_capacity_ah"] = b.cell_capacity_ah
    r["ambient_k"] = g.ambient_k
    r["cell_heat_cap_j_k"] = g.cell_mass_kg * g.cell_heat_capacity_j_per_kg_k
    r["cell_cooling_w_k"] = g.cell_cooling_w_per_k
    r["cycle_fade0_pct"] = g.initial_cycle_fade_pct
    r["calendar_fade0_pct"] = g.initial_calendar_fade_pct
    return rec
