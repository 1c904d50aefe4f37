"""The real-time lane's judge (tests/hil/rt_checks.py) on synthetic runs: what its checks
accept and what they reject, without running any process."""

from __future__ import annotations

import glob
import math
import os
from pathlib import Path

import numpy as np
import pytest
import rt_checks as rc

from dbc.frames import RxFrame

MS = 1_000_000
T0 = 1_800_000_000 * 1_000_000_000
IDS = rc.IDS
ENCODE = rc.CODEC.encode


def emulator_step(k: int) -> list[tuple[str, dict[str, float]]]:
    return [("BMS_PackStatus", {"pack_voltage_v": 380.0, "pack_current_a": 10.0, "soc_pct": 40.0}),
            ("SIM_Step", {"step_mode": 1.0, "step_number": float(k), "step_period_ms": 100.0})]


def status(mode: int, bits: int) -> dict[str, float]:
    return {"ems_mode": float(mode), "active_protection_bits": 0.0, "fault_bits": float(bits),
            "chosen_window_s": 31.0, "socl_pct": 0.0, "log_fault": 0.0}


def synthetic(n: int = 30, fault_at: int | None = None, gap: tuple[int, int] = (0, 0),
              fault_until: int | None = None) -> rc.Run:
    """n steps: the emulator sends at k*100 ms, the gateway ticks 40 ms later. ``gap``: the
    emulator does not run for steps [a, b) (a stalled process); faults from ``fault_at`` to
    ``fault_until`` (exclusive; None: to the end)."""
    gw: list[RxFrame] = []
    em: list[RxFrame] = []
    for k in range(n):
        t = T0 + k * 100 * MS
        for name, fields in ([] if gap[0] <= k < gap[1] else emulator_step(k)):
            data = ENCODE(name, fields, k % 16)
            em.append(RxFrame(IDS[name], data, t, is_rx=False))
            gw.append(RxFrame(IDS[name], data, t + MS))
        t_tick = t + 40 * MS
        mode, bits = (0, 0x0F) if k == 0 else (2, 0)
        if fault_at is not None and k >= fault_at and (fault_until is None or k < fault_until):
            mode, bits = 4, 0x0101
        elif fault_at is not None and fault_until is not None and k >= fault_until:
            bits = 0x0100  # recovered: the fault stays latched (bits 8-15) for the rest of the run
        for name, fields in (("EMS_ApuDemand", {"apu_enable": 1.0, "apu_power_demand_w": 0.0}),
                             ("EMS_Status", status(mode, bits))):
            data = ENCODE(name, fields, k % 16)
            gw.append(RxFrame(IDS[name], data, t_tick, is_rx=False))
            em.append(RxFrame(IDS[name], data, t_tick + MS))
    return rc.Run(Path("."), {"rc": {}}, gw, em, Path("run.rrd"), "", "")


def test_clean_logs_pass_and_an_echo_or_a_lost_frame_fails() -> None:
    run = synthetic()
    assert rc.check_logs(run).status == "pass"
    demand = next(f for f in run.gateway_log if f.arbitration_id == IDS["EMS_ApuDemand"])
    echoed = rc.Run(run.out, run.info, [*run.gateway_log, RxFrame(demand.arbitration_id, demand.data,
                                                                   run.gateway_log[-1].t_ns)],
                    run.emulator_log, run.rrd, "", "")
    check = rc.check_logs(echoed)
    assert check.status == "fail" and "own frames logged Rx" in check.detail
    lost = rc.Run(run.out, run.info, [f for i, f in enumerate(run.gateway_log) if i != 5], run.emulator_log,
                  run.rrd, "", "")
    assert rc.check_logs(lost).status == "fail"


def test_a_fault_while_the_plant_runs_fails_one_after_its_last_frame_does_not() -> None:
    assert rc.check_no_fault_after_start(synthetic()).status == "pass"
    check = rc.check_no_fault_after_start(synthetic(fault_at=20))
    assert check.status == "fail" and "ticks with a fault" in check.detail
    # a fault after the plant's last frame reached the gateway (the emulator stopped) is fine
    run = synthetic()
    t_after = run.gateway_log[-1].t_ns + 500 * MS
    late = RxFrame(IDS["EMS_Status"], ENCODE("EMS_Status", status(4, 0x010F), 0), t_after, is_rx=False)
    run.gateway_log.append(late)
    assert rc.check_no_fault_after_start(run).status == "pass"


