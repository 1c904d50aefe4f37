"""Compiled EMS step: the paper's adaptive semi-global EMS (section 3) and the baselines.

``ems_step(state, params, pack_voltage_v, pack_current_a, dc_bus_voltage_v, apu_current_a,
soc_frac, vehicle_speed_mps, charger_power_w)`` runs one 0.1 s tick and returns the APU
power demand in W, always inside [0, APU max]. It is pure: no clock, no I/O; time advances
by ``params.dt_s`` per call. The same compiled function runs in the gateway (one call per
tick), the offline simulator (a compiled loop) and replay. Equation numbers refer to the
paper; choices where the paper is ambiguous are documented in docs/EMS.md.

Sign conventions: battery current/power positive when discharging; APU power >= 0.
Units: W, J, V, A, s, kg; costs in kg/s (fuel mass rate, eq. 2); specific costs in kg/J.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dbc.messages import TRIAL_WINDOWS_S

N_WINDOWS = len(TRIAL_WINDOWS_S)  # trailing windows 0..20 s in 1 s steps (section 3.1, 3.4)
TICKS_PER_S = 10  # 10 Hz (section 3.1)
HIST_LEN = (N_WINDOWS - 1) * TICKS_PER_S  # 200 samples cover the 20 s window
FILTER_MAX = 64  # capacity of the output filter ring (3 s = 30 ticks by default)
SOC_POINTS = 101
APU_POINTS = 1024

MODE_CD, MODE_CS = 1, 2  # charge-depleting, charge-sustaining
PROT_MAX_APU, PROT_SOCL, PROT_CELL_VOLTAGE, PROT_INPUT = 1, 2, 4, 8

EMS_PARAMS_DTYPE = np.dtype(
    [
        ("strategy", "i8"), ("dt_s", "f8"),
        ("apu_max_w", "f8"), ("apu_min_w", "f8"), ("inverter_eff", "f8"), ("q_f_j_kg", "f8"),
        ("k_transient_per_w_s", "f8"), ("rate_cap_w_s", "f8"),
        ("apu_step_w", "f8"), ("apu_n", "i8"), ("apu_eta", "f8", (APU_POINTS,)),
        ("ocv_pack_v", "f8", (SOC_POINTS,)), ("r_dis_pack_ohm", "f8", (SOC_POINTS,)),
        ("r_chg_pack_ohm", "f8", (SOC_POINTS,)), ("n_series", "f8"), ("cell_v_limit", "f8"),
        ("pack_energy_j", "f8"),
        ("cs_entry_soc", "f8"), ("socl_frac", "f8"), ("socl_gain_per_frac", "f8"),
        ("recovery_on", "i8"), ("recovery_w_per_frac", "f8"), ("recovery_release_soc", "f8"),
        ("vehicle_mass_kg", "f8"), ("kinetic_recovery_frac", "f8"),
        ("filter_ticks", "i8"),
        ("lf_min_w", "f8"), ("latch_on_soc", "f8"), ("latch_off_soc", "f8"), ("ss_power_w", "f8"),
        ("ecms_equivalence", "f8"), ("ecms_soc_target", "f8"), ("ecms_soc_gain", "f8"),
        ("wear_weight_kg_pct", "f8"), ("zone_weight", "f8"),  # section 6 weights, 0 = the paper
        # the EMS's fade estimate (gateway/ems/wear.py): cells in parallel, cell Ah, the
        # nominal cell temperature and the pack's cycle fade at trip start
        ("wear_n_parallel", "f8"), ("wear_cell_capacity_ah", "f8"), ("wear_temp_k", "f8"),
        ("wear_cycle_fade_pct", "f8"),
        # the online strategy (gateway/ems/online.py, docs/EMS.md)
        ("online_power_w", "f8"), ("online_mean_gain", "f8"), ("online_start_w", "f8"),
        ("online_stop_w", "f8"), ("online_soc_low", "f8"), ("online_soc_start", "f8"),
        ("online_soc_stop", "f8"), ("online_soc_max", "f8"), ("online_min_on_ticks", "i8"),
        ("online_start_slope", "i8"),
    ]
)

EMS_STATE_DTYPE = np.dtype(
    [
        ("tick", "i8"), ("mode", "i8"),
        ("hist", "f8", (HIST_LEN,)), ("hist_count", "i8"), ("win_sum", "f8", (N_WINDOWS,)),
        ("filt", "f8", (FILTER_MAX,)), ("filt_count", "i8"), ("filt_sum", "f8"),
        ("prev_raw_w", "f8"), ("prev_p_apu_meas_w", "f8"), ("latched", "i8"),
        # trapezium integrals since CS entry (section 3.3)
        ("prev_c_apu", "f8"), ("prev_p_apu", "f8"), ("int_c_apu", "f8"), ("int_p_apu", "f8"),
        ("prev_eta_dis_x", "f8"), ("prev_dis_ind", "f8"), ("int_eta_dis", "f8"), ("int_dis", "f8"),
        ("prev_eta_chg_x", "f8"), ("prev_chg_ind", "f8"), ("int_eta_chg", "f8"), ("int_chg", "f8"),
        ("prev_c_chg", "f8"), ("prev_p_chg", "f8"), ("int_c_chg", "f8"), ("int_p_chg", "f8"),
        ("have_prev", "i8"),
        ("recover", "i8"),  # rule 3 (docs/EMS.md): 1 from SoC < SoCL until the release SoC
        # delta bookkeeping, eq. (9): energy in the battery of APU origin and in total
        ("e_apu_j", "f8"), ("e_total_j", "f8"),
        # outputs of the last tick (for telemetry and tests)
        ("out_demand_w", "f8"), ("out_raw_w", "f8"), ("out_window", "i8"), ("out_p_dem_w", "f8"),
        ("out_p_perceived_w", "f8"), ("out_socl", "f8"), ("out_protect", "i8"), ("out_delta", "f8"),
        ("out_s_apu", "f8"), ("out_eta_dis", "f8"), ("out_eta_chg", "f8"), ("out_s_chg", "f8"),
        ("trial_w", "f8", (N_WINDOWS,)), ("trial_cost", "f8", (N_WINDOWS,)),
        ("online_on", "i8"), ("online_on_ticks", "i8"), ("online_mean_w", "f8"),  # online strategy
    ]
)


@njit(cache=True)
def apu_eta(pr, power_w: float) -> float:
    """APU efficiency on the optimal locus (Fig. 4), engine + generator, by power."""
    x = power_w / pr.apu_step_w
    n = pr.apu_n - 1
    if x <= 1.0:
        return pr.apu_eta[1]
    if x >= n:
        return pr.apu_eta[n]
    i = int(x)
    return pr.apu_eta[i] + (x - i) * (pr.apu_eta[i + 1] - pr.apu_eta[i])


@njit(cache=True)
def apu_cost(pr, p_apu_w: float, p_apu_rate_w_s: float) -> float:
    """Eq. (2): C_apu = P_apu eta_inv / (Q_f eta_apu) * (1 + k |dP_apu/dt|), kg/s."""
    if p_apu_w <= 0.0:
        return 0.0
    return (p_apu_w * pr.inverter_eff / (pr.q_f_j_kg * apu_eta(pr, p_apu_w))) * (
        1.0 + pr.k_transient_per_w_s * abs(p_apu_rate_w_s)
    )


@njit(cache=True)
def eta_discharge(voc_v: float, r_ohm: float, p_bat_w: float) -> float:
    """Eq. (5) with V_oc squared (dimensionally consistent form); NaN if infeasible."""
    arg = 1.0 - 4.0 * r_ohm * abs(p_bat_w) / (voc_v * voc_v)
    if arg < 0.0:
        return np.nan
    return 0.5 + 0.5 * math.sqrt(arg)


@njit(cache=True)
def eta_charge(voc_v: float, r_ohm: float, p_bat_w: float) -> float:
    """Eq. (6), same form as eq. (5) with R_chg."""
    arg = 1.0 - 4.0 * r_ohm * abs(p_bat_w) / (voc_v * voc_v)
    if arg < 0.0:
        arg = 0.0
    return 0.5 + 0.5 * math.sqrt(arg)


@njit(cache=True)
def predicted_cell_voltage(voc_v: float, r_ohm: float, n_series: float, p_bat_w: float) -> float:
    """Steady-state terminal voltage per cell at discharge power p_bat_w (section 3.5.2)."""
    disc = voc_v * voc_v - 4.0 * r_ohm * p_bat_w
    if disc < 0.0:
        return 0.0  # the pack cannot deliver this power at all
    current_a = (voc_v - math.sqrt(disc)) / (2.0 * r_ohm)
    return (voc_v - r_ohm * current_a) / n_series


@njit(cache=True)
def ems_init(st_arr, pr_arr, soc_frac: float) -> None:
    """Start of trip: empty histories and means; battery content all of non-APU origin."""
    st = st_arr[0]
    pr = pr_arr[0]
    st.tick = 0
    st.mode = MODE_CD
    st.hist[:] = 0.0
    st.hist_count = 0
    st.win_sum[:] = 0.0
    st.filt[:] = 0.0
    st.filt_count = 0
    st.filt_sum = 0.0
    st.prev_raw_w = 0.0
    st.prev_p_apu_meas_w = 0.0
    st.latched = 0
    st.recover = 0
    reset_means(st)
    soc = soc_frac if soc_frac > 0.0 else 0.0
    st.e_total_j = soc * pr.pack_energy_j
    st.e_apu_j = 0.0
    st.out_demand_w = 0.0
    st.out_raw_w = 0.0
    st.out_window = -1
    st.out_p_dem_w = 0.0
    st.out_p_perceived_w = 0.0
    st.out_socl = pr.socl_frac
    st.out_protect = 0
    st.out_delta = 0.0
    st.trial_w[:] = 0.0
    st.trial_cost[:] = 0.0
    st.online_on = 0
    st.online_on_ticks = 0
    st.online_mean_w = 0.0


@njit(cache=True)
def reset_means(st) -> None:
    st.prev_c_apu = 0.0
    st.prev_p_apu = 0.0
    st.int_c_apu = 0.0
    st.int_p_apu = 0.0
    st.prev_eta_dis_x = 0.0
    st.prev_dis_ind = 0.0
    st.int_eta_dis = 0.0
    st.int_dis = 0.0
    st.prev_eta_chg_x = 0.0
    st.prev_chg_ind = 0.0
    st.int_eta_chg = 0.0
    st.int_chg = 0.0
    st.prev_c_chg = 0.0
    st.prev_p_chg = 0.0
    st.int_c_chg = 0.0
    st.int_p_chg = 0.0
    st.have_prev = 0


@njit(cache=True)
def update_delta(st, p_bat_w: float, p_apu_w: float, p_dem_w: float, p_plug_w: float, dt_s: float) -> None:
    """Eq. (9) as a mixing model of the battery's content.

    Charging adds energy split by source: the APU share of the power reaching the battery
    raises the numerator; regeneration and plug-in charging add to the denominator only.
    Discharging removes energy of both origins in proportion, so delta stays constant.
    """
    if p_bat_w < 0.0:
        e_in = -p_bat_w * dt_s
        regen_w = -p_dem_w if p_dem_w < 0.0 else 0.0
        sources = p_apu_w + p_plug_w + regen_w
        share = p_apu_w / sources if sources > 0.0 else 0.0
        st.e_apu_j += share * e_in
        st.e_total_j += e_in
    elif p_bat_w > 0.0 and st.e_total_j > 0.0:
        keep = 1.0 - p_bat_w * dt_s / st.e_total_j
        if keep < 0.0:
            keep = 0.0
        st.e_apu_j *= keep
        st.e_total_j *= keep


@njit(cache=True)
def delta_of(st) -> float:
    if st.e_total_j > 1.0:
        d = st.e_apu_j / st.e_total_j
        return 0.0 if d < 0.0 else (1.0 if d > 1.0 else d)
    return 0.0


@njit(cache=True)
def push_demand(st, x: float) -> None:
    """Trailing sums for windows 1..20 s, O(1) per window per tick (section 3.4)."""
    pos = st.tick % HIST_LEN
    for w in range(1, N_WINDOWS):
        n = w * TICKS_PER_S
        if st.hist_count >= n:
            st.win_sum[w] += x - st.hist[(st.tick - n) % HIST_LEN]
        else:
            st.win_sum[w] += x
    st.hist[pos] = x
    if st.hist_count < HIST_LEN:
        st.hist_count += 1
    st.win_sum[0] = x
    # Bound floating-point drift: recompute the sums from the ring now and then.
    if st.tick % 65536 == 65535:
        for w in range(1, N_WINDOWS):
            n = w * TICKS_PER_S
            m = n if st.hist_count >= n else st.hist_count
            acc = 0.0
            for j in range(m):
                acc += st.hist[(st.tick - j) % HIST_LEN]
            st.win_sum[w] = acc


@njit(cache=True)
def window_mean(st, w: int) -> float:
    if w == 0:
        return st.win_sum[0]
    n = w * TICKS_PER_S
    m = n if st.hist_count >= n else st.hist_count
    return st.win_sum[w] / m if m > 0 else 0.0
