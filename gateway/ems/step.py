"""The compiled EMS tick: P_dem (Fig. 6), protections (3.5), cost evaluation (3.4), means (3.3).

See gateway/ems/equations.py for the state/parameter records and the equation primitives, and
docs/EMS.md for every interpretation of the paper made here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gateway.ems.equations import (
    MODE_CD,
    MODE_CS,
    N_WINDOWS,
    PROT_CELL_VOLTAGE,
    PROT_INPUT,
    PROT_MAX_APU,
    PROT_SOCL,
    apu_cost,
    delta_of,
    eta_charge,
    eta_discharge,
    predicted_cell_voltage,
    push_demand,
    reset_means,
    update_delta,
    window_mean,
)
from gateway.ems.online import online_step
from gateway.ems.strategies import (
    STRATEGY_ADAPTIVE,
    STRATEGY_ECMS,
    STRATEGY_LOAD_FOLLOWING,
    STRATEGY_ONLINE,
    STRATEGY_STOP_START,
)
from gateway.ems.wear import trial_wear_cost
from vehicle.lookup import soc_lookup


@njit(cache=True)
def _trap(prev: float, cur: float, dt_s: float) -> float:
    return 0.5 * (prev + cur) * dt_s


@njit(cache=True)
def _means(st, pr, voc: float, r_dis: float, r_chg: float, p_bat: float, p_apu: float,
           p_dem: float, dt_s: float) -> None:
    """Trip means by the trapezium rule from CS entry (section 3.3, eqs. 7-8)."""
    c_apu = apu_cost(pr, p_apu, (p_apu - st.prev_p_apu_meas_w) / dt_s)
    dis = 1.0 if p_bat > 0.0 else 0.0
    chg = 1.0 if p_bat < 0.0 else 0.0
    eta_d = eta_discharge(voc, r_dis, p_bat) if dis > 0.0 else 0.0
    if not (eta_d == eta_d):  # NaN: measured power beyond the model; count it as 0.5
        eta_d = 0.5
    eta_c = eta_charge(voc, r_chg, p_bat) if chg > 0.0 else 0.0
    # Fuel cost of the APU's share of the charge power, eq. (7), as a positive magnitude.
    share = 0.0
    if chg > 0.0:
        regen_w = -p_dem if p_dem < 0.0 else 0.0
        src = p_apu + regen_w
        share = p_apu / src if src > 0.0 else 0.0
    p_chg_apu = -p_bat * share if chg > 0.0 else 0.0
    c_chg = 0.0
    if p_chg_apu > 0.0:
        c_chg = p_chg_apu * _s_apu(st, pr) / (_eta_dis_mean(st, eta_d if dis > 0.0 else 1.0) * eta_c)
    if st.have_prev == 1:
        st.int_c_apu += _trap(st.prev_c_apu, c_apu, dt_s)
        st.int_p_apu += _trap(st.prev_p_apu, p_apu, dt_s)
        st.int_eta_dis += _trap(st.prev_eta_dis_x, eta_d * dis, dt_s)
        st.int_dis += _trap(st.prev_dis_ind, dis, dt_s)
        st.int_eta_chg += _trap(st.prev_eta_chg_x, eta_c * chg, dt_s)
        st.int_chg += _trap(st.prev_chg_ind, chg, dt_s)
        st.int_c_chg += _trap(st.prev_c_chg, c_chg, dt_s)
        st.int_p_chg += _trap(st.prev_p_chg, p_chg_apu, dt_s)
    st.prev_c_apu = c_apu
    st.prev_p_apu = p_apu
    st.prev_eta_dis_x = eta_d * dis
    st.prev_dis_ind = dis
    st.prev_eta_chg_x = eta_c * chg
    st.prev_chg_ind = chg
    st.prev_c_chg = c_chg
    st.prev_p_chg = p_chg_apu
    st.have_prev = 1


@njit(cache=True)
def _s_apu(st, pr) -> float:
    """Mean specific APU cost C_apu_bar / P_apu_bar in kg/J; before any APU energy, the
    cost at the locus optimum (maximum power) stands in."""
    if st.int_p_apu > 1.0:
        return st.int_c_apu / st.int_p_apu
    return apu_cost(pr, pr.apu_max_w, 0.0) / pr.apu_max_w


@njit(cache=True)
def _eta_dis_mean(st, fallback: float) -> float:
    return st.int_eta_dis / st.int_dis if st.int_dis > 1e-9 else fallback


@njit(cache=True)
def _eta_chg_mean(st, fallback: float) -> float:
    return st.int_eta_chg / st.int_chg if st.int_chg > 1e-9 else fallback


@njit(cache=True)
def _s_chg(st, s_apu: float, eta_dis_bar: float, eta_chg_now: float) -> float:
    """Mean fuel per joule put into the battery by the APU (C_chg_bar of eq. 8), kg/J."""
    if st.int_p_chg > 1.0:
        return st.int_c_chg / st.int_p_chg
    return s_apu / (eta_dis_bar * eta_chg_now)


@njit(cache=True)
def _clip_trial(pr, p: float) -> float:
    if not (p > 0.0):
        return 0.0
    if p > pr.apu_max_w:
        return pr.apu_max_w
    if p < pr.apu_min_w:
        return 0.0  # below the APU's floor the option is "APU off"
    return p


@njit(cache=True)
def _latch(st, pr, soc: float) -> None:
    if soc < pr.latch_on_soc:
        st.latched = 1
    elif soc >= pr.latch_off_soc:
        st.latched = 0


@njit(cache=True)
def ems_step(st_arr, pr_arr, pack_voltage_v: float, pack_current_a: float,
             dc_bus_voltage_v: float, apu_current_a: float, soc_frac: float,
             vehicle_speed_mps: float, charger_power_w: float) -> float:
    st = st_arr[0]
    pr = pr_arr[0]
    dt = pr.dt_s
    protect = 0
    # --- Fig. 6: P_dem = V_bat I_bat + V_dc I_apu (+ plug-in power, which is not load) ---
    p_bat_meas = pack_voltage_v * pack_current_a
    p_apu_meas = dc_bus_voltage_v * apu_current_a
    p_plug = charger_power_w if charger_power_w > 0.0 else 0.0
    p_dem = p_bat_meas + p_apu_meas + p_plug
    soc = soc_frac
    if not (math.isfinite(p_dem) and math.isfinite(soc) and math.isfinite(p_apu_meas)):
        # The gateway validates inputs first; this is the last line of defence.
        protect |= PROT_INPUT
        p_dem = st.out_p_dem_w
        p_bat_meas = p_dem - st.prev_p_apu_meas_w
        p_apu_meas = st.prev_p_apu_meas_w
        p_plug = 0.0
        if not math.isfinite(soc):
            soc = 0.0
    if soc < 0.0:
        soc = 0.0
    elif soc > 1.0:
        soc = 1.0
    speed = vehicle_speed_mps if math.isfinite(vehicle_speed_mps) else 0.0
    update_delta(st, p_bat_meas, p_apu_meas, p_dem, p_plug, dt)
    # --- 3.5.2 kinetic energy compensation and 3.5.1 rule 2 (perceived demand) ---
    e_kin = 0.5 * pr.vehicle_mass_kg * speed * speed * pr.kinetic_recovery_frac
    socl = pr.socl_frac - e_kin / pr.pack_energy_j
    p_perc = p_dem
    if soc < socl:
        deficit = socl - soc
        if p_dem > 0.0:
            p_perc = p_dem * (1.0 + pr.socl_gain_per_frac * deficit)
            protect |= PROT_SOCL
        if pr.recovery_on == 1:
            # rule 3 (a): a recovery power that, unlike rule 2's factor, does not vanish
            # with the demand (docs/EMS.md: why the pack drained on light driving)
            p_perc += pr.recovery_w_per_frac * deficit
            protect |= PROT_SOCL
    # rule 3 (b): offer the best-efficiency trial from SoC < SoCL until the release SoC
    if pr.recovery_on == 1 and soc < socl:
        st.recover = 1
    elif pr.recovery_on == 0 or soc >= pr.recovery_release_soc:
        st.recover = 0
    push_demand(st, p_perc)
    st.tick += 1
    # --- charge-sustaining entry at the lower SoC boundary (section 3.4) ---
    if st.mode == MODE_CD and soc <= pr.cs_entry_soc:
        st.mode = MODE_CS
        reset_means(st)
        st.filt[:] = 0.0
        st.filt_count = 0
        st.filt_sum = 0.0
        st.prev_raw_w = 0.0
        st.latched = 0  # the 35 % rule of section 5 alone sets the latch
        st.recover = 0
    voc = soc_lookup(pr.ocv_pack_v, soc)
    r_dis = soc_lookup(pr.r_dis_pack_ohm, soc)
    r_chg = soc_lookup(pr.r_chg_pack_ohm, soc)
    raw = 0.0
    demand = 0.0
    window = -1
    if st.mode == MODE_CS:
        _latch(st, pr, soc)
        if pr.strategy == STRATEGY_ECMS:
            raw, vprot = _ecms(st, pr, voc, r_dis, r_chg, p_dem, soc)
            if vprot:
                protect |= PROT_CELL_VOLTAGE
            if p_dem >= pr.apu_max_w:
                raw = pr.apu_max_w
                protect |= PROT_MAX_APU
            demand = raw
        elif pr.strategy == STRATEGY_ADAPTIVE:
            raw, window, vprot = _optimise(st, pr, voc, r_dis, r_chg, p_dem, p_perc)
            if vprot:
                protect |= PROT_CELL_VOLTAGE
            rule1 = p_dem >= pr.apu_max_w  # 3.5.1 rule 1
            if rule1:
                raw = pr.apu_max_w
                window = -1
                protect |= PROT_MAX_APU
            demand = _filter(st, pr, raw)
            if rule1:
                demand = pr.apu_max_w
            if demand < pr.apu_min_w:
                demand = 0.0
        elif pr.strategy == STRATEGY_LOAD_FOLLOWING:
            raw = p_dem
            if raw < pr.lf_min_w:
                raw = pr.lf_min_w
            if st.latched == 1:
                raw = pr.apu_max_w
            demand = raw
        elif pr.strategy == STRATEGY_STOP_START:
            raw = pr.ss_power_w if st.latched == 1 else 0.0
            demand = raw
        elif pr.strategy == STRATEGY_ONLINE:
            raw, vprot = online_step(st, pr, voc, r_dis, p_dem, soc)
            if vprot:
                protect |= PROT_CELL_VOLTAGE
            demand = raw  # 0 or the set power; no rule 1 (docs/EMS.md), so no PROT_MAX_APU
        _means(st, pr, voc, r_dis, r_chg, p_bat_meas, p_apu_meas, p_dem, dt)
    if not (demand > 0.0):
        demand = 0.0
    if demand > pr.apu_max_w:
        demand = pr.apu_max_w
    st.prev_raw_w = raw
    st.prev_p_apu_meas_w = p_apu_meas
    st.out_demand_w = demand
    st.out_raw_w = raw
    st.out_window = window
    st.out_p_dem_w = p_dem
    st.out_p_perceived_w = p_perc
    st.out_socl = socl
    st.out_protect = protect
    st.out_delta = delta_of(st)
    s_apu = _s_apu(st, pr)
    # Reported in physical units: eq. (2) multiplies by eta_inv where the fuel per DC joule
    # divides by it, a constant factor eta_inv^2 on every cost (the argmin is unchanged),
    # so the means leave the kernel as fuel per joule (docs/EMS.md).
    physical = 1.0 / (pr.inverter_eff * pr.inverter_eff)
    st.out_s_apu = s_apu * physical
    st.out_eta_dis = _eta_dis_mean(st, 1.0)
    st.out_eta_chg = _eta_chg_mean(st, 1.0)
    st.out_s_chg = _s_chg(st, s_apu, st.out_eta_dis, 1.0) * physical
    return demand


@njit(cache=True)
def _filter(st, pr, raw: float) -> float:
    """3 s trailing mean of the requested APU power (end of section 3.4)."""
    n = pr.filter_ticks
    pos = st.filt_count % n
    if st.filt_count >= n:
        st.filt_sum -= st.filt[pos]
    st.filt[pos] = raw
    st.filt_sum += raw
    st.filt_count += 1
    m = st.filt_count if st.filt_count < n else n
    return st.filt_sum / m


@njit(cache=True)
def _trial_rate(pr, trial: float, prev: float) -> float:
    """Eq. (2)'s P-dot for a trial: the request's jump over one tick, optionally capped."""
    rate = (trial - prev) / pr.dt_s
    cap = pr.rate_cap_w_s
    if cap > 0.0:
        if rate > cap:
            rate = cap
        elif rate < -cap:
            rate = -cap
    return rate


@njit(cache=True)
def _trial_cost(st, pr, trial: float, voc: float, r_dis: float, r_chg: float, p_dem: float,
                p_perc: float, s_apu: float, delta: float, eta_d_bar: float,
                eta_c_bar: float) -> float:
    """J_t of eq. (10) for one trial APU power (kg/s); inf where section 3.5.2 excludes it."""
    cost = apu_cost(pr, trial, _trial_rate(pr, trial, st.prev_raw_w))
    if pr.zone_weight > 0.0:
        # section 6: inside an emissions zone the fuel burned now weighs (1 + w); the
        # battery terms price charge by the fuel that made it elsewhere, so they stay.
        cost *= 1.0 + pr.zone_weight
    p_bat = p_perc - trial  # eq. (11) on the demand fed to the optimiser
    if p_bat >= 0.0:
        eta_d = eta_discharge(voc, r_dis, p_bat)
        if eta_d == eta_d:
            s_chg = _s_chg(st, s_apu, eta_d_bar, eta_charge(voc, r_chg, 0.0))
            cost += delta * p_bat * s_chg / (eta_c_bar * eta_d)  # eq. (8)
        else:
            cost = np.inf
    else:
        eta_c = eta_charge(voc, r_chg, p_bat)
        cost += p_bat * s_apu / (eta_d_bar * eta_c)  # eq. (7), negative: a credit
    # 3.5.2 battery voltage protection on the measured demand
    p_bat_phys = p_dem - trial
    if p_bat_phys > 0.0:
        if predicted_cell_voltage(voc, r_dis, pr.n_series, p_bat_phys) < pr.cell_v_limit:
            cost = np.inf
    if pr.wear_weight_kg_pct > 0.0:
        # section 6: fade of the measured (not perceived) battery current, priced (wear.py)
        cost += trial_wear_cost(pr, p_bat_phys, voc)
    return cost


@njit(cache=True)
def _optimise(st, pr, voc: float, r_dis: float, r_chg: float, p_dem: float, p_perc: float):
    """Eqs. (10)-(12): each window's mean is a trial APU power; return the cheapest.

    While rule 3 recovers charge, the APU's maximum (its best-efficiency point, Fig. 4) is
    one more trial, costed the same way; choosing it reports window -1.
    """
    s_apu = _s_apu(st, pr)
    delta = delta_of(st)
    best_cost = np.inf
    best_w = -1
    best_p = pr.apu_max_w
    any_excluded = False
    eta_d_bar_fallback = eta_discharge(voc, r_dis, max(p_dem, 0.0))
    if not (eta_d_bar_fallback == eta_d_bar_fallback):
        eta_d_bar_fallback = 0.5
    eta_d_bar = _eta_dis_mean(st, eta_d_bar_fallback)
    eta_c_bar = _eta_chg_mean(st, eta_charge(voc, r_chg, 0.0))
    for w in range(N_WINDOWS):
        trial = _clip_trial(pr, window_mean(st, w))
        cost = _trial_cost(st, pr, trial, voc, r_dis, r_chg, p_dem, p_perc, s_apu, delta,
                           eta_d_bar, eta_c_bar)
        if cost == np.inf:
            any_excluded = True
        st.trial_w[w] = trial
        st.trial_cost[w] = cost
        if cost < best_cost:
            best_cost = cost
            best_w = w
            best_p = trial
    if st.recover == 1:
        trial = pr.apu_max_w
        cost = _trial_cost(st, pr, trial, voc, r_dis, r_chg, p_dem, p_perc, s_apu, delta,
                           eta_d_bar, eta_c_bar)
        if cost < best_cost:
            return trial, -1, any_excluded
    if best_w < 0:
        return pr.apu_max_w, -1, True
    return best_p, best_w, any_excluded



ECMS_GRID_STEP_W = 1000.0


@njit(cache=True)
def _ecms(st, pr, voc: float, r_dis: float, r_chg: float, p_dem: float, soc: float):
    """Equivalent consumption minimisation over APU powers {0} U [min, max] in 1 kW steps.

    Battery power is priced at s_eq times the APU's best specific cost, with a linear SoC
    feedback s_eq = lambda (1 + g (SoC_target - SoC)); discharge divided by eta_dis, charge
    multiplied by eta_chg. Not the paper's method: a reference for issue 3.
    """
    s_ref = apu_cost(pr, pr.apu_max_w, 0.0) / pr.apu_max_w
    s_eq = pr.ecms_equivalence * (1.0 + pr.ecms_soc_gain * (pr.ecms_soc_target - soc))
    best = np.inf
    best_p = pr.apu_max_w
    excluded = False
    n = int(pr.apu_max_w / ECMS_GRID_STEP_W) + 1
    for k in range(n + 1):
        if k == 0:
            p = 0.0
        else:
            p = pr.apu_min_w + (k - 1) * ECMS_GRID_STEP_W
            if p > pr.apu_max_w:
                p = pr.apu_max_w
        p_bat = p_dem - p
        cost = apu_cost(pr, p, 0.0)
        if pr.wear_weight_kg_pct > 0.0:  # section 6 wear term, as in _trial_cost (wear.py)
            cost += trial_wear_cost(pr, p_bat, voc)
        if p_bat >= 0.0:
            eta_d = eta_discharge(voc, r_dis, p_bat)
            if not (eta_d == eta_d):
                excluded = True
                continue
            if predicted_cell_voltage(voc, r_dis, pr.n_series, p_bat) < pr.cell_v_limit:
                excluded = True
                continue
            cost += s_eq * s_ref * p_bat / eta_d
        else:
            cost += s_eq * s_ref * p_bat * eta_charge(voc, r_chg, p_bat)
        if cost < best:
            best = cost
            best_p = p
    return best_p, excluded
