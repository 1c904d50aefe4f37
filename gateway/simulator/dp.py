"""Dynamic-programming global optimum of the APU demand, and its replay on the full plant.

``solve_dp`` runs Bellman's backward recursion over the model of ``dp_model.py`` for one
horizon (``horizon_repeats`` repeats of the cycle) with the soft terminal constraint
"final SoC >= initial SoC" (a penalty of ``terminal_penalty_kg_per_frac`` kg per unit SoC
short, 2.6 times the cheapest refill by default, so the DP refills unless a refill would
need a whole APU start for a few kJ). Cost = fuel mass only.

``replay_chunk`` (driven by ``dp_run.run_dp``) then plays the DP's control sequence on the
full plant (``plant_step``, RC pair and all) in a compiled loop: at the start of each
horizon it reads the plant's SoC and APU state and follows the DP's optimal decisions from
there (one-step look-ahead on the stored cost-to-go along the model's own trajectory).
Full-tank charge-sustaining runs tile the horizon: the same cost-to-go serves every
repeat, each SoC-neutral in the model and each starting from the SoC the plant actually
reached, so the model's small error (mainly the RC pair) never accumulates. That replay,
not the DP's own prediction, is what is reported.

Units: W, s, kg; SoC as a fraction.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from gateway.simulator.dp_model import (
    BIG,
    BIG_LIMIT,
    DpModel,
    apu_index,
    exact_cost,
    exact_transition,
    interval_fade_pct,
    interval_soc_drop,
)
from gateway.simulator.loop import STOP_NONE, record_step
from plant_emulator.model.plant_step import plant_step

SOLVE_CHUNK = 64  # intervals per compiled call, between progress reports


@dataclass
class DpSolution:
    model: DpModel
    cost_to_go: np.ndarray = field(repr=False)  # [k, x, i] float32, k = 0..K
    predicted_fuel_kg: float  # the DP model's own optimum from (start SoC, APU off)
    solve_s: float


@njit(cache=True)
def _interp(v_row, s: float, s0: float, h: float, penalty: float) -> float:
    """Linear interpolation of a cost-to-go row.

    Above the grid the SoC is clamped to the top node (the charge is lost: conservative);
    below it the bottom value plus ``penalty`` per unit SoC short (a soft floor, as steep
    as the terminal constraint). BIG next to a node with no feasible decision.
    """
    n = v_row.shape[0]
    x = (s - s0) / h
    extra = 0.0
    if x < 0.0:
        extra = -x * h * penalty
        x = 0.0
    elif x > n - 1:
        x = n - 1.0
    j = int(x)
    if j >= n - 1:
        j = n - 2
    w = x - j
    a = v_row[j]
    b = v_row[j + 1]
    if a >= BIG_LIMIT or b >= BIG_LIMIT:
        return BIG
    return a + w * (b - a) + extra


@njit(cache=True, fastmath=True)
def _backward(pr, t, k_hi, k_lo, v) -> None:
    """Fill v[k] for k = k_hi - 1 down to k_lo from v[k + 1] (tables ``t``)."""
    load_w, interval_ticks, apu_power_w = t.load_w, t.interval_ticks, t.apu_power_w
    fuel_cum_kg, next_state, band_soc, band_table = t.fuel_cum_kg, t.next_state, t.band_soc, t.band_table
    grid, cell_v_limit, dt_s, penalty = t.soc_grid, t.cell_v_limit, t.dt_s, t.penalty_kg_per_frac
    n_x = apu_power_w.shape[0]
    n_u = apu_power_w.shape[1]
    nb = band_soc.shape[0]
    n_soc = grid.shape[0]
    s0 = grid[0]
    h = grid[1] - grid[0]
    bh = band_soc[1] - band_soc[0]
    drop = np.empty((n_x, n_u, nb))
    ok = np.empty((n_x, n_u, nb), dtype=np.bool_)
    wear_w = t.wear_weight_kg_pct
    wear = np.zeros((n_x, n_u, nb))  # weighted fade per interval, only when wear_w > 0
    band_of = np.empty(n_soc, dtype=np.int64)
    band_w = np.empty(n_soc)
    best = np.empty(n_soc)
    inv_h = 1.0 / h
    top = n_soc - 1.0
    for i in range(n_soc):
        fb = (grid[i] - band_soc[0]) / bh
        bi = int(fb)
        if bi > nb - 2:
            bi = nb - 2
        band_of[i] = bi
        band_w[i] = fb - bi
    for k in range(k_hi - 1, k_lo - 1, -1):
        t0 = k * interval_ticks
        n = min(interval_ticks, load_w.shape[0] - t0)
        for b in range(nb):
            ocv = band_table[b, 0]
            for x in range(n_x):
                for u in range(n_u):
                    d, f = interval_soc_drop(pr, ocv, band_table[b, 1], band_table[b, 2],
                                             band_table[b, 3], band_table[b, 4], load_w, t0, n,
                                             apu_power_w[x, u], cell_v_limit, dt_s)
                    drop[x, u, b] = d
                    ok[x, u, b] = f
                    if wear_w > 0.0:
                        wear[x, u, b] = wear_w * interval_fade_pct(
                            pr, t, ocv, band_table[b, 1], band_table[b, 2], band_table[b, 4], t0, n,
                            apu_power_w[x, u])
        for x in range(n_x):
            for i in range(n_soc):
                best[i] = BIG
            for u in range(n_u):
                xn = next_state[x, u, n - 1]
                fuel = fuel_cum_kg[x, u, n - 1]
                nxt = v[k + 1, xn]
                all_ok = True
                for b in range(nb):
                    all_ok = all_ok and ok[x, u, b]
                for i in range(n_soc):
                    b = band_of[i]
                    if not all_ok and not ok[x, u, b]:
                        continue
                    d0 = drop[x, u, b]
                    sn = grid[i] - (d0 + band_w[i] * (drop[x, u, b + 1] - d0))
                    # inlined _interp (this loop is the DP's hot spot)
                    xf = (sn - s0) * inv_h
                    extra = 0.0
                    if xf < 0.0:
                        extra = -xf * h * penalty
                        xf = 0.0
                    elif xf > top:
                        xf = top
                    j = int(xf)
                    if j > n_soc - 2:
                        j = n_soc - 2
                    va = nxt[j]
                    vb = nxt[j + 1]
                    c = fuel + va + (xf - j) * (vb - va) + extra
                    if wear_w > 0.0:
                        w0 = wear[x, u, b]
                        c += w0 + band_w[i] * (wear[x, u, b + 1] - w0)
                    if c < best[i] and va < BIG_LIMIT and vb < BIG_LIMIT:
                        best[i] = c
            for i in range(n_soc):
                v[k, x, i] = best[i]


def solve_dp(model: DpModel, progress: Callable[[int, int], None] | None = None) -> DpSolution:
    """Backward recursion over the whole horizon; ``progress(done, total)`` in intervals."""
    t_start = time.perf_counter()
    k_total = model.n_intervals
    n_x = model.n_states
    v = np.empty((k_total + 1, n_x, model.soc_grid.shape[0]), dtype=np.float32)
    short = np.maximum(model.soc_target - model.soc_grid, 0.0)
    v[k_total, :, :] = (model.penalty_kg_per_frac * short)[None, :]
    pr = model.plant_params[0]
    tables = model.tables()
    k_hi = k_total
    while k_hi > 0:
        k_lo = max(0, k_hi - SOLVE_CHUNK)
        _backward(pr, tables, k_hi, k_lo, v)
        k_hi = k_lo
        if progress is not None:
            progress(k_total - k_hi, k_total)
    predicted = _interp(v[0, 0], model.soc_start, model.soc_grid[0], model.soc_step,
                        model.penalty_kg_per_frac)
    return DpSolution(model, v, float(predicted), time.perf_counter() - t_start)


@njit(cache=True)
def best_decision(pr, t, k, soc, x, v) -> int:
    """Index of the optimal demand at interval k from the exact state (soc, x); cost-to-go ``v``."""
    best = BIG
    best_u = -1
    n_u = t.apu_power_w.shape[1]
    for u in range(n_u):
        sn, xn, fuel, ok = exact_transition(pr, t, k, soc, x, u)
        if not ok:
            continue
        fuel = exact_cost(pr, t, k, soc, x, u, fuel)
        val = _interp(v[k + 1, xn], sn, t.soc_grid_start, t.soc_step, t.penalty_kg_per_frac)
        if val >= BIG_LIMIT:
            continue
        if fuel + val < best:
            best = fuel + val
            best_u = u
    if best_u < 0:
        # Outside everything the DP can recover from: charge as hard as possible.
        best_u = n_u - 1
    return best_u


class ReplayRun(NamedTuple):
    """The replay's trace and stop conditions (``record_step``'s), and its running decision."""

    trace: np.ndarray
    trace_every: int
    trace_row: np.ndarray  # [rows written]
    stop_soc_frac: float
    stop_fuel_kg: float
    current: np.ndarray  # [demand in force W, model SoC, model APU index]


@njit(cache=True)
def replay_chunk(pl_st, pl_pr, profile_mps, n_steps, t, v, run) -> int:
    """Plant ticks with the DP's decisions.

    At the start of every horizon the DP state is read from the plant (SoC, snapped APU
    state); within the horizon the decisions follow the DP model's own trajectory from
    there (the DP's control sequence, open loop), so model error cannot trigger spurious
    corrections; the next horizon starts from whatever the plant reached. Tables ``t``,
    cost-to-go ``v``; ``run`` (a :class:`ReplayRun`) holds the trace, the stop conditions and
    ``current`` = [demand in force, model SoC, model APU index].
    """
    s = pl_st[0]
    pr = pl_pr[0]
    period = profile_mps.shape[0] - 1
    horizon = t.load_w.shape[0]
    n_x = t.apu_power_w.shape[0]
    interval_ticks, dt, current = t.interval_ticks, t.dt_s, run.current
    for _ in range(n_steps):
        pos = s.step % horizon
        if pos == 0:
            current[1] = s.soc_frac
            current[2] = apu_index(s.apu_state, s.apu_power_w, t.apu_state_step_w, n_x)
        if pos % interval_ticks == 0:
            k = pos // interval_ticks
            x = int(current[2])
            u = best_decision(pr, t, k, current[1], x, v)
            sn, xn, _, _ = exact_transition(pr, t, k, current[1], x, u)
            current[0] = t.demand_w[u]
            current[1] = sn
            current[2] = xn
        demand = current[0]
        plant_step(pl_st, pl_pr, demand, profile_mps[s.step % period + 1], 0.0, dt)
        # P_dem as the EMS measures it (Fig. 6); the DP has no trailing window (-1)
        code = record_step(s, s.pack_voltage_v * s.pack_current_a + s.apu_power_w, demand, -1,
                           run.trace, run.trace_every, run.trace_row, run.stop_soc_frac, run.stop_fuel_kg)
        if code != STOP_NONE:
            return code
    return STOP_NONE


def model_rollout(sol: DpSolution, soc_start: float) -> tuple[float, float, np.ndarray]:
    """Follow the DP's decisions in its own model: (fuel kg, final SoC, demand sequence)."""
    m = sol.model
    pr = m.plant_params[0]
    tables = m.tables()
    soc, x, fuel = soc_start, 0, 0.0
    seq = np.zeros(m.n_intervals)
    for k in range(m.n_intervals):
        u = best_decision(pr, tables, k, soc, x, sol.cost_to_go)
        soc, x, f, _ = exact_transition(pr, tables, k, soc, x, u)
        fuel += f
        seq[k] = m.demand_w[u]
    return fuel, soc, seq
