"""Gateway and emulator over a python-can virtual bus: HIL equals SIL, logs, reopen, leaks.

Every bus here is a uniquely named virtual channel; lock-step runs are driven by the
emulator's SIM_Step frames, so the results are deterministic. Waits on the bus are bounded
waits for a condition, never sleeps in an assertion.

HIL-vs-SIL tolerance. The only differences between the bus run and the offline simulator
are the DBC's quantisation (dbc/README.md): the EMS sees each input within half an LSB
(5 mV, 25 mA, 0.005 %-points of SoC, 0.005 km/h) and the plant gets the demand rounded to
1 W. Within one EMS mode that moves the demand by about a watt and the fuel by parts per
million (test_pure_lockstep_tracks_sil_within_quantisation). The charge-depleting to
charge-sustaining switch happens when the decoded SoC reaches 40.00 %, i.e. up to
0.005 %-points (a few ticks) before the float SoC does; the EMS then starts its windows a
few ticks apart, which shifts the fuel by at most a few ticks of APU fuel (35 kW at ~30 %
is 0.27 g per tick) and the SoC by at most 2 LSB. Hence, over a run that crosses 40 %:
|dSoC| <= 1e-4 and |dfuel| <= 0.5 g at every logged second, CS entry within 1 s.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import LeakCheck
from hil_support import CODEC, PLANT, lockstep

from gateway.app.demo import run_bus_lockstep, unique_channel
from gateway.app.lockstep import RunSpec
from gateway.core import GatewayCore
from gateway.ems.config import make_ems_config
from gateway.replay import replay
from gateway.simulator.simulate import run_simulation
from plant_emulator.cycles import load_cycle
from runtime.bus import BusPort, BusSettings, read_log
from runtime.canlog import FORMATS_WITHOUT_ERROR_FRAMES
from runtime.clock import SimClock

N_STEPS = 3000  # 300 s of NEDC from 41 % SoC: depleting, CS entry at ~142 s, APU starts


def sil(soc_start_frac: float, n_steps: int, strategy: str = "adaptive") -> dict[str, np.ndarray]:
    result = run_simulation(load_cycle("nedc"), PLANT, make_ems_config(strategy=strategy), "cs",
                            soc_start_frac=soc_start_frac, max_steps=n_steps)
    return result.trace  # one row per second: state after step 10 k


def lose_interface(port: BusPort) -> None:
    """Shut the port's python-can bus down under it, as a dying driver would: the port must
    notice on its next receive and reopen (a test's reach into the shell, kept out of it)."""
    bus = port._bus
    assert bus is not None
    bus.shutdown()


def wait_for(condition, timeout_s: float = 90.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return bool(condition())


def test_hil_over_the_bus_equals_sil_and_the_pure_lockstep() -> None:
    run = run_bus_lockstep(RunSpec(soc_start_frac=0.41), N_STEPS, sync_timeout_s=10.0)
    reference = lockstep((), N_STEPS, strategy="adaptive", soc_start_frac=0.41)
    # 1) bit for bit the same as the pure lock-step: the bus and threads add nothing
    assert run.emulator["sync_timeouts"] == 0
    assert float(run.emulator_core.state[0]["fuel_used_kg"]) == float(reference.emulator.state[0]["fuel_used_kg"])
    assert float(run.emulator_core.state[0]["soc_frac"]) == float(reference.emulator.state[0]["soc_frac"])
    assert run.gateway_core.counts()["mode_ticks"] == reference.gateway.counts()["mode_ticks"]
    counts = run.gateway["core"]
    assert counts["accepted"] == 5 * N_STEPS and counts["rejected"] == 0 and run.gateway["ticks"] == N_STEPS
    # 2) within the DBC quantisation of the offline simulator (module docstring)
    trace = sil(0.41, N_STEPS)
    hil = reference.trace
    rows = np.round(trace["t_s"] / 0.1).astype(int) - 1
    assert np.max(np.abs(hil["soc"][rows] - trace["soc_frac"])) <= 1e-4
    assert np.max(np.abs(hil["fuel"][rows] - trace["fuel_used_kg"])) <= 0.5e-3
    sil_cs_s = float(trace["t_s"][np.argmax(trace["soc_frac"] <= 0.40)])
    hil_cs_s = hil["cs_step"] * 0.1
    assert abs(hil_cs_s - sil_cs_s) <= 1.0
    assert float(trace["fuel_used_kg"][-1]) > 0.02  # the stretch does run the APU


def test_pure_lockstep_tracks_sil_within_quantisation() -> None:
    # Starting at 40 % the EMS is charge-sustaining from the first tick on both sides.
    trace = sil(0.40, 3000)
    hil = lockstep((), 3000, strategy="adaptive", soc_start_frac=0.40).trace
    rows = np.round(trace["t_s"] / 0.1).astype(int) - 1
    assert np.max(np.abs(hil["demand"][rows] - trace["apu_demand_w"])) <= 5.0
    assert np.max(np.abs(hil["soc"][rows] - trace["soc_frac"])) <= 1e-5
    assert abs(hil["fuel"][-1] - trace["fuel_used_kg"][-1]) <= 1e-4 * trace["fuel_used_kg"][-1]


@pytest.mark.parametrize("cycle, soc_start", [("us06", 0.39), ("nedc", 0.335)])
def test_online_strategy_hil_over_the_bus_equals_the_pure_lockstep_and_sil(cycle, soc_start) -> None:
    """Issue 15: the online strategy on the bus. US06 from 39 % starts it on demand and stops
    it; NEDC from 33.5 % starts it at the floor. Its demand is 0 or 35 kW, so the bus's
    quantisation can only move a switch by the tick at which a quantised SoC crosses a band
    edge (measured: identical on US06, one tick on NEDC = 0.26 g of fuel)."""
    n = 3000
    run = run_bus_lockstep(RunSpec(cycle=cycle, soc_start_frac=soc_start, strategy="online"), n,
                           sync_timeout_s=10.0)
    reference = lockstep((), n, strategy="online", soc_start_frac=soc_start, cycle=cycle)
    assert run.emulator["sync_timeouts"] == 0
    assert float(run.emulator_core.state[0]["fuel_used_kg"]) == float(reference.emulator.state[0]["fuel_used_kg"])
    assert float(run.emulator_core.state[0]["soc_frac"]) == float(reference.emulator.state[0]["soc_frac"])
    assert run.gateway_core.counts()["mode_ticks"] == reference.gateway.counts()["mode_ticks"]
    result = run_simulation(load_cycle(cycle), PLANT, make_ems_config(strategy="online"), "cs",
                            soc_start_frac=soc_start, max_steps=n)
    trace, hil = result.trace, reference.trace
    rows = np.round(trace["t_s"] / 0.1).astype(int) - 1
    on_sil = trace["apu_demand_w"] > 0.0
    assert np.count_nonzero(np.diff(on_sil.astype(int))) >= 2  # the stretch starts and stops it
    assert abs(int(np.count_nonzero(hil["demand"][rows] > 0.0)) - int(np.count_nonzero(on_sil))) <= 1
    assert np.max(np.abs(hil["soc"][rows] - trace["soc_frac"])) <= 1e-4
    assert np.max(np.abs(hil["fuel"][rows] - trace["fuel_used_kg"])) <= 0.5e-3  # two ticks at 35 kW


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".trc", ".csv", ".mf4"])
def test_bus_log_replays_to_the_recorded_decisions(tmp_path, suffix: str) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / f"run{suffix}"
    spec = RunSpec(cycle="wltc", soc_start_frac=0.40, faults=("drop:BMS_PackStatus@5-6", "error-burst:2@7"))
    run = run_bus_lockstep(spec, 250, log_path=log, sync_timeout_s=10.0)
    assert log.stat().st_size > 0
    core = GatewayCore(CODEC, make_ems_config(), PLANT)
    result = replay(read_log(log), core)
    assert result.timing == "lock-step" and len(result.rows) == run.gateway["ticks"] == 250
    assert len(result.recorded_demands_w) == 251  # every tick plus the final safe demand
    assert result.compared == 250 and result.max_demand_difference_w == 0.0
    assert core.counts()["mode_ticks"] == run.gateway_core.counts()["mode_ticks"]
    # python-can's TRC writer cannot store error frames (it warns and drops them; the gateway
    # warns at start that a .trc log will lack them): the decisions still repeat exactly.
    assert core.error_frames == (0 if suffix in FORMATS_WITHOUT_ERROR_FRAMES else 2)


