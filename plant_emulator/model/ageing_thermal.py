"""Per-tick battery ageing and lumped cell temperature of the plant (issue 15).

One-way: they read the step's pack current and loss and never change the pack's resistance,
capacity or limits during a run, so every other plant output is bit-identical with them.

Thermal (ASSUMPTION: one lumped cell, docs/PLANT.md): m c dT/dt = q - hA (T - T_amb), with
q the step's pack loss (ohmic and RC pair, the same energy as ``e_bat_loss_j``) shared over
all cells, integrated exactly for a constant q within the step. Ageing: Wang et al. 2011
cycle fade on the cell's |I| dt at the cell's C-rate and the temperature at the start of the
step, and Naumann et al. 2018 calendar fade on the step's time (vehicle/ageing.py). State of
health = 1 - (cycle + calendar fade) / 100 (ASSUMPTION: the two losses add).
Units: °C in the state (K inside the models), Ah, A, W, s, %.
"""

from __future__ import annotations

import math

from numba import njit

from vehicle.ageing import (
    KELVIN,
    calendar_fade_after,
    calendar_stress,
    cycle_fade_after,
    cycle_stress,
)


@njit(cache=True)
def ageing_init(st, pr) -> None:
    st.cell_temp_c = pr.ambient_k - KELVIN
    st.cell_temp_max_c = st.cell_temp_c
    st.cell_ah = 0.0
    st.cell_ah_charge = 0.0
    st.cell_c_rate_ah_charge = 0.0
    st.cycle_fade_pct = pr.cycle_fade0_pct
    st.calendar_fade_pct = pr.calendar_fade0_pct
    st.soh_frac = 1.0 - (st.cycle_fade_pct + st.calendar_fade_pct) / 100.0


@njit(cache=True)
def ageing_step(st, pr, pack_current_a: float, pack_loss_w: float, soc_frac: float, dt_s: float) -> None:
    """Advance fade and cell temperature over one step of ``dt_s`` at this pack current."""
    temp_k = st.cell_temp_c + KELVIN
    i_cell = abs(pack_current_a) / pr.n_parallel
    d_ah = i_cell * dt_s / 3600.0
    c_rate = i_cell / pr.cell_capacity_ah
    st.cycle_fade_pct = cycle_fade_after(st.cycle_fade_pct, cycle_stress(c_rate, temp_k), d_ah)
    st.calendar_fade_pct = calendar_fade_after(st.calendar_fade_pct, calendar_stress(temp_k, soc_frac), dt_s)
    st.cell_ah += d_ah
    if pack_current_a < 0.0:
        st.cell_ah_charge += d_ah
        st.cell_c_rate_ah_charge += c_rate * d_ah
    st.soh_frac = 1.0 - (st.cycle_fade_pct + st.calendar_fade_pct) / 100.0
    # lumped thermal state: exact for constant heat over the step
    q_w = pack_loss_w / pr.n_cells
    t_amb = pr.ambient_k - KELVIN
    decay = math.exp(-dt_s * pr.cell_cooling_w_k / pr.cell_heat_cap_j_k)
    st.cell_temp_c = t_amb + (st.cell_temp_c - t_amb) * decay + q_w / pr.cell_cooling_w_k * (1.0 - decay)
    if st.cell_temp_c > st.cell_temp_max_c:
        st.cell_temp_max_c = st.cell_temp_c
