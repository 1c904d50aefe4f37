"""The dynamic-programming model of the 414E: built from the plant's own parameters and code.

The DP decides an APU power demand once per interval of ``interval_ticks`` plant ticks
(default 10 x 0.1 s = 1 s) and holds it, as the replay does. Its state is
(SoC on a uniform grid, APU state index):

* APU state index 0 = off, 1 = cranking, 2 + j = running at ``j * apu_state_step_w`` W.
  Transitions come from running the plant's own APU state machine (``apu_advance``) and
  fuel formula for one interval from a representative state; the end state is snapped to
  the nearest index, so start-up delay, the first-order/slew-limited response, the 3 kW
  floor, the transient fuel penalty of eq. (2) and each start's cost (enrichment fuel at
  first fire, the starter's draw on the battery while cranking) are all in the DP ("where
  the state allows it": only the APU power's discretisation is lost).
* Battery: the plant's OCV and R tables (``soc_lookup``), its current solution
  (``solve_current``), its discharge power/current/cell-voltage limits, the EMS's 2.1 V
  cell limit and the charge limit (charge beyond it is clipped, as the plant cuts regen).
  The RC pair is left out (its voltage is taken as zero); the replay includes it.
* The electrical load per tick is taken from ``plant_step`` itself with the APU off.

Within an interval the battery tables are evaluated at the interval's starting SoC; the
SoC change is tabulated at "band" SoC nodes and interpolated linearly in between
(``band_step_frac``), which tests/test_dp.py checks against the exact per-tick sum.

Units: W, J, V, A, s, kg; SoC as a fraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from gateway.ems.wear import fade_rate_pct_per_s
from plant_emulator.model.plant_step import (
    APU_OFF,
    APU_RUNNING,
    APU_STARTING,
    PLANT_STATE_DTYPE,
    apu_advance,
    apu_fuel_kg,
    make_plant_params,
    pack_limits,
    plant_init,
    plant_step,
    solve_current,
)
from runtime.config import ConfigError, Origins, build, setting, where
from vehicle.lookup import soc_lookup
from vehicle.params import PlantParams

BIG = 1.0e30  # "infeasible" cost; finite so that interpolation never makes NaN
BIG_LIMIT = 1.0e29


class DpConfigError(ConfigError):
    """A DP setting is outside its allowed range (the message names it)."""


@dataclass(frozen=True)
class DpConfig:
    """Grids and horizon of the DP: section ``[dp]`` (``--set dp.<name>=value``; the older
    spelling ``ems.dp_<name>`` still works)."""

    interval_ticks: int = setting(10, lo=1, hi=100, unit="ticks", doc="a decision every 10 plant ticks = 1 s")
    soc_min_frac: float = setting(0.20, lo=0.0, hi=1.0, unit="fraction",
                                  doc="SoC window of the DP grid (soft floor, clamped top)")
    soc_max_frac: float = setting(0.50, lo=0.0, hi=1.0, unit="fraction")
    soc_step_frac: float = setting(0.00025, lo=1e-5, hi=0.05, unit="fraction",
                                   doc="converged to 0.03 % of fuel on NEDC (docs/RESULTS.md)")
    band_step_frac: float = setting(0.05, lo=1e-3, hi=0.5, unit="fraction",
                                    doc="nodes where the SoC change is computed exactly")
    apu_state_step_w: float = setting(2500.0, lo=100.0, hi=10000.0, unit="W", doc="running-power grid of the APU state")
    demand_step_w: float = setting(2000.0, lo=100.0, hi=35000.0, unit="W",
                                   doc="demands 0 and apu_min..apu_max in these steps")
    horizon_repeats: int = setting(1, lo=1, hi=100, unit="cycles", doc="DP horizon in cycle repeats (CS runs tile it)")
    terminal_penalty_kg_per_frac: float = setting(
        10.0, lo=1.0, hi=1e6, unit="kg/fraction",
        doc="soft final SoC >= initial: 2.6 x the cheapest refill (3.8 kg/unit at 35 kW); steeper "
        "penalties only add SoC-interpolation error")
    terminal_margin_frac: float = setting(0.0, lo=0.0, hi=0.01, unit="fraction",
                                          doc="aim this far above the final SoC bound")


def make_dp_config(source: Origins = "defaults", **values: Any) -> DpConfig:
    cfg = build(DpConfig, "dp", values, source, DpConfigError)
    if cfg.soc_min_frac >= cfg.soc_max_frac:
        raise DpConfigError(f"{where(source, 'soc_min_frac')}: dp.soc_min_frac must be below dp.soc_max_frac")
    return cfg


class DpTables(NamedTuple):
    """What the compiled DP reads, as one named record (the EMS and the plant use numpy records;
    these arrays differ in shape, so a NamedTuple, which numba passes as one struct)."""

    load_w: np.ndarray  # electrical load on the DC bus per tick over the horizon
    interval_ticks: int
    apu_power_w: np.ndarray  # [x, u, t]
    fuel_cum_kg: np.ndarray  # [x, u, t]
    next_state: np.ndarray  # [x, u, t]
    band_soc: np.ndarray
    band_table: np.ndarray  # [b, 5]: ocv, r_dis, r_chg, p_dis_lim, p_chg_lim
    soc_grid: np.ndarray
    demand_w: np.ndarray
    cell_v_limit: float
    dt_s: float
    penalty_kg_per_frac: float
    soc_grid_start: float  # soc_grid[0]
    soc_step: float
    apu_state_step_w: float
    # section 6 wear term (issue 15): cost = fuel + weight x fade (gateway/ems/wear.py)
    wear_weight_kg_pct: float
    wear_n_parallel: float
    wear_cell_capacity_ah: float
    wear_temp_k: float
    wear_cycle_fade_pct: float


@dataclass
class DpModel:
    """Everything the compiled DP and replay need, as arrays (see the module docstring)."""

    plant_params: np.ndarray  # the plant's own parameter record
    dt_s: float
    interval_ticks: int
    load_w: np.ndarray  # electrical load on the DC bus per tick over the horizon
    ticks_per_cycle: int
    demand_w: np.ndarray  # the DP's control set
    apu_power_w: np.ndarray  # [x, u, t] APU DC power in tick t of an interval
    fuel_cum_kg: np.ndarray  # [x, u, t] fuel over ticks 0..t
    next_state: np.ndarray  # [x, u, t] APU index after ticks 0..t
    soc_grid: np.ndarray  # DP SoC nodes
    soc_step: float
    band_soc: np.ndarray  # SoC band nodes
    band_table: np.ndarray  # [b, 5]: ocv, r_dis, r_chg, p_dis_lim, p_chg_lim
    cell_v_limit: float
    soc_target: float
    soc_start: float
    penalty_kg_per_frac: float
    apu_state_step_w: float
    # section 6 wear term: kg of fuel per % of fade (0 = fuel only, today's DP) and the
    # EMS's fade estimate's inputs (gateway/ems/wear.py)
    wear_weight_kg_pct: float = 0.0
    wear_n_parallel: float = 1.0
    wear_cell_capacity_ah: float = 1.0
    wear_temp_k: float = 298.15
    wear_cycle_fade_pct: float = 0.0

    @property
    def n_intervals(self) -> int:
        return -(-self.load_w.shape[0] // self.interval_ticks)

    def tables(self) -> DpTables:
        """The record the compiled DP functions read."""
        return DpTables(self.load_w, int(self.interval_ticks), self.apu_power_w, self.fuel_cum_kg,
                        self.next_state, self.band_soc, self.band_table, self.soc_grid, self.demand_w,
                        float(self.cell_v_limit), float(self.dt_s), float(self.penalty_kg_per_frac),
                        float(self.soc_grid[0]), float(self.soc_step), float(self.apu_state_step_w),
                        float(self.wear_weight_kg_pct), float(self.wear_n_parallel),
                        float(self.wear_cell_capacity_ah), float(self.wear_temp_k),
                        float(self.wear_cycle_fade_pct))

    @property
    def n_states(self) -> int:
        return self.apu_power_w.shape[0]


@njit(cache=True)
def apu_index(apu_state: int, power_w: float, step_w: float, n_states: int) -> int:
    """Snap a plant APU state (state machine + power) to the DP's APU index."""
    if apu_state == APU_OFF:
        return 0
    if apu_state == APU_STARTING:
        return 1
    j = int(power_w / step_w + 0.5)
    if j > n_states - 3:
        j = n_states - 3
    return 2 + j


