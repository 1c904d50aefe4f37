"""The chaos run's judge (tests/hil/chaos_checks.py) on synthetic timelines: what each
reaction check accepts and what it rejects, without running any process. The run itself
is ``make chaos`` (and its 60 s form in ``make test``)."""

from __future__ import annotations

import math

import chaos_checks as cc
import numpy as np
from chaos_time import ClockMap, unrecorded

S = cc.S
MS = 1_000_000
T0 = 1_800_000_000 * S
ENCODE = cc.CODEC.encode
TOL = 150 * MS  # the gateway's: 1.5 ticks
CD, FAULT = cc.MODE_CD, cc.MODE_FAULT


def bus(modes: list[int], bits: list[int] | None = None, apu_w: list[float] | None = None) -> cc.Bus:
    """One EMS_Status per 100 ms from T0 with these modes; APU power per 100 ms likewise."""
    n = len(modes)
    times = T0 + np.arange(n, dtype=np.int64) * 100 * MS
    apu = np.asarray(apu_w if apu_w is not None else [0.0] * n, dtype=np.float64)
    return cc.Bus(status_ns=times, mode=np.asarray(modes), fault_bits=np.asarray(bits or [0] * n),
                  log_fault=np.zeros(n, dtype=np.int64), tick_ns=times,
                  apu_ns=T0 + np.arange(len(apu), dtype=np.int64) * 100 * MS, apu_w=apu, demand_problems=[], demands=n,
                  pack_ns=times.copy())


def demand(w: float, enable: int) -> bytes:
    return ENCODE("EMS_ApuDemand", {"apu_power_demand_w": w, "apu_enable": float(enable)}, 0)


def test_bounds_come_from_the_settings_plus_the_stated_allowance() -> None:
    assert math.isclose(cc.SAFE_BOUND_S, 0.4 + cc.LOAD_ALLOWANCE_S)  # 3 periods stale + the next tick
    assert math.isclose(cc.RECOVERY_BOUND_S, 1.3 + cc.LOAD_ALLOWANCE_S)  # resync 1 + 10 healthy + 2
    assert math.isclose(cc.APU_OFF_BOUND_S, 0.5 + 35_000 / 20_000 + cc.LOAD_ALLOWANCE_S)


def test_safe_frame_latency_and_recovery_from_the_status_timeline() -> None:
    b = bus([CD] * 10 + [FAULT] * 20 + [CD] * 20)
    fault = {"kind": "kill", "target": "emulator", "t0_ns": T0 + 700 * MS, "t1_ns": T0 + 2 * S,
             "ready_ns": T0 + 2 * S}
    rows = cc.fault_rows(fault, b, T0, until_ns=T0 + 5 * S)
    safe, back = rows
    assert safe.ok and safe.measured == "0.30 s" and back.ok and back.measured.startswith("1.00 s")
    # a gateway that never goes safe, or that flaps back into Fault after recovering, fails
    never = cc.fault_rows(fault, bus([CD] * 50), T0, until_ns=T0 + 5 * S)[0]
    assert not never.ok and never.measured == "never"
    flapping = bus([CD] * 10 + [FAULT] * 20 + [CD] * 5 + [FAULT] + [CD] * 14)
    back = cc.fault_rows(fault, flapping, T0, until_ns=T0 + 5 * S)[1]
    assert back.measured.startswith("1.60 s") and back.ok  # back for good only after the relapse
    late = bus([CD] * 10 + [FAULT] * 60)
    assert not cc.fault_rows(fault, late, T0, until_ns=T0 + 7 * S)[1].ok


def test_sigterm_needs_the_final_safe_pair_and_the_apu_going_off() -> None:
    modes = [CD] * 10 + [FAULT] + [CD] * 39
    bits = [0] * 10 + [cc.SHUTDOWN_BIT] + [0] * 39
    apu = [20_000.0] * 15 + [0.0] * 35
    fault = {"kind": "term", "target": "gateway", "t0_ns": T0 + 950 * MS, "t1_ns": T0 + 2 * S,
             "ready_ns": T0 + 4 * S}
    final, off, back = cc.fault_rows(fault, bus(modes, bits, apu), T0, until_ns=T0 + 5 * S)
    assert (final.check, final.ok, final.measured) == ("final safe pair (0x80)", True, "0.05 s")
    assert off.ok and off.measured == "0.55 s" and back.ok
    no_pair = cc.fault_rows(fault, bus(modes, [0] * 50, apu), T0, until_ns=T0 + 5 * S)[0]
    assert not no_pair.ok


