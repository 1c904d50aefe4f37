"""The vcan lane's ``rt_start`` check (tests/hil/rt_startup.py) on synthetic files: a plant
that waited for the gateway passes, one that drove first or joined long after fails."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import rt_startup
from rt_data import CODEC, IDS

T0_S = 1_800_000_000.0


def line(t_s: float, name: str, fields: dict[str, float], tx: bool) -> str:
    data = CODEC.encode(name, fields, 0)
    return f"({t_s:.6f}) vcan0 {IDS[name]:03X}#{data.hex().upper()} {'T' if tx else 'R'}\n"


def write_run(out: Path, gateway_first_s: float, emulator_first_s: float) -> None:
    demand = {"apu_enable": 0.0, "apu_power_demand_w": 0.0}
    step = {"step_mode": 1.0, "step_number": 0.0, "step_period_ms": 100.0}
    (out / "rt_gateway.log").write_text("".join(line(T0_S + gateway_first_s + 0.1 * k, "EMS_ApuDemand", demand, True)
                                                for k in range(5)))
    (out / "rt_emulator.log").write_text(line(T0_S + emulator_first_s, "SIM_Step", step, True))
    phases = [["interpreter", 0.0, 4.0], ["import can", 10.0, 40.0], ["import numba", 50.0, 14.0],
              ["bus open", 90.0, 0.5], ["exit", 200.0, 0.0]]
    (out / "rt_gateway_startup.json").write_text(json.dumps({"phases": phases}))


def test_a_plant_that_waited_for_the_gateway_passes_with_the_figures(tmp_path: Path) -> None:
    write_run(tmp_path, 0.0, 0.25)
    c = rt_startup.check_rt_start(tmp_path)
    assert c.status == "pass", c.detail
    assert "0.25 s after the gateway's first demand" in c.detail
    assert "gateway: timed steps done at 90 s (import can 40 s, import numba 14 s, interpreter 4 s)" in c.detail
    assert "emulator: no start-up figures" in c.detail


@pytest.mark.parametrize("emulator_first_s", [-0.5, rt_startup.RT_LEAD_TOLERANCE_S + 1.0, 150.0])
def test_a_plant_that_drove_first_or_long_after_fails(tmp_path: Path, emulator_first_s: float) -> None:
    write_run(tmp_path, 0.0, emulator_first_s)
    assert rt_startup.check_rt_start(tmp_path).status == "fail"


def test_missing_logs_fail(tmp_path: Path) -> None:
    assert rt_startup.check_rt_start(tmp_path).status == "fail"