@njit(cache=True)
def _apu_tables(pl_pr, scratch, demand_w, step_w, n_states, n_ticks, dt_s,
                start_timer_s, power_out, fuel_out, next_out) -> None:
    """Run the plant's APU state machine one interval from each representative state.

    The fuel is the plant's own (``apu_fuel_kg``: locus, transient penalty and each start's
    enrichment fuel); on a cranking tick the power entry is minus the starter's draw, so the
    battery in ``interval_soc_drop`` supplies the crank as the plant's battery does.
    """
    st = scratch[0]
    for x in range(n_states):
        for u in range(demand_w.shape[0]):
            st.apu_fired = 0
            st.apu_cranking = 0
            if x == 0:
                st.apu_state = APU_OFF
                st.apu_timer_s = 0.0
                st.apu_power_w = 0.0
            elif x == 1:
                st.apu_state = APU_STARTING
                st.apu_timer_s = start_timer_s
                st.apu_power_w = 0.0
            else:
                st.apu_state = APU_RUNNING
                st.apu_timer_s = 0.0
                st.apu_power_w = (x - 2) * step_w
            fuel = 0.0
            for t in range(n_ticks):
                prev = st.apu_power_w
                p = apu_advance(st, pl_pr[0], demand_w[u], dt_s)
                st.apu_power_w = p  # plant_step stores the delivered power the same way
                fuel += apu_fuel_kg(st, pl_pr[0], p, prev, dt_s)
                power_out[x, u, t] = p - (pl_pr[0].apu_crank_w if st.apu_cranking == 1 else 0.0)
                fuel_out[x, u, t] = fuel
                next_out[x, u, t] = apu_index(st.apu_state, p, step_w, n_states)


