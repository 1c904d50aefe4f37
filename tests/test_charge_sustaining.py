"""Issue 14: the adaptive EMS sustains charge on every cycle where stop-start can; issue 15:
so does the online strategy.

Full-tank charge-sustaining runs (40 % SoC until 30 L are used) of the adaptive EMS, the
online strategy and stop-start on the paper's cycles and the demanding ones
(plant_emulator/cycles). Wherever stop-start holds charge (never more than 3 %-points below
SoCL, no step below 2.1 V, no unmet traction), the adaptive EMS and the online strategy
must too. About 1 s per run on this machine.
"""

from __future__ import annotations

from functools import cache

import pytest

from gateway.ems.config import make_ems_config
from gateway.simulator.simulate import run_simulation
from plant_emulator.cycles import DEMANDING_CYCLES, PAPER_CYCLES, load_cycle
from vehicle.params import load_plant_params

PLANT = load_plant_params()
SOCL = make_ems_config().socl_frac
ALLOWED_BELOW_SOCL = 0.03  # issue 14: "never more than 3 %-points below SoCL"


@cache
def full_tank(cycle: str, strategy: str, charge_recovery: int = 1) -> dict:
    cfg = make_ems_config(strategy=strategy, charge_recovery=charge_recovery)
    return run_simulation(load_cycle(cycle), PLANT, cfg, "cs").summary


def holds_charge(s: dict) -> bool:
    return (s["soc_min"] >= SOCL - ALLOWED_BELOW_SOCL and s["voltage_violations"] == 0
            and s["unmet_traction_kwh"] == 0.0)


@pytest.mark.parametrize("strategy", ["adaptive", "online"])
@pytest.mark.parametrize("cycle", PAPER_CYCLES + DEMANDING_CYCLES)
def test_holds_charge_wherever_stop_start_does(cycle, strategy):
    ss = full_tank(cycle, "stop-start")
    ad = full_tank(cycle, strategy)
    assert ad["stop_reason"] == "tank_empty"
    if holds_charge(ss):
        assert ad["soc_min"] >= SOCL - ALLOWED_BELOW_SOCL, f"{cycle}: {strategy} fell to {ad['soc_min']:.3f}"
        assert ad["voltage_violations"] == 0 and ad["min_cell_voltage_v"] >= 2.1
        assert ad["unmet_traction_kwh"] == 0.0
        assert ad["soc_max"] <= 0.80  # sustaining, not filling the pack (US06 ends near 68 %)
    else:
        # Only the track session is beyond the APU: its mean demand exceeds 35 kW, so the
        # pack empties under every strategy; the adaptive EMS then runs the APU flat out
        # (rule 1 and the voltage protection) like stop-start, and so does the online
        # strategy (its floor start, never stopped below 40 %).
        assert cycle == "track-lap"
        assert ad["apu_on_fraction"] > 0.99 and ss["apu_on_fraction"] > 0.99
        assert ad["distance_km"] >= ss["distance_km"] - 1.0


@pytest.mark.parametrize("cycle", ["udds", "artemis-urban", "artemis", "motorway-130-150"])
def test_without_rule3_the_paper_laws_alone_let_the_pack_drain(cycle):
    """The diagnosis of docs/EMS.md, kept as a test: the same runs without rule 3 fall
    more than 3 points below SoCL (rule 2's boost scales with a small demand)."""
    s = full_tank(cycle, "adaptive", charge_recovery=0)
    assert s["soc_min"] < SOCL - ALLOWED_BELOW_SOCL
