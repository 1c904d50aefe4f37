"""``hil simulate --strategy dp``: solve the DP, replay it on the full plant, summarise.

``run_dp`` is the library entry point (tests and ``hil table1`` use it);
``run_dp_simulation`` is what gateway/app/simulate_cli.py calls. The summary has every field
of ``run_simulation``'s, computed from the full-plant replay, plus ``dp_*`` fields: the
DP model's own predicted fuel for one horizon, the solve time and the grids.

Charge-sustaining (``cs``) runs start at the CS entry SoC and tile the DP horizon (one
cycle by default) until the tank is empty; each repeat is SoC-neutral in the DP. In
``aer`` mode the APU stays off, as it does for every strategy in charge-depleting mode.
DP settings come in as ``--set ems.dp_<field>=value`` (see ``DpConfig``). Units: SI.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from gateway.ems.config import EmsConfig
from gateway.simulator.dp import DpSolution, ReplayRun, replay_chunk, solve_dp
from gateway.simulator.dp_model import DpConfig, build_model
from gateway.simulator.loop import STOP_NONE, STOP_STEPS, TRACE_COLUMNS
from gateway.simulator.simulate import (
    CHUNK_STEPS,
    RANGE_TESTS,
    TRACE_EVERY_STEPS,
    SimResult,
    expected_steps,
    new_plant_run,
    new_trace,
    run_simulation,
    summarise,
)
from plant_emulator.cycles import DriveCycle, resample_speed_mps
from vehicle.params import PlantParams

Progress = Callable[[int, int], None]


@dataclass
class DpResult(SimResult):
    solution: DpSolution | None = field(default=None, repr=False)


def solve_for_cycle(cycle: DriveCycle, plant: PlantParams, ems: EmsConfig, dp_cfg: DpConfig,
                    soc_final_min_frac: float, progress: Progress | None = None,
                    soc_start_frac: float | None = None) -> DpSolution:
    profile = np.ascontiguousarray(resample_speed_mps(cycle, ems.dt_s), dtype=np.float64)
    model = build_model(profile, plant, ems.dt_s, ems.cell_voltage_limit_v, soc_final_min_frac,
                        dp_cfg, soc_start_frac, ems.wear_weight_kg_per_pct)
    return solve_dp(model, progress)


def run_dp(cycle: DriveCycle, plant: PlantParams, ems: EmsConfig, dp_cfg: DpConfig, mode: str,
           *, soc_start_frac: float | None = None, soc_final_min_frac: float | None = None,
           max_steps: int | None = None, solution: DpSolution | None = None,
           progress: Progress | None = None) -> DpResult:
    """Solve (unless ``solution`` is given) and replay; ``max_steps`` cuts the run short.

    Each DP horizon must end at or above ``soc_final_min_frac`` (default: the start SoC).
    """
    if mode not in RANGE_TESTS:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(RANGE_TESTS)}")
    if mode == "aer":
        res = run_simulation(cycle, plant, ems, "aer", soc_start_frac=soc_start_frac,
                             max_steps=max_steps, progress=progress)
        res.summary["strategy"] = "dp"
        res.summary["dp_note"] = "charge-depleting: the APU stays off, as for every strategy"
        return DpResult(res.summary, res.trace, res.plant_state, None)
    t0 = time.perf_counter()
    soc0 = soc_start_frac if soc_start_frac is not None else ems.cs_entry_soc_frac
    expected = expected_steps(cycle, plant, mode, ems.dt_s)
    limit = max_steps if max_steps is not None else max(20 * expected, 2_000_000)
    if solution is None:
        n_int = -(-(len(resample_speed_mps(cycle, ems.dt_s)) - 1) // dp_cfg.interval_ticks)
        total_dp = n_int * dp_cfg.horizon_repeats

        def dp_progress(done: int, total: int) -> None:
            if progress is not None:
                progress(done * dp_cfg.interval_ticks, (total_dp * dp_cfg.interval_ticks) + expected)

        target = soc0 if soc_final_min_frac is None else soc_final_min_frac
        solution = solve_for_cycle(cycle, plant, ems, dp_cfg, target, dp_progress, soc0)
    m = solution.model
    offset = m.n_intervals * m.interval_ticks
    profile, pl_pr, pl_st = new_plant_run(cycle, plant, ems.dt_s, soc0)
    trace, trace_row = new_trace(limit)
    tables = m.tables()
    run = ReplayRun(trace, TRACE_EVERY_STEPS, trace_row, -1.0, float(plant.fuel.tank_mass_kg), np.zeros(3))
    code = STOP_NONE
    done = 0
    while code == STOP_NONE:
        n = min(CHUNK_STEPS, limit - done)
        if n <= 0:
            code = STOP_STEPS
            break
        code = replay_chunk(pl_st, pl_pr, profile, n, tables, solution.cost_to_go, run)
        done = int(pl_st[0]["step"])
        if progress is not None:
            progress(offset + done, offset + max(expected, done))
    wall_s = time.perf_counter() - t0
    rows = int(trace_row[0])
    tr = {name: trace[:rows, i].copy() for i, name in enumerate(TRACE_COLUMNS)}
    summary = summarise(cycle, plant, ems, mode, pl_st[0], soc0, code, wall_s)
    summary["strategy"] = "dp"
    summary.update(dp_fields(solution, cycle))
    return DpResult(summary, tr, pl_st, solution)


def dp_fields(sol: DpSolution, cycle: DriveCycle) -> dict[str, Any]:
    m = sol.model
    return {
        "dp_predicted_fuel_kg_per_horizon": sol.predicted_fuel_kg,
        "dp_horizon_km": cycle.distance_m / 1000.0 * (m.load_w.shape[0] // m.ticks_per_cycle),
        "dp_solve_s": sol.solve_s,
        "dp_grid": {"soc_nodes": int(m.soc_grid.shape[0]), "soc_step_frac": m.soc_step,
                    "soc_window_frac": [float(m.soc_grid[0]), float(m.soc_grid[-1])],
                    "apu_states": m.n_states, "demands": int(m.demand_w.shape[0]),
                    "interval_s": m.interval_ticks * m.dt_s},
    }


def run_dp_simulation(cycle: DriveCycle, plant: PlantParams, mode: str, ems: EmsConfig,
                      dp_cfg: DpConfig, progress: Progress | None = None,
                      soc_start_frac: float | None = None) -> SimResult:
    """What ``hil simulate --strategy dp`` runs (a ``DpResult``, typed as its base)."""
    res = run_dp(cycle, plant, ems, dp_cfg, mode, soc_start_frac=soc_start_frac,
                 progress=progress)
    res.summary["dp_config"] = asdict(dp_cfg)
    return res
