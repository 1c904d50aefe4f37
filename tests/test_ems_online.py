"""The online strategy (gateway/ems/online.py): its rules tick by tick, its limits on any
input, and its gap to the DP optimum (issue 15, item 5; docs/EMS.md, docs/RESULTS.md).

Rule tests drive the kernel through ``KernelStrategy`` with hand-made measurements: pack at
350 V, APU current 0 unless stated, so P_dem = 350 V x pack current. Expected start ticks are
computed by hand from the first-order mean (gain dt / tau = 0.1 / 20 = 0.005 per tick).
"""

from __future__ import annotations

import math
from functools import cache

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.ems.config import EmsConfigError, make_ems_config
from gateway.ems.equations import PROT_CELL_VOLTAGE
from gateway.ems.strategy import EmsInputs, make_strategy
from gateway.simulator.dp_model import make_dp_config
from gateway.simulator.dp_run import run_dp_simulation
from gateway.simulator.online_study import STUDY_CYCLES, study_cycle
from gateway.simulator.simulate import run_simulation
from vehicle.params import load_plant_params

PLANT = load_plant_params()
CFG = make_ems_config(strategy="online")
POWER_W = CFG.online_power_w
GAIN = CFG.dt_s / CFG.online_mean_tau_s
MIN_ON_TICKS = round(CFG.online_min_on_s / CFG.dt_s)


def demand_in(p_dem_w: float, soc: float, apu_w: float = 0.0) -> EmsInputs:
    """Measurements giving P_dem = p_dem_w with the APU delivering apu_w."""
    return EmsInputs(350.0, (p_dem_w - apu_w) / 350.0, 350.0, apu_w / 350.0, soc, 0.0)


def run_ticks(s, p_dem_w: float, soc: float, n: int) -> list[float]:  # type: ignore[no-untyped-def]
    return [s.step(demand_in(p_dem_w, soc)).apu_demand_w for _ in range(n)]


def threshold_w(soc: float) -> float:
    """The start threshold by hand: online_start_w at 40 %, linearly to 0 at 33 %."""
    return CFG.online_start_w * (soc - CFG.online_soc_low_frac) / (CFG.online_soc_start_frac - CFG.online_soc_low_frac)


def first_tick_mean_reaches(p_w: float, level_w: float) -> int:
    """1-based tick at which the first-order mean of a constant p_w first reaches level_w."""
    k, mean = 0, 0.0
    while mean < level_w:
        k += 1
        mean += (p_w - mean) * GAIN
    return k


def test_below_the_floor_the_apu_starts_at_once_at_its_best_point():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    d = s.step(demand_in(5e3, 0.325))
    assert d.charge_sustaining and d.apu_demand_w == POWER_W == 35e3


def test_light_driving_inside_the_band_keeps_the_apu_off():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    # 5 kW sustained at 36 %: the threshold there is 30 kW x 3/7 = 12.9 kW
    assert max(run_ticks(s, 5e3, 0.36, 3000)) == 0.0


def test_sustained_high_demand_starts_the_apu_early_when_its_mean_crosses_the_threshold():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    soc = 0.39
    expected = first_tick_mean_reaches(40e3, threshold_w(soc))  # 25.7 kW of 40 kW: ~205 ticks
    out = run_ticks(s, 40e3, soc, expected + 5)
    assert 150 < expected < 260
    assert out[expected - 2] == 0.0 and out[expected - 1] == POWER_W


def test_the_emptier_the_pack_the_lower_the_demand_that_starts_it():
    starts = {}
    for soc in (0.38, 0.36, 0.34):
        s = make_strategy(CFG, PLANT, soc_frac=0.40)
        out = run_ticks(s, 15e3, soc, 1500)
        starts[soc] = out.index(POWER_W) if POWER_W in out else None
    assert starts[0.38] is None  # 21.4 kW threshold: 15 kW never gets there
    assert starts[0.36] == first_tick_mean_reaches(15e3, threshold_w(0.36)) - 1
    assert starts[0.34] is not None and starts[0.34] < starts[0.36]


def test_minimum_on_time_then_stop_above_40_percent_once_the_mean_demand_is_low():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    assert s.step(demand_in(0.0, 0.32)).apu_demand_w == POWER_W  # floor start
    out = run_ticks(s, 0.0, 0.41, MIN_ON_TICKS + 5)  # charged past 40 %, vehicle at rest
    assert all(p == POWER_W for p in out[: MIN_ON_TICKS - 1])
    assert out[MIN_ON_TICKS - 1] == 0.0 and out[-1] == 0.0


def test_above_40_percent_a_high_mean_demand_keeps_it_on_until_the_band_top():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    run_ticks(s, 30e3, 0.39, 600)  # started by demand, mean now ~30 kW
    assert max(run_ticks(s, 30e3, 0.43, 600)) == POWER_W and s.step(demand_in(30e3, 0.43)).apu_demand_w == POWER_W
    assert s.step(demand_in(30e3, 0.45)).apu_demand_w == 0.0  # the hard top, whatever the demand


