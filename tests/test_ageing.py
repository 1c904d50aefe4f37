"""Battery ageing and the cell thermal state of the plant (issue 15, docs/PLANT.md).

The models against hand-computed values and their closed forms; the plant's integration
exact for constant conditions; ageing and temperature observe only (changing them changes
nothing else the plant computes); the simulator's wear fields.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.ems.config import make_ems_config
from gateway.simulator.simulate import run_simulation
from plant_emulator.cycles import load_cycle
from plant_emulator.model.ageing_thermal import ageing_init, ageing_step
from plant_emulator.model.plant_step import PLANT_STATE_DTYPE, make_plant_params
from runtime.config import ConfigError
from vehicle.ageing import (
    calendar_fade_after,
    calendar_stress,
    cycle_fade_after,
    cycle_fade_per_ah,
    cycle_stress,
    wang_b,
)
from vehicle.params import load_plant_params

PLANT = load_plant_params()
AGEING_FIELDS = {"cell_temp_c", "cell_temp_max_c", "cell_ah", "cell_ah_charge", "cell_c_rate_ah_charge",
                 "cycle_fade_pct", "calendar_fade_pct", "soh_frac"}


@pytest.mark.parametrize("c_rate, b", [(0.1, 31630.0), (0.5, 31630.0), (1.25, 26655.5), (2.0, 21681.0),
                                       (4.0, 17307.5), (8.0, 14223.0), (10.0, 15512.0), (30.0, 15512.0)])
def test_wang_b_interpolates_table_3(c_rate, b):
    assert wang_b(c_rate) == pytest.approx(b, rel=1e-12)


def test_cycle_stress_by_hand():
    # 0.5C at 25 degC: B = 31630, Ea = 31700 - 370.3 * 0.5 = 31514.85 J/mol
    assert cycle_stress(0.5, 298.15) == pytest.approx(31630.0 * math.exp(-31514.85 / (8.314 * 298.15)), rel=1e-12)
    # below 0.5C the model is held at 0.5C; the sign of the current does not matter
    assert cycle_stress(0.1, 298.15) == cycle_stress(-0.5, 298.15)
    # hotter and faster age faster
    assert cycle_stress(2.0, 318.15) > cycle_stress(2.0, 298.15) > cycle_stress(0.5, 298.15) * 0.8


@pytest.mark.parametrize("steps", [1, 7, 1000])
def test_cycle_fade_is_exact_for_constant_conditions(steps):
    s = cycle_stress(1.0, 298.15)
    q = 0.0
    for _ in range(steps):
        q = cycle_fade_after(q, s, 2500.0 / steps)
    assert q == pytest.approx(s * 2500.0 ** 0.55, rel=1e-10)


def test_equivalent_throughput_carries_fade_across_a_change_of_stress():
    lo, hi = cycle_stress(0.5, 298.15), cycle_stress(2.0, 313.15)
    q = cycle_fade_after(cycle_fade_after(0.0, lo, 1000.0), hi, 500.0)
    ah_eq = (lo * 1000.0 ** 0.55 / hi) ** (1 / 0.55)
    assert q == pytest.approx(hi * (ah_eq + 500.0) ** 0.55, rel=1e-12)


def test_marginal_fade_is_the_slope():
    s = cycle_stress(1.5, 300.0)
    q = cycle_fade_after(0.0, s, 3000.0)
    h = 1e-3
    slope = (cycle_fade_after(q, s, h) - q) / h
    assert cycle_fade_per_ah(q, s) == pytest.approx(slope, rel=1e-5)
    assert cycle_fade_per_ah(0.0, s) == 0.0


def test_calendar_fade_by_hand_and_exact_in_steps():
    k = calendar_stress(298.15, 0.5)
    assert k == pytest.approx(0.0012571 * 0.60225, rel=1e-12)
    assert calendar_stress(298.15, 1.0) == pytest.approx(0.0012571 * (2.8575 * 0.125 + 0.60225), rel=1e-12)
    q = 0.0
    for _ in range(365):
        q = calendar_fade_after(q, k, 86400.0)
    assert q == pytest.approx(k * math.sqrt(365 * 86400.0), rel=1e-10)  # ~4.2 % in a year


def test_thermal_state_follows_the_lumped_model():
    pr = make_plant_params(PLANT)
    st = np.zeros(1, PLANT_STATE_DTYPE)
    ageing_init(st[0], pr[0])
    n_cells = 112 * 16
    heat_cell_w = 0.3
    for _ in range(6000):  # 600 s at constant heat
        ageing_step(st[0], pr[0], 80.0, heat_cell_w * n_cells, 0.4, 0.1)
    g = PLANT.ageing
    tau = g.cell_mass_kg * g.cell_heat_capacity_j_per_kg_k / g.cell_cooling_w_per_k
    expected = 25.0 + heat_cell_w / g.cell_cooling_w_per_k * (1 - math.exp(-600.0 / tau))
    assert st[0]["cell_temp_c"] == pytest.approx(expected, rel=1e-9)
    assert st[0]["cell_ah"] == pytest.approx(80.0 / 16 * 600 / 3600, rel=1e-9)
    assert st[0]["soh_frac"] < 1 - (g.initial_cycle_fade_pct + g.initial_calendar_fade_pct) / 100


def test_ageing_observes_only():
    """Other ageing and thermal settings change no other plant output, bit for bit."""
    cyc = load_cycle("nedc")
    base = run_simulation(cyc, PLANT, make_ems_config(), "cs", max_steps=20_000)
    other = load_plant_params(overrides=["ageing.ambient_temp_c=45", "ageing.cell_cooling_w_per_k=0.01",
                                         "ageing.initial_cell_ah_throughput=10"])
    hot = run_simulation(cyc, other, make_ems_config(), "cs", max_steps=20_000)
    for name in base.trace:
        assert np.array_equal(base.trace[name], hot.trace[name]), name
    for name in PLANT_STATE_DTYPE.names:
        if name not in AGEING_FIELDS:
            assert base.plant_state[0][name] == hot.plant_state[0][name], name
    assert hot.summary["cell_temperature_max_c"] > base.summary["cell_temperature_max_c"] + 20.0
    assert hot.summary["cycle_fade_pct"] > base.summary["cycle_fade_pct"]


def test_simulate_reports_wear_and_stop_start_wears_more():
    cyc = load_cycle("nedc")
    out = {}
    for strategy in ("adaptive", "stop-start"):
        s = run_simulation(cyc, PLANT, make_ems_config(strategy=strategy), "cs", max_steps=60_000).summary
        assert s["cell_ah_per_100_km"] == pytest.approx(s["cell_ah_throughput"] / s["distance_km"] * 100)
        assert s["capacity_fade_pct_per_1000_km"] == pytest.approx(s["capacity_fade_pct"] / s["distance_km"] * 1000)
        assert 0.0 < s["cycle_fade_pct"] < s["capacity_fade_pct"]
        assert s["soh_end_frac"] < s["soh_start_frac"] < 1.0
        assert 25.0 < s["cell_temperature_max_c"] < 60.0
        out[strategy] = s
    ad, ss = out["adaptive"], out["stop-start"]
    assert ss["cell_ah_per_100_km"] > 1.5 * ad["cell_ah_per_100_km"]
    assert ss["mean_charge_c_rate"] > ad["mean_charge_c_rate"]
    assert ss["cycle_fade_pct_per_1000_km"] > ad["cycle_fade_pct_per_1000_km"]


def test_ageing_settings_are_range_checked_by_name():
    with pytest.raises(ConfigError, match="ageing.cell_cooling_w_per_k"):
        load_plant_params(overrides=["ageing.cell_cooling_w_per_k=-1"])
