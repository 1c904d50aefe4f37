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
