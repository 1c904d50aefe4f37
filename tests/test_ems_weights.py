"""Section 6 weights in the EMS cost: 0 is the paper's EMS, and a weight changes decisions.

The wear weight's effect (capacity fade priced in kg of fuel) is tested with the ageing
model; here the interface both weights share, and the emissions-zone weight's effect.
"""

from __future__ import annotations

import numpy as np
import pytest

from gateway.ems.config import EmsConfigError, make_ems_config
from gateway.ems.strategy import EmsInputs, make_strategy
from gateway.simulator.simulate import run_simulation
from plant_emulator.cycles import load_cycle
from vehicle.params import load_plant_params

PLANT = load_plant_params()


def test_zero_weights_are_the_paper_cost_bit_for_bit():
    base = run_simulation(load_cycle("nedc"), PLANT, make_ems_config(), "cs", max_steps=30_000)
    zero = run_simulation(load_cycle("nedc"), PLANT,
                          make_ems_config(wear_weight_kg_per_pct=0.0, zone_weight=0.0), "cs",
                          max_steps=30_000)
    for name in base.trace:
        assert np.array_equal(base.trace[name], zero.trace[name]), name


def test_an_emissions_zone_weight_moves_fuel_out_of_the_zone():
    """Fuel burned now weighs (1 + w): over the same stretch the EMS burns less of it."""
    paper = run_simulation(load_cycle("nedc"), PLANT, make_ems_config(), "cs", max_steps=30_000)
    zone = run_simulation(load_cycle("nedc"), PLANT, make_ems_config(zone_weight=3.0), "cs",
                          max_steps=30_000)
    assert zone.summary["fuel_kg"] < 0.95 * paper.summary["fuel_kg"]
    assert zone.summary["soc_end"] < paper.summary["soc_end"]
    # the section 3.5 protections still hold the pack
    assert zone.summary["voltage_violations"] == 0


def test_weights_change_between_ticks_and_bad_values_change_nothing():
    strat = make_strategy(make_ems_config(), PLANT, 0.40)
    assert strat.weights() == (0.0, 0.0)
    strat.set_weights(2.5, 1.0)
    assert strat.weights() == (2.5, 1.0)
    for bad in ((-1.0, 0.0), (0.0, float("nan")), (1e9, 0.0), (0.0, 101.0)):
        with pytest.raises(ValueError, match="ems\\."):
            strat.set_weights(*bad)
        assert strat.weights() == (2.5, 1.0)
    decision = strat.step(EmsInputs(300.0, 10.0, 300.0, 0.0, 0.40))
    assert 0.0 <= decision.apu_demand_w <= PLANT.apu.max_power_w


@pytest.mark.parametrize("key, value", [("wear_weight_kg_per_pct", -0.1), ("zone_weight", 1e6)])
def test_weight_settings_are_range_checked_by_name(key, value):
    with pytest.raises(EmsConfigError, match=key):
        make_ems_config(**{key: value})


# -- the wear weight (issue 15 item 2: gateway/ems/wear.py, docs/EMS.md) -----------------------

def _run_with_params(cfg, mutate, steps=30_000):
    """run_simulation's loop with the EMS parameter record changed by ``mutate`` first."""
    from gateway.ems.config import build_ems_params, new_ems_state
    from gateway.ems.equations import ems_init
    from gateway.simulator.loop import TRACE_COLUMNS, run_chunk
    from gateway.simulator.simulate import TRACE_EVERY_STEPS, new_plant_run, new_trace

    profile, pl_pr, pl_st = new_plant_run(load_cycle("nedc"), PLANT, cfg.dt_s, 0.40)
    em_pr = build_ems_params(cfg, PLANT)
    mutate(em_pr[0])
    em_st = new_ems_state()
    ems_init(em_st, em_pr, 0.40)
    trace, row = new_trace(steps)
    run_chunk(em_st, em_pr, pl_st, pl_pr, profile, steps, -1.0, -1.0, trace, TRACE_EVERY_STEPS, row)
    return {name: trace[: row[0], i].copy() for i, name in enumerate(TRACE_COLUMNS)}


@pytest.mark.parametrize("strategy", ["adaptive", "ecms"])
def test_zero_wear_weight_never_reads_the_wear_estimate(strategy):
    """Weight 0 is the paper bit for bit: with the fade estimate's inputs set to NaN the
    decisions do not change, so the wear code is never on the weight-0 path."""
    cfg = make_ems_config(strategy=strategy)
    clean = _run_with_params(cfg, lambda r: None)

    def poison(r):
        for key in ("wear_n_parallel", "wear_cell_capacity_ah", "wear_temp_k", "wear_cycle_fade_pct"):
            r[key] = np.nan

    poisoned = _run_with_params(cfg, poison)
    for name in clean:
        assert np.array_equal(clean[name], poisoned[name]), name