def test_bus_reopens_after_the_interface_is_lost() -> None:
    channel = unique_channel()
    settings = BusSettings("virtual", channel)
    clock = SimClock()
    with BusPort(settings, clock, name="gw", backoff_initial_s=0.01) as port, \
            BusPort(settings, clock, name="peer") as peer:
        lose_interface(port)
        assert wait_for(lambda: port.counts["reopened"] == 1)
        assert port.counts["lost"] == 1 and port.up
        from dbc.frames import OutFrame

        assert peer.send(OutFrame(0x123, bytes(8)))
        rx = port.get(5.0)
        assert rx is not None and rx.arbitration_id == 0x123


def test_send_on_a_lost_interface_is_counted_not_raised() -> None:
    from dbc.frames import OutFrame

    with BusPort(BusSettings("virtual", unique_channel()), SimClock(), backoff_initial_s=30.0) as port:
        lose_interface(port)
        assert wait_for(lambda: not port.up)
        assert port.send(OutFrame(0x200, bytes(8))) is False
        assert port.counts["tx_dropped"] == 1


def test_leak_check_sees_an_open_bus_and_a_running_thread() -> None:
    check = LeakCheck()
    port = BusPort(BusSettings("virtual", unique_channel()), SimClock(), name="leaky").open()
    try:
        leaks = check.leaks(join_s=0.01)
        assert any("leaky-rx" in text for text in leaks)
        assert any("virtual CAN channel" in text for text in leaks)
    finally:
        port.close()
    assert check.leaks() == []