@njit(cache=True)
def _starting_timer(pl_pr, scratch, demand_w: float, n_ticks: int, dt_s: float) -> float:
    st = scratch[0]
    st.apu_state = APU_OFF
    st.apu_timer_s = 0.0
    st.apu_power_w = 0.0
    for _ in range(n_ticks):
        st.apu_power_w = apu_advance(st, pl_pr[0], demand_w, dt_s)
    return st.apu_timer_s if st.apu_state == APU_STARTING else 0.0


@njit(cache=True)
def _load_sequence(pl_st, pl_pr, profile_mps, n_ticks, dt_s, soc_frac, out) -> None:
    """Electrical load per tick from plant_step itself (APU off, battery held mid-window)."""
    st = pl_st[0]
    period = profile_mps.shape[0] - 1
    aux = pl_pr[0].aux_power_w
    for t in range(n_ticks):
        st.soc_frac = soc_frac
        st.v_rc_v = 0.0
        plant_step(pl_st, pl_pr, 0.0, profile_mps[t % period + 1], 0.0, dt_s)
        out[t] = st.traction_power_w + aux


@njit(cache=True)
def battery_limits(pr, soc: float):
    """(ocv, r_dis, r_chg, discharge limit W, charge limit W): plant_step's own limits
    (``pack_limits``) with the RC voltage at 0; the 100 % SoC cap per 0.1 s tick is
    irrelevant inside the DP's SoC window."""
    ocv = soc_lookup(pr.ocv_pack_v, soc)
    r_dis, r_chg, p_dis, p_chg = pack_limits(pr, soc, ocv, 0.1)
    return ocv, r_dis, r_chg, p_dis, p_chg


@njit(cache=True)
def interval_soc_drop(pr, ocv, r_dis, r_chg, p_dis, p_chg, load_w, t0, n, apu_w_row,
                      cell_v_limit, dt_s):
    """SoC drop over one interval and whether every tick stays inside the limits."""
    q = 0.0
    ok = True
    for t in range(n):
        p = load_w[t0 + t] - apu_w_row[t]
        if p > 0.0:
            if p > p_dis:
                ok = False
            i = solve_current(ocv, r_dis, p)
            if (ocv - r_dis * i) / pr.n_series - pr.cell_spread_v < cell_v_limit:
                ok = False
        else:
            if p < -p_chg:
                p = -p_chg  # the plant cuts regen (or the APU) at the charge limit
            i = -(-ocv + math.sqrt(ocv * ocv - 4.0 * r_chg * p)) / (2.0 * r_chg)
        q += i
    return q * dt_s / pr.capacity_as, ok


@njit(cache=True)
def interval_fade_pct(pr, t, ocv, r_dis, r_chg, p_chg, t0, n, apu_w_row):
    """Capacity fade (%) the interval's battery currents cause: the EMS's wear estimate
    (``fade_rate_pct_per_s``) on the currents ``interval_soc_drop`` solves."""
    fade = 0.0
    for k in range(n):
        p = t.load_w[t0 + k] - apu_w_row[k]
        if p > 0.0:
            i = solve_current(ocv, r_dis, p)
        else:
            if p < -p_chg:
                p = -p_chg
            i = -(-ocv + math.sqrt(ocv * ocv - 4.0 * r_chg * p)) / (2.0 * r_chg)
        fade += fade_rate_pct_per_s(i, t.wear_n_parallel, t.wear_cell_capacity_ah, t.wear_temp_k,
                                    t.wear_cycle_fade_pct)
    return fade * t.dt_s


@njit(cache=True)
def exact_cost(pr, t, k, soc, x, u, fuel):
    """The DP's stage cost from the exact SoC: fuel, plus the weighted fade when w > 0."""
    if t.wear_weight_kg_pct > 0.0:
        t0 = k * t.interval_ticks
        n = min(t.interval_ticks, t.load_w.shape[0] - t0)
        ocv, r_dis, r_chg, _, p_chg = battery_limits(pr, soc)
        fuel += t.wear_weight_kg_pct * interval_fade_pct(pr, t, ocv, r_dis, r_chg, p_chg, t0, n,
                                                         t.apu_power_w[x, u])
    return fuel


