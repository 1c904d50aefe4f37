"""Hypothesis properties of the EMS: limits hold for any input, rules fire when they must."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.ems.config import make_ems_config
from gateway.ems.equations import PROT_MAX_APU, predicted_cell_voltage
from gateway.ems.strategy import EmsInputs, make_strategy
from vehicle.params import load_plant_params

PLANT = load_plant_params()
APU_MAX_W = PLANT.apu.max_power_w

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
plausible_v = st.floats(200.0, 420.0)
tick_inputs = st.tuples(
    st.one_of(plausible_v, wild),  # pack voltage
    st.one_of(st.floats(-400.0, 1200.0), wild),  # pack current
    st.one_of(plausible_v, wild),  # dc bus voltage
    st.one_of(st.floats(0.0, 200.0), wild),  # apu current
    st.one_of(st.floats(0.0, 1.0), wild),  # soc
    st.one_of(st.floats(0.0, 60.0), wild),  # speed
    st.one_of(st.floats(0.0, 3500.0), wild),  # charger
)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("strategy, wear", [("adaptive", 0.0), ("load-following", 0.0), ("stop-start", 0.0),
                                            ("ecms", 0.0), ("online", 0.0), ("adaptive", 1000.0), ("ecms", 1000.0)])
@SETTINGS
@given(seq=st.lists(tick_inputs, min_size=1, max_size=80), soc0=st.floats(0.3, 1.0))
def test_demand_always_within_apu_limits(strategy, wear, seq, soc0):
    s = make_strategy(make_ems_config(strategy=strategy, wear_weight_kg_per_pct=wear), PLANT, soc_frac=soc0)
    for values in seq:
        d = s.step(EmsInputs(*values))
        assert 0.0 <= d.apu_demand_w <= APU_MAX_W
        assert math.isfinite(d.apu_demand_w)
        # the APU runs at 0 or within [min, max]
        assert d.apu_demand_w == 0.0 or d.apu_demand_w >= PLANT.apu.min_power_w - 1e-9


@SETTINGS
@given(
    history=st.lists(st.floats(-40e3, 80e3), min_size=0, max_size=250),
    p_dem=st.floats(APU_MAX_W, 300e3),
    soc=st.floats(0.2, 0.4),
)
def test_max_apu_rule(history, p_dem, soc):
    s = make_strategy(make_ems_config(), PLANT, soc_frac=0.40)
    for p in history:
        s.step(EmsInputs(350.0, p / 350.0, 350.0, 0.0, soc, 0.0))
    d = s.step(EmsInputs(350.0, p_dem / 350.0, 350.0, 0.0, soc, 0.0))
    assert d.apu_demand_w == APU_MAX_W
    assert d.protections & PROT_MAX_APU


@SETTINGS
@given(
    history=st.lists(st.floats(0.0, 34e3), min_size=1, max_size=250),
    p_dem=st.floats(0.0, 34.9e3),
    soc=st.floats(0.05, 0.4),
    limit=st.floats(2.1, 3.3),
)
def test_voltage_protection_never_picks_an_option_below_the_limit(history, p_dem, soc, limit):
    s = make_strategy(make_ems_config(cell_voltage_limit_v=limit), PLANT, soc_frac=0.40)
    for p in history:
        s.step(EmsInputs(350.0, p / 350.0, 350.0, 0.0, soc, 0.0))
    d = s.step(EmsInputs(350.0, p_dem / 350.0, 350.0, 0.0, soc, 0.0))
    trial, cost = s.trials()
    pr = s.params[0]
    from vehicle.lookup import soc_lookup

    voc = soc_lookup(pr["ocv_pack_v"], soc)
    r = soc_lookup(pr["r_dis_pack_ohm"], soc)
    for w in range(len(trial)):
        p_bat = p_dem - trial[w]
        if p_bat > 0 and predicted_cell_voltage(voc, r, 112.0, p_bat) < limit:
            assert np.isinf(cost[w])
    if d.chosen_window_s >= 0:
        assert np.isfinite(cost[d.chosen_window_s])


def _delta_after(s, inputs, n):
    for _ in range(n):
        s.step(inputs)
    st_ = s.state[0]
    return st_["e_apu_j"] / st_["e_total_j"]


@SETTINGS
@given(apu_w=st.floats(3e3, 35e3), load_w=st.floats(0.0, 2e3), soc=st.floats(0.2, 0.9))
def test_delta_rises_with_apu_charging(apu_w, load_w, soc):
    s = make_strategy(make_ems_config(), PLANT, soc_frac=soc)
    d0 = _delta_after(s, EmsInputs(350.0, 1.0, 350.0, 0.0, soc, 0.0), 5)
    d1 = _delta_after(s, EmsInputs(350.0, (load_w - apu_w) / 350.0, 350.0, apu_w / 350.0, soc, 0.0), 20)
    assert d1 > d0


@SETTINGS
@given(regen_w=st.floats(1e3, 60e3), plug_w=st.floats(500.0, 3000.0), soc=st.floats(0.2, 0.9))
def test_delta_falls_with_regen_and_plug_in(regen_w, plug_w, soc):
    s = make_strategy(make_ems_config(), PLANT, soc_frac=soc)
    d_apu = _delta_after(s, EmsInputs(350.0, -20e3 / 350.0, 350.0, 20e3 / 350.0, soc, 0.0), 50)
    assert d_apu > 0.0
    d_regen = _delta_after(s, EmsInputs(350.0, -regen_w / 350.0, 350.0, 0.0, soc, 10.0), 20)
    assert d_regen < d_apu
    d_plug = _delta_after(s, EmsInputs(350.0, -plug_w / 350.0, 350.0, 0.0, soc, 0.0, plug_w), 20)
    assert d_plug < d_regen