def test_real_time_gateway_and_emulator_on_the_bus() -> None:
    """Smoke test of the real-time loops (MonotonicClock, 1 s); asserts only what load cannot break."""
    import threading

    from dbc.messages import DEMAND_MESSAGE
    from gateway.app.lockstep import make_cores
    from gateway.core import MONITORED
    from gateway.service import GatewayService
    from plant_emulator.runner import EmulatorRunner
    from runtime.clock import MonotonicClock

    clock = MonotonicClock()
    gateway, emulator = make_cores(RunSpec(soc_start_frac=0.40), codec=CODEC, plant=PLANT,
                                   send_step_frame=False)
    settings = BusSettings("virtual", unique_channel())
    with BusPort(settings, clock, receive_ids=[CODEC.frame_ids[m] for m in MONITORED]) as gp, \
            BusPort(settings, clock, receive_ids=[CODEC.frame_ids[DEMAND_MESSAGE]]) as ep:
        service = GatewayService(gateway, gp, clock, sync=False)
        runner = EmulatorRunner(emulator, ep, clock, sync=False)
        thread = threading.Thread(target=runner.run, name="emulator")
        thread.start()
        try:
            summary = service.run(max_ticks=10)
        finally:
            runner.request_stop()
            thread.join()
    assert summary["ticks"] == 10 and summary["internal_errors"] == 0
    assert summary["core"]["accepted"] > 0 and summary["core"]["rejected"] == 0
    assert emulator.demand_frames >= 1 and runner.steps >= 1


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".trc", ".mf4"])
def test_log_keeps_every_frame_whatever_the_channel_name(tmp_path, suffix: str) -> None:  # type: ignore[no-untyped-def]
    """A channel whose name ends in a big number (``unique_channel`` makes such names now
    and then) once failed every BLF write: python-can turned the trailing digits into a
    16-bit channel number. Received frames are logged Rx, our own Tx."""
    from dbc.frames import OutFrame

    channel = "hil-0a1b9f377412"  # trailing digits 377412 > 65535
    settings = BusSettings("virtual", channel)
    log = tmp_path / f"run{suffix}"
    with BusPort(settings, SimClock(), name="gw", log_path=log) as port, \
            BusPort(settings, SimClock(), name="peer") as peer:
        for i in range(5):
            assert peer.send(OutFrame(0x100 + i, bytes([i] * 8)))
        assert wait_for(lambda: port.counts["rx"] == 5)
        # received frames are logged as they are taken (the order a replay must see them in)
        assert [f.arbitration_id for f in port.drain()] == [0x100, 0x101, 0x102, 0x103, 0x104]
        assert port.send(OutFrame(0x200, bytes(8)))
        assert port.counts["rx_errors"] == 0
    frames = list(read_log(log))
    assert [f.arbitration_id for f in frames] == [0x100, 0x101, 0x102, 0x103, 0x104, 0x200]
    import can

    with can.LogReader(str(log)) as reader:
        directions = [m.is_rx for m in reader]
    assert directions == [True] * 5 + [False]
    if suffix == ".log":
        assert channel in log.read_text()
