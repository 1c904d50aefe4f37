"""Compiled plant step: vehicle, two rear motors, LiFePO4 pack with one RC pair, and APU.

``plant_step(state, params, apu_demand_w, speed_next_mps, charger_power_w, dt_s)`` advances
one step of ``dt_s`` seconds; the vehicle follows the speed trace (a backward-facing model)
and the battery is the slack on the DC bus. Everything is in SI units (W, J, V, A, s, kg).
Sign conventions: battery current and power positive when discharging; APU power >= 0 into
the DC bus; traction electrical power negative while regenerating.

State and parameters are numpy records (one-element structured arrays, laid out in
plant_records.py) so the same compiled code serves the emulator (one step per call) and
the offline simulator (a compiled loop).
Energy accumulators in the state close the balance checked by tests/test_plant.py.
"""

from __future__ import annotations

import math

from numba import njit

from plant_emulator.model.ageing_thermal import ageing_init, ageing_step

# Re-exported: the emulator, the simulator and the DP import the records from here.
from plant_emulator.model.plant_records import PLANT_PARAMS_DTYPE as PLANT_PARAMS_DTYPE
from plant_emulator.model.plant_records import PLANT_STATE_DTYPE as PLANT_STATE_DTYPE
from plant_emulator.model.plant_records import make_plant_params as make_plant_params
from vehicle.lookup import soc_lookup

APU_OFF, APU_STARTING, APU_RUNNING = 0, 1, 2
# [paper] section 3.5.2: the EMS keeps every cell at or above 2.1 V; steps below it count
# as voltage violations in the simulator's report.
CELL_PROTECT_V = 2.1

@njit(cache=True)
def apu_efficiency(pr, power_w: float) -> float:
    x = power_w / pr.apu_step_w
    n = pr.apu_n - 1
    if x <= 0.0:
        return pr.apu_eff[0]
    if x >= n:
        return pr.apu_eff[n]
    i = int(x)
    w = x - i
    return pr.apu_eff[i] + w * (pr.apu_eff[i + 1] - pr.apu_eff[i])


@njit(cache=True)
def plant_init(st_arr, pr_arr, soc_frac: float, speed_mps: float) -> None:
    st = st_arr[0]
    pr = pr_arr[0]
    st.t_s = 0.0
    st.step = 0
    st.speed_mps = speed_mps
    st.distance_m = 0.0
    st.soc_frac = soc_frac
    st.v_rc_v = 0.0
    st.apu_state = APU_OFF
    st.apu_timer_s = 0.0
    st.apu_power_w = 0.0
    st.apu_starts = 0
    st.apu_on_steps = 0
    st.fuel_used_kg = 0.0
    st.apu_cranking = 0
    st.apu_fired = 0
    st.start_fuel_kg = 0.0
    ocv = soc_lookup(pr.ocv_pack_v, soc_frac)
    st.pack_voltage_v = ocv
    st.pack_current_a = 0.0
    st.min_cell_v = ocv / pr.n_series - pr.cell_spread_v
    st.max_cell_v = ocv / pr.n_series + pr.cell_spread_v
    st.apu_current_a = 0.0
    st.traction_power_w = 0.0
    st.charger_power_w = 0.0
    st.discharge_limit_w = pr.p_bat_max_w
    st.charge_limit_w = pr.i_chg_max_a * ocv
    st.e_fuel_j = 0.0
    st.e_apu_dc_j = 0.0
    st.e_bat_chem_j = 0.0
    st.e_bat_loss_j = 0.0
    st.e_aero_j = 0.0
    st.e_roll_j = 0.0
    st.e_brake_j = 0.0
    st.e_drive_loss_j = 0.0
    st.e_aux_j = 0.0
    st.e_charger_j = 0.0
    st.e_unmet_j = 0.0
    st.e_kinetic_j = 0.0
    st.e_apu_curtailed_j = 0.0
    st.e_crank_j = 0.0
    st.soc_min = soc_frac
    st.soc_max = soc_frac
    st.min_cell_v_seen = st.min_cell_v
    st.low_voltage_steps = 0
    ageing_init(st, pr)