def test_fade_rate_is_the_plant_models_slope():
    from gateway.ems.wear import fade_rate_pct_per_s
    from vehicle.ageing import cycle_fade_after, cycle_stress

    q0 = PLANT.ageing.initial_cycle_fade_pct
    temp_k = PLANT.ageing.ambient_k
    for pack_a in (-95.0, 10.0, 60.0, 400.0):
        rate = fade_rate_pct_per_s(pack_a, 16.0, PLANT.battery.cell_capacity_ah, temp_k, q0)
        i_cell = abs(pack_a) / 16.0
        dt = 1e-3
        step = cycle_fade_after(q0, cycle_stress(i_cell / PLANT.battery.cell_capacity_ah, temp_k),
                                i_cell * dt / 3600.0) - q0
        assert rate == pytest.approx(step / dt, rel=1e-5)
    assert fade_rate_pct_per_s(0.0, 16.0, 2.367, temp_k, q0) == 0.0
    # per Ah the marginal fade scales as S(c)^(1/0.55): at 25 degC Wang's B falls with the rate
    # about as fast as the activation energy does, so 2.5C fades ~20 % less per Ah than
    # 0.5C, and 10C ~4.8 times more than 2C (pulls of traction power)
    def per_ah(c_rate):
        pack_a = c_rate * PLANT.battery.cell_capacity_ah * 16.0
        return fade_rate_pct_per_s(pack_a, 16.0, PLANT.battery.cell_capacity_ah, temp_k, q0) / pack_a

    def ratio(c1, c2):
        return (cycle_stress(c1, temp_k) / cycle_stress(c2, temp_k)) ** (1 / 0.55)

    assert per_ah(2.5) / per_ah(0.5) == pytest.approx(ratio(2.5, 0.5), rel=1e-9)
    assert 0.7 < ratio(2.5, 0.5) < 0.9
    assert per_ah(10.0) / per_ah(2.0) == pytest.approx(ratio(10.0, 2.0), rel=1e-9)
    assert ratio(10.0, 2.0) > 4.0


def test_wear_term_is_added_to_every_trial_cost():
    """One tick from the same state: each finite trial cost rises by exactly w * fade rate."""
    from gateway.ems.wear import fade_rate_pct_per_s
    from vehicle.lookup import soc_lookup

    inputs = EmsInputs(330.0, 60.0, 330.0, 0.0, 0.36, 15.0)
    costs = []
    for w in (0.0, 200.0):
        strat = make_strategy(make_ems_config(wear_weight_kg_per_pct=w), PLANT, 0.36)
        for _ in range(50):
            strat.step(inputs)
        costs.append((strat.state[0]["trial_cost"].copy(), strat.state[0]["trial_w"].copy(), strat))
    (c0, p0, s0), (c1, p1, s1) = costs
    assert np.array_equal(p0, p1)
    voc = soc_lookup(s0.params[0]["ocv_pack_v"], 0.36)
    p_dem = float(s0.state[0]["out_p_dem_w"])
    finite = np.isfinite(c0)
    assert finite.any()
    for c_paper, c_wear, trial in zip(c0[finite], c1[finite], p0[finite], strict=True):
        rate = fade_rate_pct_per_s((p_dem - trial) / voc, 16.0, PLANT.battery.cell_capacity_ah,
                                   PLANT.ageing.ambient_k, PLANT.ageing.initial_cycle_fade_pct)
        assert c_wear - c_paper == pytest.approx(200.0 * rate, rel=1e-9, abs=1e-18)


@pytest.mark.parametrize("strategy", ["adaptive", "ecms"])
def test_a_wear_weight_lowers_throughput_and_fade_for_some_fuel(strategy):
    """150,000 ticks (~12 NEDC): the weight trades fuel (SoC-corrected) for cell wear."""
    runs = {w: run_simulation(load_cycle("nedc"), PLANT,
                              make_ems_config(strategy=strategy, wear_weight_kg_per_pct=w), "cs",
                              max_steps=150_000).summary for w in (0.0, 1000.0)}
    paper, wear = runs[0.0], runs[1000.0]
    assert wear["cell_ah_per_100_km"] < 0.9 * paper["cell_ah_per_100_km"]
    assert wear["capacity_fade_pct_per_1000_km"] < 0.95 * paper["capacity_fade_pct_per_1000_km"]
    if strategy == "adaptive":  # the paper's EMS pays for it in fuel
        assert wear["co2_soc_corrected_g_per_km"] > paper["co2_soc_corrected_g_per_km"]
    else:  # the SoC-feedback ECMS chatters less with it: fewer starts, less fuel (RESULTS.md)
        assert wear["apu_starts"] < 0.5 * paper["apu_starts"]
    assert wear["voltage_violations"] == 0 and wear["unmet_traction_kwh"] == 0.0
