"""The DP with section 6's wear term (issue 15 item 3): cost = fuel + w x fade.

Exact against brute force on a tiny problem with the wear priced; weight 0 never reads the
wear inputs (today's DP bit for bit); a weight lowers the optimum's throughput and fade.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gateway.ems.config import make_ems_config
from gateway.simulator.dp import solve_dp
from gateway.simulator.dp_model import build_model, exact_cost, exact_transition, make_dp_config
from gateway.simulator.dp_run import run_dp
from plant_emulator.cycles import DriveCycle, load_cycle, resample_speed_mps
from vehicle.params import load_plant_params

PLANT = load_plant_params()
EMS = make_ems_config()


def _tiny_model(wear_weight: float, soc_final_min: float = 0.45):
    # 6 s: a hard launch, then a cruise; 6 decisions of 1 s; a terminal cost linear in the SoC
    t = np.arange(7.0)
    v = np.array([0.0, 4.0, 8.0, 12.0, 14.0, 14.0, 14.0])
    profile = resample_speed_mps(DriveCycle("tiny", t, v, "test"), EMS.dt_s)
    cfg = make_dp_config(soc_min_frac=0.05, soc_max_frac=0.95, soc_step_frac=2e-5, demand_step_w=16000.0,
                         terminal_penalty_kg_per_frac=5.0)
    return build_model(profile, PLANT, EMS.dt_s, 2.1, soc_final_min, cfg, soc_start_frac=0.40,
                       wear_weight_kg_pct=wear_weight)


def _brute_force(m) -> tuple[float, tuple[int, ...]]:
    pr = m.plant_params[0]
    t = m.tables()
    best, best_seq = np.inf, tuple[int, ...]()
    for seq in itertools.product(range(m.demand_w.shape[0]), repeat=m.n_intervals):
        soc, x, cost = 0.40, 0, 0.0
        for k, u in enumerate(seq):
            sn, xn, fuel, ok = exact_transition(pr, t, k, soc, x, u)
            assert ok
            cost += exact_cost(pr, t, k, soc, x, u, fuel)
            soc, x = sn, xn
        total = cost + m.penalty_kg_per_frac * max(m.soc_target - soc, 0.0)
        if total < best:
            best, best_seq = total, seq
    return best, best_seq


def test_dp_with_wear_equals_brute_force_on_a_tiny_problem():
    fuel_only, fuel_seq = _brute_force(_tiny_model(0.0))
    m = _tiny_model(5.0e4)  # large enough to move a 6 s problem's optimum
    brute, brute_seq = _brute_force(m)
    assert brute_seq != fuel_seq and brute > fuel_only
    sol = solve_dp(m)
    assert sol.predicted_fuel_kg == pytest.approx(brute, rel=1e-4)
    pr, t = m.plant_params[0], m.tables()
    # the DP's own decisions, step by step from the exact state, are brute force's
    soc, x, seq = 0.40, 0, []
    from gateway.simulator.dp import best_decision

    for k in range(m.n_intervals):
        u = best_decision(pr, t, k, soc, x, sol.cost_to_go)
        seq.append(u)
        soc, x, _, _ = exact_transition(pr, t, k, soc, x, u)
    assert tuple(seq) == brute_seq


def test_zero_wear_weight_never_reads_the_wear_inputs():
    clean = _tiny_model(0.0)
    poisoned = _tiny_model(0.0)
    poisoned.wear_n_parallel = poisoned.wear_cell_capacity_ah = np.nan
    poisoned.wear_temp_k = poisoned.wear_cycle_fade_pct = np.nan
    a, b = solve_dp(clean), solve_dp(poisoned)
    assert np.array_equal(a.cost_to_go, b.cost_to_go)
    assert a.predicted_fuel_kg == b.predicted_fuel_kg


def test_a_wear_weight_lowers_the_optimums_throughput_and_fade():
    c = load_cycle("nedc")
    cut = c.time_s <= 780.0  # the four urban ECE-15 parts: 3.1 km
    cyc = DriveCycle("nedc[0:780]", c.time_s[cut], c.speed_mps[cut], c.source)
    out = {}
    for w in (0.0, 300.0):
        res = run_dp(cyc, PLANT, make_ems_config(wear_weight_kg_per_pct=w), make_dp_config(), "cs",
                     max_steps=4 * 7800)
        out[w] = res.summary
    fuel, wear = out[0.0], out[300.0]
    assert wear["cell_ah_per_100_km"] < 0.7 * fuel["cell_ah_per_100_km"]
    assert wear["cycle_fade_pct_per_1000_km"] < 0.7 * fuel["cycle_fade_pct_per_1000_km"]
    assert wear["co2_soc_corrected_g_per_km"] >= fuel["co2_soc_corrected_g_per_km"]
    assert wear["voltage_violations"] == 0 and wear["unmet_traction_kwh"] == 0.0