@njit(cache=True)
def apu_advance(st, pr, demand_w: float, dt_s: float) -> float:
    """APU state machine and first-order, slew-limited power response; returns target DC W.

    A start cranks for ``apu_start_s`` (``st.apu_cranking`` = 1 on each cranking step: the
    starter draws ``apu_crank_w`` from the DC bus) and sets ``st.apu_fired`` at first fire,
    when ``apu_fuel_kg`` books the start's enrichment fuel.
    """
    st.apu_cranking = 0
    if not (demand_w > 0.0):  # also catches NaN: a bad demand stops the APU
        demand_w = 0.0
    if demand_w > pr.apu_max_w:
        demand_w = pr.apu_max_w
    if st.apu_state == APU_OFF:
        if demand_w > 0.0:
            st.apu_state = APU_STARTING
            st.apu_timer_s = dt_s  # cranking starts within this step
            st.apu_starts += 1
            st.apu_cranking = 1
            if st.apu_timer_s + 1e-9 >= pr.apu_start_s:
                st.apu_state = APU_RUNNING
                st.apu_fired = 1
        return 0.0
    if st.apu_state == APU_STARTING:
        if demand_w <= 0.0:
            st.apu_state = APU_OFF  # aborted before first fire: no start fuel
            return 0.0
        st.apu_timer_s += dt_s
        st.apu_cranking = 1
        if st.apu_timer_s + 1e-9 >= pr.apu_start_s:
            st.apu_state = APU_RUNNING
            st.apu_fired = 1
        return 0.0
    # running
    target = demand_w
    if target > 0.0 and target < pr.apu_min_w:
        target = pr.apu_min_w
    p = st.apu_power_w
    step = (target - p) * (1.0 - math.exp(-dt_s / pr.apu_tau_s))
    max_step = pr.apu_slew_w_s * dt_s
    if step > max_step:
        step = max_step
    elif step < -max_step:
        step = -max_step
    p = p + step
    if demand_w <= 0.0 and p < pr.apu_min_w:
        st.apu_state = APU_OFF
        p = 0.0
    return p


@njit(cache=True)
def apu_fuel_kg(st, pr, p_apu_w: float, p_prev_w: float, dt_s: float) -> float:
    """Fuel of one step: the locus efficiency with eq. (2)'s transient penalty on the APU's
    actual power rate, plus a start's enrichment fuel at first fire (then cleared)."""
    fuel = 0.0
    if p_apu_w > 0.0:
        rate = (p_apu_w - p_prev_w) / dt_s
        fuel = p_apu_w / (apu_efficiency(pr, p_apu_w) * pr.q_f_j_kg) * (
            1.0 + pr.apu_k_per_w_s * abs(rate)) * dt_s
    if st.apu_fired == 1:
        fuel += pr.apu_start_fuel_kg
        st.start_fuel_kg += pr.apu_start_fuel_kg
        st.apu_fired = 0
    return fuel


@njit(cache=True)
def solve_current(ocv_eff: float, r0: float, p_w: float) -> float:
    """Current for terminal power p_w (positive discharge): r0 I^2 - ocv I + p = 0."""
    disc = ocv_eff * ocv_eff - 4.0 * r0 * p_w
    if disc < 0.0:
        disc = 0.0
    return (ocv_eff - math.sqrt(disc)) / (2.0 * r0)