def test_faults_outside_the_control_path_must_not_disturb_the_ticks() -> None:
    fault = {"kind": "disk_full", "target": "log disk", "t0_ns": T0 + 1 * S, "t1_ns": T0 + 2 * S,
             "ready_ns": T0 + 2 * S}
    b = bus([CD] * 80)
    b.log_fault[15:] = 1
    unaffected, latched = cc.fault_rows(fault, b, T0, until_ns=T0 + 8 * S)
    assert unaffected.ok and latched.ok and latched.measured.startswith("0.50 s")
    gap = bus([CD] * 80)
    keep = np.ones(80, dtype=bool)
    keep[12:40] = False  # 2.9 s without a tick
    gap.tick_ns = gap.tick_ns[keep]
    assert not cc.fault_rows(fault, gap, T0, until_ns=T0 + 8 * S)[0].ok
    degraded = bus([CD] * 20 + [cc.MODE_STARTUP] + [CD] * 59)
    assert not cc.fault_rows(fault, degraded, T0, until_ns=T0 + 8 * S)[0].ok
    # a Fault right after the gateway lost the CPU for 0.3 s is the defined reaction to the
    # stall (load), not to the disk; without the stall the same Fault is a violation
    lapse = bus([CD] * 20 + [FAULT] * 10 + [CD] * 50)
    assert not cc.fault_rows(fault, lapse, T0, until_ns=T0 + 8 * S)[0].ok
    stalled = bus([CD] * 20 + [FAULT] * 10 + [CD] * 50)
    stalled.tick_ns = np.delete(stalled.tick_ns, [18, 19])  # no tick 1.8-1.9 s: 0.3 s gap before 2.0
    row = cc.fault_rows(fault, stalled, T0, until_ns=T0 + 8 * S)[0]
    assert row.ok and "0.30 s stall (load)" in row.measured


def test_demand_frames_outside_limits_or_on_in_fault_are_violations() -> None:
    ok = [(T0, demand(20_000.0, 1)), (T0 + 100 * MS, demand(0.0, 0))]
    assert cc.check_demands(ok, [(T0 + 1 * MS, CD), (T0 + 101 * MS, FAULT)], 35_000.0) == []
    on_in_fault = cc.check_demands(ok, [(T0 + 1 * MS, FAULT)], 35_000.0)
    assert len(on_in_fault) == 1 and "mode 4" in on_in_fault[0]
    raw = bytearray(demand(0.0, 1))  # enable without power
    assert len(cc.check_demands([(T0, bytes(raw))], [], 35_000.0)) == 1
    assert len(cc.check_demands([(T0, demand(34_000.0, 1))], [], 30_000.0)) == 1  # above the APU's max


def test_max_gap_counts_the_edges_of_the_window() -> None:
    times = np.asarray([T0 + 1 * S, T0 + 2 * S], dtype=np.int64)
    assert cc.max_gap_s(times, T0, T0 + 2500 * MS) == 1.0
    assert cc.max_gap_s(times, T0 + 2100 * MS, T0 + 5 * S) == 2.9


def test_unrecorded_finds_holes_in_the_step_sequence_and_stretches_without_rows() -> None:
    bus_ns = T0 + np.arange(50, dtype=np.int64) * 100 * MS + 30 * MS  # the listener: 30 ms late
    steps = np.arange(50, dtype=np.float64)
    rec_ns = T0 + np.arange(50, dtype=np.int64) * 100 * MS
    checked, missing = unrecorded(bus_ns, rec_ns, steps, [], T0, T0 + 10 * S, TOL)
    assert (checked, len(missing)) == (50, 0)
    keep = np.ones(50, dtype=bool)
    keep[20] = False  # one tick lost: a hole 19 -> 21
    checked, missing = unrecorded(bus_ns, rec_ns[keep], steps[keep], [], T0, T0 + 10 * S, TOL)
    assert checked == 50 and list(missing) == [T0 + 2 * S]
    keep[30:45] = False  # the recording stops for 1.5 s (and resumes with a restarted gateway)
    restarted = np.where(np.arange(50) >= 45, steps - 45, steps)
    _, missing = unrecorded(bus_ns, rec_ns[keep], restarted[keep], [], T0, T0 + 10 * S, TOL)
    assert len(missing) >= 14  # the stretch is seen on the bus even where no step hole shows it
    # inside a fault window nothing is required
    window = [(T0 + 1900 * MS, T0 + 4600 * MS)]
    checked, missing = unrecorded(bus_ns, rec_ns[keep], restarted[keep], window, T0, T0 + 10 * S, TOL)
    assert checked == 50 - 27 and len(missing) == 0


def test_clock_map_follows_drift_and_a_step_of_real_time_and_finds_a_process_offset() -> None:
    from chaos_time import process_offset

    # real time runs 5 ms/s fast and steps +5 s at mono 50 s (as measured on this machine)
    mono = np.arange(0, 100 * S, 200 * MS, dtype=np.int64)
    real = T0 + mono + mono // 200 + np.where(mono >= 50 * S, 5 * S, 0)
    clock = ClockMap(list(zip(mono.tolist(), real.tolist(), strict=True)))
    assert abs(clock.scalar(int(T0 + 10 * S + 50 * MS)) - 10 * S) < 1 * MS
    assert abs(clock.scalar(int(T0 + 70 * S + 350 * MS + 5 * S)) - 70 * S) < 1 * MS
    # a process started at mono 0 stamps mono + (real - mono at its start) = mono + T0
    own = [(T0 + k * 100 * MS, bytes([k % 16, k // 16 % 256])) for k in range(900)]
    bus = {data: clock.to_mono(np.asarray([real_t]))
           for (t, data), real_t in zip(own, (T0 + k * 100 * MS + k * 100 * MS // 200 +
                                             (5 * S if k >= 500 else 0) for k in range(900)), strict=True)}
    assert abs(process_offset(own, bus, T0 + 30 * MS) - T0) < 1 * MS