@njit(cache=True)
def exact_transition(pr, t, k, soc, x, u):
    """(next SoC, next APU index, fuel kg, feasible) of the DP model (tables ``t``) at the exact SoC."""
    t0 = k * t.interval_ticks
    n = min(t.interval_ticks, t.load_w.shape[0] - t0)
    ocv, r_dis, r_chg, p_dis, p_chg = battery_limits(pr, soc)
    drop, ok = interval_soc_drop(pr, ocv, r_dis, r_chg, p_dis, p_chg, t.load_w, t0, n,
                                 t.apu_power_w[x, u], t.cell_v_limit, t.dt_s)
    return soc - drop, t.next_state[x, u, n - 1], t.fuel_cum_kg[x, u, n - 1], ok


def demand_levels_w(plant: PlantParams, step_w: float) -> np.ndarray:
    lo, hi = plant.apu.min_power_w, plant.apu.max_power_w
    levels = [0.0] + list(np.arange(lo, hi + 0.5 * step_w, step_w))
    if levels[-1] < hi:
        levels.append(hi)
    return np.array([min(v, hi) for v in levels], dtype=np.float64)


def build_model(profile_mps: np.ndarray, plant: PlantParams, dt_s: float, cell_v_limit: float,
                soc_final_min_frac: float, cfg: DpConfig,
                soc_start_frac: float | None = None, wear_weight_kg_pct: float = 0.0) -> DpModel:
    """Tabulate the DP model for ``cfg.horizon_repeats`` repeats of a 10 Hz speed profile.

    The horizon must end at or above ``soc_final_min_frac`` (plus the margin); it starts at
    ``soc_start_frac`` (default: the same SoC) with the APU off. ``wear_weight_kg_pct`` > 0
    adds section 6's wear term to the stage cost (docs/EMS.md).
    """
    soc_target = soc_final_min_frac + cfg.terminal_margin_frac
    pl_pr = make_plant_params(plant)
    ticks_per_cycle = profile_mps.shape[0] - 1
    n_ticks = ticks_per_cycle * cfg.horizon_repeats
    # Load: a copy of the plant that accepts any charge, so regen is not yet clipped.
    load_pr = pl_pr.copy()
    load_pr[0]["i_chg_max_a"] = 1e9
    load_pr[0]["cell_v_max"] = 1e3
    scratch = np.zeros(1, PLANT_STATE_DTYPE)
    plant_init(scratch, load_pr, 0.5, float(profile_mps[0]))
    load = np.zeros(n_ticks)
    _load_sequence(scratch, load_pr, np.ascontiguousarray(profile_mps, dtype=np.float64),
                   n_ticks, dt_s, 0.5, load)
    demand = demand_levels_w(plant, cfg.demand_step_w)
    n_states = 2 + int(round(plant.apu.max_power_w / cfg.apu_state_step_w)) + 1
    n = cfg.interval_ticks
    power = np.zeros((n_states, demand.shape[0], n))
    fuel = np.zeros((n_states, demand.shape[0], n))
    nxt = np.zeros((n_states, demand.shape[0], n), dtype=np.int64)
    plant_init(scratch, pl_pr, 0.5, 0.0)
    timer = _starting_timer(pl_pr, scratch, plant.apu.max_power_w, n, dt_s)
    _apu_tables(pl_pr, scratch, demand, cfg.apu_state_step_w, n_states, n, dt_s, timer,
                power, fuel, nxt)
    h = cfg.soc_step_frac
    below = int(math.floor((soc_target - cfg.soc_min_frac) / h + 1e-9))
    above = int(math.floor((cfg.soc_max_frac - soc_target) / h + 1e-9))
    grid = soc_target + h * np.arange(-below, above + 1)
    nb = int(math.ceil((grid[-1] - grid[0]) / cfg.band_step_frac - 1e-9)) + 1
    band = grid[0] + cfg.band_step_frac * np.arange(max(nb, 2))
    table = np.array([battery_limits(pl_pr[0], float(s)) for s in band])
    return DpModel(pl_pr, dt_s, n, load, ticks_per_cycle, demand, power, fuel, nxt, grid, h,
                   band, table, cell_v_limit, soc_target,
                   soc_final_min_frac if soc_start_frac is None else soc_start_frac,
                   cfg.terminal_penalty_kg_per_frac,
                   cfg.apu_state_step_w, wear_weight_kg_pct, float(plant.battery.cells_parallel),
                   plant.battery.cell_capacity_ah, plant.ageing.ambient_k,
                   plant.ageing.initial_cycle_fade_pct)