@njit(cache=True)
def pack_limits(pr, soc: float, ocv_eff: float, dt_s: float):
    """(R_dis, R_chg, discharge limit W, charge limit W) at this SoC and effective OCV.

    Discharge: pack power, cell current, minimum cell voltage and no discharge past 0 % SoC
    within the step; charge: cell current, maximum cell voltage, and no charge past 100 %.
    """
    r_dis = soc_lookup(pr.r_dis_pack_ohm, soc)
    i_lim = (ocv_eff - pr.cell_v_min * pr.n_series) / r_dis
    if i_lim > pr.i_dis_max_a:
        i_lim = pr.i_dis_max_a
    i_empty = soc * pr.capacity_as / dt_s  # no discharge past 0 % SoC within the step
    if i_lim > i_empty:
        i_lim = i_empty
    if i_lim < 0.0:
        i_lim = 0.0
    p_dis_lim = (ocv_eff - r_dis * i_lim) * i_lim
    if p_dis_lim > pr.p_bat_max_w:
        p_dis_lim = pr.p_bat_max_w
    r_chg = soc_lookup(pr.r_chg_pack_ohm, soc)
    i_clim = (pr.cell_v_max * pr.n_series - ocv_eff) / r_chg
    if i_clim > pr.i_chg_max_a:
        i_clim = pr.i_chg_max_a
    i_full = (1.0 - soc) * pr.capacity_as / dt_s
    if i_clim > i_full:
        i_clim = i_full
    if i_clim < 0.0:
        i_clim = 0.0
    p_chg_lim = (ocv_eff + r_chg * i_clim) * i_clim
    return r_dis, r_chg, p_dis_lim, p_chg_lim