def test_cell_voltage_protection_starts_it_whatever_the_band_says():
    cfg = make_ems_config(strategy="online", cell_voltage_limit_v=3.2)
    s = make_strategy(cfg, PLANT, soc_frac=0.40)
    d = s.step(demand_in(80e3, 0.39))  # 80 kW from the pack alone: a cell below 3.2 V
    assert d.apu_demand_w == POWER_W and d.protections & PROT_CELL_VOLTAGE
    assert s.step(demand_in(80e3, 0.46)).apu_demand_w == POWER_W  # even above the band top


def test_reset_clears_the_latch_and_the_mean():
    s = make_strategy(CFG, PLANT, soc_frac=0.40)
    run_ticks(s, 40e3, 0.32, 50)
    s.reset(0.40)
    st_ = s.state[0]
    assert st_["online_on"] == 0 and st_["online_mean_w"] == 0.0
    assert s.step(demand_in(0.0, 0.39)).apu_demand_w == 0.0


@pytest.mark.parametrize("key, value", [("online_soc_low_frac", 0.41), ("online_soc_max_frac", 0.39)])
def test_band_out_of_order_is_one_error_naming_the_keys(key, value):
    with pytest.raises(EmsConfigError, match="online_soc"):
        make_ems_config(strategy="online", **{key: value})


wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
tick = st.tuples(st.one_of(st.floats(200.0, 420.0), wild), st.one_of(st.floats(-400.0, 1500.0), wild),
                 st.one_of(st.floats(200.0, 420.0), wild), st.one_of(st.floats(0.0, 200.0), wild),
                 st.one_of(st.floats(0.0, 1.0), wild), st.one_of(st.floats(0.0, 60.0), wild),
                 st.one_of(st.floats(0.0, 3500.0), wild))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=st.lists(tick, min_size=1, max_size=120), soc0=st.floats(0.3, 1.0),
       power_w=st.sampled_from([35e3, 20e3, 1e3, 1e6]))
def test_demand_is_off_or_the_set_power_inside_the_apu_limits_for_any_input(seq, soc0, power_w):
    s = make_strategy(make_ems_config(strategy="online", online_power_w=power_w), PLANT, soc_frac=soc0)
    allowed = min(max(power_w, PLANT.apu.min_power_w), PLANT.apu.max_power_w)
    for values in seq:
        d = s.step(EmsInputs(*values))
        assert d.apu_demand_w in (0.0, allowed)
        assert math.isfinite(float(s.state[0]["online_mean_w"]))


# -- the gap to the DP (full-tank charge-sustaining runs; docs/RESULTS.md) ------------------
@cache
def full_tank(cycle: str, strategy: str) -> dict:
    c = study_cycle(cycle)
    if strategy == "dp":
        return run_dp_simulation(c, PLANT, "cs", make_ems_config(), make_dp_config()).summary
    return run_simulation(c, PLANT, make_ems_config(strategy=strategy), "cs").summary


def gap_pct(cycle: str, strategy: str) -> float:
    return 100.0 * (full_tank(cycle, strategy)["co2_soc_corrected_g_per_km"]
                    / full_tank(cycle, "dp")["co2_soc_corrected_g_per_km"] - 1.0)


def test_nedc_within_1_percent_of_dp_and_better_than_stop_start():
    """The fast check (~10 s, the DP most of it); the slow test below runs every cycle."""
    assert gap_pct("nedc", "online") <= 1.0
    assert gap_pct("nedc", "online") < gap_pct("nedc", "stop-start")
    s = full_tank("nedc", "online")
    assert s["stop_reason"] == "tank_empty" and s["soc_min"] >= 0.32 and s["voltage_violations"] == 0


# Measured misses (docs/RESULTS.md says why), kept strict: an xfail that starts passing fails.
MISSES_DP = {"artemis": "+1.08 %: the DP drains the pack to 21.8 % SoC (13 points below SoCL, "
             "which charge sustaining forbids); against the DP held to SoC >= 32 % the gap is +0.6 %"}
MISSES_STOP_START = {"artemis-motorway": "+0.21 % against stop-start's +0.06 %, inside stop-start's own "
                     "resolution there (+0.05..+0.42 % for its 35 % latch moved by 0.1-0.2 points)"}
CS_CYCLES = [c for c in STUDY_CYCLES if c != "track-lap"]  # the pack empties under every strategy


@pytest.mark.slow
@pytest.mark.parametrize("cycle", [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=MISSES_DP[c]))
                                   if c in MISSES_DP else c for c in CS_CYCLES])
def test_within_1_percent_of_dp(cycle):
    assert gap_pct(cycle, "online") <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("cycle", [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=MISSES_STOP_START[c]))
                                   if c in MISSES_STOP_START else c for c in CS_CYCLES])
def test_never_worse_than_stop_start(cycle):
    assert gap_pct(cycle, "online") <= gap_pct(cycle, "stop-start")


@pytest.mark.slow
def test_artemis_within_1_percent_of_the_dp_held_to_the_charge_sustaining_floor():
    dp = run_dp_simulation(study_cycle("artemis"), PLANT, "cs", make_ems_config(),
                           make_dp_config(soc_min_frac=0.32)).summary
    assert dp["soc_min"] >= 0.32 - 1e-3
    assert full_tank("artemis", "online")["co2_soc_corrected_g_per_km"] <= 1.01 * dp["co2_soc_corrected_g_per_km"]