def test_a_fault_inside_a_measured_stall_and_its_recovery_passes_a_longer_one_fails() -> None:
    """A loaded machine may stall the plant past the freshness timeout: the gateway must fault
    then, and recover within the allowance once frames return (steps 10-14 missing: the
    inputs are stale from step 13, fresh again at step 15; recovery 10 ticks)."""
    check = rc.check_no_fault_after_start(synthetic(n=60, fault_at=13, fault_until=26, gap=(10, 15)))
    assert check.status == "pass" and "1 stalls" in check.detail, check.detail
    # the same fault without the stall is not explained by anything
    assert rc.check_no_fault_after_start(synthetic(n=60, fault_at=13, fault_until=26)).status == "fail"
    # a fault that outlasts the recovery allowance after the stall fails
    check = rc.check_no_fault_after_start(synthetic(n=60, fault_at=13, fault_until=45, gap=(10, 15)))
    assert check.status == "fail" and "outside any stall" in check.detail


def test_cadence_figures() -> None:
    times = [k * 100 * MS for k in range(100)]
    times[50] += 30 * MS  # one late tick: two intervals off by 30 ms
    f = rc.cadence_figures(times)
    assert f["median_ms"] == pytest.approx(100.0) and f["jitter_p50_ms"] == pytest.approx(0.0)
    assert f["jitter_max_ms"] == pytest.approx(30.0) and f["n"] == 100


needs_vulkan = pytest.mark.skipif(
    not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json") and os.environ.get("CI") != "true",
    reason="headless Rerun needs Mesa lavapipe: apt-get install mesa-vulkan-drivers",
)


def recording(path: Path, gateway_offset_s: float) -> None:
    """The issue's broken picture (gateway 2373.8 s after the plant) or a shared timeline."""
    from dashboards.rrd_writer import RigRecording

    w = RigRecording("shot", lambda part: path, clock=lambda: 0.0)
    for i in range(180):
        w.add("gateway/ems", {"sim_time_s": gateway_offset_s + i * 0.1, "t_ns": T0 + i * 100 * MS, "step": i,
                              "p_dem_w": 20000 * math.sin(i / 20), "apu_demand_w": 9000.0, "soc_frac": 0.4 - i * 1e-5,
                              "chosen_window_s": i % 21, "pack_voltage_v": 380.0, "pack_current_a": 10.0})
        w.add("emulator/plant", {"sim_time_s": i * 0.1, "t_ns": T0 + i * 100 * MS, "step": i, "apu_power_w": 8000.0,
                                 "soc_frac": 0.4 - i * 1e-5, "min_cell_voltage_v": 3.2, "max_cell_voltage_v": 3.3})
    w.close()


@needs_vulkan
def test_screenshot_metric_tells_a_sliver_from_a_shared_timeline(tmp_path: Path) -> None:
    from PIL import Image

    from dashboards.screenshot import screenshot

    extents = {}
    for name, offset in (("sliver", 2373.8), ("shared", 0.0)):
        rrd, png = tmp_path / f"{name}.rrd", tmp_path / f"{name}.png"
        recording(rrd, offset)
        screenshot(rrd, png)
        extents[name] = rc.overview_extents(np.asarray(Image.open(png).convert("RGB")))
    assert all(v < 0.1 for v in extents["sliver"].values()), extents
    assert all(v >= rc.MIN_TRACE_EXTENT for v in extents["shared"].values()), extents


def test_hil_vs_sil_is_cut_before_the_first_stall() -> None:
    """The step the comparison stops at: the last SIM_Step the gateway saw before the stall."""
    run = synthetic(n=60, gap=(10, 15))
    gaps = rc.run_stalls(run)
    assert len(gaps) == 1 and gaps[0][1] - gaps[0][0] == 600 * MS
    assert rc.steps_before(run, gaps[0][0] + 1) == 9
    assert rc.run_stalls(synthetic(n=60)) == []