@njit(cache=True)
def plant_step(st_arr, pr_arr, apu_demand_w: float, speed_next_mps: float,
               charger_power_w: float, dt_s: float) -> None:
    st = st_arr[0]
    pr = pr_arr[0]
    v0 = st.speed_mps
    v1 = speed_next_mps if speed_next_mps > 0.0 else 0.0
    v_avg = 0.5 * (v0 + v1)
    # --- road loads (energy over the step, exact for linear speed within the step) ---
    e_inertia = 0.5 * pr.inertia_mass_kg * (v1 * v1 - v0 * v0)
    v2_mean = (v0 * v0 + v0 * v1 + v1 * v1) / 3.0
    e_aero = pr.drag_area_coeff * v2_mean * v_avg * dt_s
    e_roll = pr.roll_force_n * v_avg * dt_s
    p_wheel = (e_inertia + e_aero + e_roll) / dt_s
    p_brake = 0.0
    if p_wheel >= 0.0:
        p_mech = p_wheel if p_wheel < pr.traction_max_w else pr.traction_max_w
        p_unmet = p_wheel - p_mech
        p_trac = p_mech / pr.chain_eff
    else:
        p_unmet = 0.0
        regen = -p_wheel * pr.regen_share
        if regen > pr.regen_max_w:
            regen = pr.regen_max_w
        if v_avg < pr.regen_min_speed_mps:
            regen = 0.0
        p_brake = -p_wheel - regen
        p_mech = -regen
        p_trac = -regen * pr.chain_eff
    # --- charger (plug-in), only at standstill ---
    p_chg = charger_power_w if charger_power_w > 0.0 else 0.0
    if p_chg > pr.charger_max_w:
        p_chg = pr.charger_max_w
    if v0 > 0.0 or v1 > 0.0:
        p_chg = 0.0
    # --- APU ---
    p_apu_prev = st.apu_power_w
    p_apu = apu_advance(st, pr, apu_demand_w, dt_s)
    # the starter cranks from the DC bus (the battery supplies it, like any load)
    p_crank = pr.apu_crank_w if st.apu_cranking == 1 else 0.0
    # --- battery is the slack on the DC bus ---
    soc = st.soc_frac
    ocv = soc_lookup(pr.ocv_pack_v, soc)
    ocv_eff = ocv - st.v_rc_v
    p_load = p_trac + pr.aux_power_w + p_crank
    p_bat = p_load - p_apu - p_chg
    r_dis, r_chg, p_dis_lim, p_chg_lim = pack_limits(pr, soc, ocv_eff, dt_s)
    p_curtail = 0.0
    if p_bat > p_dis_lim:
        # not enough battery: cut traction (the driver would miss the trace)
        short = p_bat - p_dis_lim
        if short > p_trac and p_trac > 0.0:
            short = p_trac
        if p_trac > 0.0:
            p_unmet += short * pr.chain_eff
            p_mech -= short * pr.chain_eff
            p_trac -= short
        p_bat = p_trac + pr.aux_power_w + p_crank - p_apu - p_chg
    if p_bat < -p_chg_lim:
        excess = -p_chg_lim - p_bat
        if p_trac < 0.0:  # less regen, more friction braking
            less = excess if excess < -p_trac else -p_trac
            p_trac += less
            p_brake += less / pr.chain_eff
            p_mech += less / pr.chain_eff
            excess -= less
        if excess > 0.0:  # the generator inverter holds the bus: APU curtailed
            cut = excess if excess < p_apu else p_apu
            p_apu -= cut
            p_curtail = cut
            excess -= cut
        if excess > 0.0:
            p_chg -= excess if excess < p_chg else p_chg
        p_bat = p_trac + pr.aux_power_w + p_crank - p_apu - p_chg
    if p_bat >= 0.0:
        i_bat = solve_current(ocv_eff, r_dis, p_bat)
        r0 = r_dis
    else:
        # charging: ocv_eff I + r0 I^2 = -p_bat with I < 0  ->  solve for |I|
        r0 = r_chg
        disc = ocv_eff * ocv_eff + 4.0 * r0 * (-p_bat)
        i_bat = -(-ocv_eff + math.sqrt(disc)) / (2.0 * r0)
    v_term = ocv_eff - r0 * i_bat
    # --- fuel: locus, eq. (2)'s transient penalty on the actual rate, start enrichment ---
    fuel_kg = apu_fuel_kg(st, pr, p_apu, p_apu_prev, dt_s)
    # --- state update ---
    e_chem = ocv * i_bat * dt_s
    st.e_bat_chem_j += e_chem
    st.e_bat_loss_j += (st.v_rc_v + r0 * i_bat) * i_bat * dt_s
    # ageing and cell temperature observe the step (issue 15): heat = R0 I^2 + V_rc^2 / R1
    heat_w = r0 * i_bat * i_bat
    if pr.r1_pack_ohm > 0.0:
        heat_w += st.v_rc_v * st.v_rc_v / pr.r1_pack_ohm
    ageing_step(st, pr, i_bat, heat_w, soc, dt_s)
    decay = math.exp(-dt_s / pr.tau_rc_s)
    st.v_rc_v = st.v_rc_v * decay + pr.r1_pack_ohm * i_bat * (1.0 - decay)
    st.soc_frac = soc - i_bat * dt_s / pr.capacity_as
    st.fuel_used_kg += fuel_kg
    st.e_fuel_j += fuel_kg * pr.q_f_j_kg
    st.e_crank_j += p_crank * dt_s
    st.e_apu_dc_j += p_apu * dt_s
    st.e_apu_curtailed_j += p_curtail * dt_s
    st.e_aero_j += e_aero
    st.e_roll_j += e_roll
    st.e_brake_j += p_brake * dt_s
    st.e_drive_loss_j += abs(p_trac - p_mech) * dt_s
    st.e_aux_j += pr.aux_power_w * dt_s
    st.e_charger_j += p_chg * dt_s
    st.e_unmet_j += p_unmet * dt_s
    st.e_kinetic_j += e_inertia
    st.apu_power_w = p_apu
    if st.apu_state != APU_OFF:
        st.apu_on_steps += 1
    st.speed_mps = v1
    st.distance_m += v_avg * dt_s
    st.t_s += dt_s
    st.step += 1
    st.pack_voltage_v = v_term
    st.pack_current_a = i_bat
    cell_v = v_term / pr.n_series
    st.min_cell_v = cell_v - pr.cell_spread_v
    st.max_cell_v = cell_v + pr.cell_spread_v
    st.apu_current_a = p_apu / v_term if v_term > 1.0 else 0.0
    st.traction_power_w = p_trac
    st.charger_power_w = p_chg
    st.discharge_limit_w = p_dis_lim
    st.charge_limit_w = p_chg_lim
    if st.soc_frac < st.soc_min:
        st.soc_min = st.soc_frac
    if st.soc_frac > st.soc_max:
        st.soc_max = st.soc_frac
    if st.min_cell_v < st.min_cell_v_seen:
        st.min_cell_v_seen = st.min_cell_v
    if st.min_cell_v < CELL_PROTECT_V:
        st.low_voltage_steps += 1
