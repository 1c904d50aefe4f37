"""The two worked bus maps end to end: gateway and emulator through a rig's DBC.

dbc/examples/pack_bms.busmap.toml (29-bit ids, Motorola signals, current positive on charge,
SoC in 0.5 % steps, counter only) and dbc/examples/genset_apu.busmap.toml (CAN FD status
frame with an SAE J1850 CRC, XOR-checked command, its own state table, demand in 0.1 kW).
Bus runs use a uniquely named python-can virtual channel in lock-step (deterministic).

HIL-vs-SIL tolerance through a mapped DBC (derived here, stated per assertion). Each input
reaches the EMS within half its signal's resolution ``d`` (the codec's ``SignalSpec.scale``
/ 2, in our units). P_dem = V I + V_dc I_apu (+ charger), so per sample
    |dP_dem| <= dI |V| + dV |I| + dI dV + dI_apu |V_dc| + dV_dc |I_apu| + dI_apu dV_dc + d_charger,
evaluated at the largest |V|, |I| the run shows. The demand is a trailing-window mean of P_dem
followed by a 3 s mean; means do not amplify a bounded error, so while the optimiser keeps
the same window (a tie flipping would show as a kW step, and would fail these tests) the
commanded demand differs by at most that bound. The plant then gets the demand rounded to
the demand signal's resolution, d_D more. Over t seconds that moves the pack charge by at
most (bound + d_D) t / V_min (with a 0.9 margin for the pack's I^2 R term), i.e. SoC by that
over the capacity, and the fuel by at most the locus's largest marginal fuel per joule
(``vehicle.apu.optimal_locus``) times (bound + d_D) t. The quantised SoC itself enters the
EMS only through its SoC look-ups (V_oc, R) and the CD->CS switch: with 0.5 % steps the
switch comes when the true SoC falls to 40.25 % (rounding to nearest), i.e. at the time the
offline run crosses 40.25 %, not 40 % -- asserted within 1 s as for our own DBC.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from hil_support import PLANT

from dbc import DEFAULT_DBC_PATH
from dbc.codec import VehicleCodec
from dbc.frames import OutFrame, RxFrame
from gateway.app.demo import run_bus_lockstep, unique_channel
from gateway.app.gateway_cli import bus_ports_ids
from gateway.app.lockstep import RunSpec, make_cores, run_lockstep
from gateway.core import GatewayCore, TickOutput
from gateway.ems.config import make_ems_config
from gateway.replay import replay
from gateway.simulator.simulate import run_simulation
from plant_emulator.cycles import load_cycle
from plant_emulator.faults import FaultSpecError
from runtime.bus import BusError, BusPort, BusSettings, read_log
from runtime.busmap_file import codec_from_files
from runtime.clock import MonotonicClock, SimClock
from vehicle.apu import optimal_locus

EXAMPLES = DEFAULT_DBC_PATH.parent / "examples"
MAPS = {"pack_bms": str(EXAMPLES / "pack_bms.busmap.toml"), "genset_apu": str(EXAMPLES / "genset_apu.busmap.toml")}
CODECS: dict[str, VehicleCodec] = {name: codec_from_files(None, path) for name, path in MAPS.items()}


def pure(name: str, n_steps: int, soc: float = 0.40, faults: tuple[str, ...] = (),
         strategy: str = "adaptive") -> dict[str, object]:
    gateway, emulator = make_cores(RunSpec(soc_start_frac=soc, strategy=strategy, faults=faults, bus_map=MAPS[name]),
                                   codec=CODECS[name], plant=PLANT)
    ticks: dict[int, TickOutput] = {}
    soc_k: dict[int, float] = {}
    fuel_k: dict[int, float] = {}

    def hook(step: int, frames: object, tick: TickOutput | None) -> None:
        if tick is not None:
            ticks[step] = tick
        soc_k[step] = float(emulator.state[0]["soc_frac"])
        fuel_k[step] = float(emulator.state[0]["fuel_used_kg"])

    run_lockstep(gateway, emulator, n_steps, hook)
    return {"gateway": gateway, "emulator": emulator, "ticks": ticks, "soc": np.array([soc_k[k] for k in sorted(soc_k)]),
            "fuel": np.array([fuel_k[k] for k in sorted(fuel_k)])}


def sil(soc: float, n_steps: int) -> dict[str, np.ndarray]:
    return run_simulation(load_cycle("nedc"), PLANT, make_ems_config(), "cs", soc_start_frac=soc,
                          max_steps=n_steps).trace


@pytest.mark.parametrize("name", sorted(MAPS))
def test_hil_over_the_bus_equals_the_pure_lockstep_through_a_mapped_dbc(name: str) -> None:
    n = 1500  # 150 s from 41 %: charge depleting, then sustaining (entry at ~133 s / ~142 s)
    run = run_bus_lockstep(RunSpec(soc_start_frac=0.41, bus_map=MAPS[name]), n, sync_timeout_s=10.0)
    reference = pure(name, n, soc=0.41)
    em = reference["emulator"]
    assert run.emulator["sync_timeouts"] == 0
    assert float(run.emulator_core.state[0]["fuel_used_kg"]) == float(em.state[0]["fuel_used_kg"])  # type: ignore[attr-defined]
    assert float(run.emulator_core.state[0]["soc_frac"]) == float(em.state[0]["soc_frac"])  # type: ignore[attr-defined]
    counts = run.gateway["core"]
    assert counts == reference["gateway"].counts()  # type: ignore[attr-defined]
    assert counts["rejected"] == 0 and counts["mode_ticks"]["charge_sustaining"] > 0
    assert counts["ignored"]["unknown_id"] == 0 and counts["ignored"]["extended_id"] == 0
    every = {m: CODECS[name].period_ms[m] // 100 for m in CODECS[name].inbound_messages}  # steps between frames
    assert counts["accepted"] == sum(-(-n // e) for e in every.values()) + n  # + one SIM_Step per step
    final = len(CODECS[name].output_messages)  # the safe frames sent on stop
    assert run.gateway_port["tx_refused"] == 0 and run.gateway_port["tx"] == run.gateway["frames_sent"] + final


def p_dem_bound_w(codec: VehicleCodec, ticks: dict[int, TickOutput]) -> float:
    """The per-sample P_dem error bound of the module docstring, at the run's largest inputs."""
    inputs = [t.inputs for t in ticks.values() if t.inputs is not None]
    v = max(i.pack_voltage_v for i in inputs)
    current = max(abs(i.pack_current_a) for i in inputs)
    v_dc = max(i.dc_bus_voltage_v for i in inputs)
    i_apu = max(abs(i.apu_current_a) for i in inputs)

    def d(field: str) -> float:
        return 0.5 * codec.spec_of_field(field).scale if field in codec.field_message else 0.0

    bat = d("pack_current_a") * v + d("pack_voltage_v") * current + d("pack_current_a") * d("pack_voltage_v")
    dc = d("dc_bus_voltage_v") if "dc_bus_voltage_v" in codec.field_message else d("pack_voltage_v")
    apu = d("gen_current_a") * v_dc + dc * i_apu + d("gen_current_a") * dc
    return bat + apu + 1000.0 * d("charger_power_kw")


@pytest.mark.parametrize("name", sorted(MAPS))
def test_pure_lockstep_through_a_mapped_dbc_tracks_sil_within_its_derived_tolerance(name: str) -> None:
    n, dt_s = 3000, 0.1  # 300 s of NEDC, charge sustaining from the first tick on both sides
    trace = sil(0.40, n)
    run = pure(name, n)
    codec = CODECS[name]
    ticks: dict[int, TickOutput] = run["ticks"]  # type: ignore[assignment]
    rows = np.round(trace["t_s"] / dt_s).astype(int) - 1
    demand = np.array([ticks[k].apu_demand_w for k in sorted(ticks)])
    bound_w = p_dem_bound_w(codec, ticks)
    d_demand_w = 0.5 * codec.spec_of_field("apu_power_demand_w").scale
    inputs = [t.inputs for t in ticks.values() if t.inputs is not None]
    v_min = min(i.pack_voltage_v for i in inputs)
    t_s = n * dt_s
    soc_bound = (bound_w + d_demand_w) * t_s / (0.9 * v_min) / PLANT.battery.capacity_as
    locus = optimal_locus(PLANT.apu, 100.0)
    on = locus.power_w >= 3000.0
    fuel_w = locus.power_w[on] / locus.efficiency[on]
    marginal = float(np.max(np.diff(fuel_w) / np.diff(locus.power_w[on])))  # fuel W per DC W
    fuel_bound_kg = marginal * (bound_w + d_demand_w) * t_s / PLANT.fuel.lower_heating_value_j_per_kg
    soc = run["soc"][rows]  # type: ignore[index]
    fuel = run["fuel"][rows]  # type: ignore[index]
    # Figures at the time of writing (pack_bms / genset_apu): P_dem bound 28.5 / 24.7 W (the genset's
    # demand then leaves in 0.1 kW steps: +50 W), measured 7.3 / 1.1 W; SoC bound 1.9e-4 / 5.0e-4,
    # measured 1.2e-6 / 2.6e-6; fuel bound 0.66 / 1.69 g, measured 0.004 / 0.010 g of 50.1 g.
    assert np.max(np.abs(demand[rows] - trace["apu_demand_w"])) <= bound_w
    assert np.max(np.abs(soc - trace["soc_frac"])) <= soc_bound
    assert np.max(np.abs(fuel - trace["fuel_used_kg"])) <= fuel_bound_kg
    assert float(trace["fuel_used_kg"][-1]) > 0.04  # the APU does run


def test_charge_sustaining_starts_where_the_coarse_soc_says() -> None:
    trace = sil(0.41, 1600)
    run = pure("pack_bms", 1600, soc=0.41)
    ticks: dict[int, TickOutput] = run["ticks"]  # type: ignore[assignment]
    cs_s = next(k for k in sorted(ticks) if ticks[k].mode.label == "charge_sustaining") * 0.1
    threshold = 40.0 + 0.5 * CODECS["pack_bms"].spec_of_field("soc_pct").scale  # 40.25 %
    sil_cross_s = float(trace["t_s"][np.argmax(trace["soc_frac"] * 100.0 < threshold)])
    assert abs(cs_s - sil_cross_s) <= 1.0  # 132.8 s vs 133 s (our DBC: 141.6 s vs 142 s)
    before = np.round(trace["t_s"][trace["t_s"] < cs_s - 1.0] / 0.1).astype(int) - 1
    # charge depleting, APU off on both sides: the plant is the same to the last bit of SoC
    assert np.max(np.abs(run["soc"][before] - trace["soc_frac"][: len(before)])) <= 1e-12  # type: ignore[index]


@pytest.mark.parametrize("name", sorted(MAPS))
def test_real_time_gateway_and_emulator_through_a_mapped_dbc(name: str) -> None:
    """Smoke test of the real-time loops (MonotonicClock, 1 s); asserts only what load cannot break."""
    from gateway.service import GatewayService
    from plant_emulator.runner import EmulatorRunner

    codec = CODECS[name]
    clock = MonotonicClock()
    gateway, emulator = make_cores(RunSpec(soc_start_frac=0.40, bus_map=MAPS[name]), codec=codec, plant=PLANT,
                                   send_step_frame=False)
    settings = BusSettings("virtual", unique_channel(), fd=codec.is_fd)
    with BusPort(settings, clock, **bus_ports_ids(codec, "gateway")) as gp, \
            BusPort(settings, clock, **bus_ports_ids(codec, "emulator")) as ep:
        service = GatewayService(gateway, gp, clock, sync=False)
        runner = EmulatorRunner(emulator, ep, clock, sync=False)
        thread = threading.Thread(target=runner.run, name="emulator")
        thread.start()
        try:
            summary = service.run(max_ticks=10)
        finally:
            runner.request_stop()
            thread.join()
        assert gp.counts["tx_refused"] == 0
    assert summary["ticks"] == 10 and summary["internal_errors"] == 0
    assert summary["core"]["accepted"] > 0 and summary["core"]["rejected"] == 0
    assert emulator.demand_frames >= 1 and runner.steps >= 1


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
@pytest.mark.parametrize("name", sorted(MAPS))
def test_logs_keep_29_bit_and_fd_frames_and_replay_them(tmp_path: Path, name: str, suffix: str) -> None:
    log = tmp_path / f"run{suffix}"
    codec = CODECS[name]
    run = run_bus_lockstep(RunSpec(soc_start_frac=0.40, bus_map=MAPS[name], faults=("error-burst:2@7",)), 120,
                           log_path=log, sync_timeout_s=10.0)
    frames = list(read_log(log))
    keys = {f.key for f in frames if not f.is_error_frame}
    sent = [m for m in codec.messages if m != codec.weight_message]  # no one sends weights in this run
    assert {codec.frame_key(m) for m in sent} <= keys
    for m in codec.messages:
        b = codec.bound(m)
        mine = [f for f in frames if f.key == b.key and not f.is_error_frame]
        assert all(len(f.data) == b.length and f.is_fd == b.is_fd for f in mine), m
    core = GatewayCore(codec, make_ems_config(), PLANT)
    result = replay(frames, core)
    assert result.timing == "lock-step" and len(result.rows) == run.gateway["ticks"] == 120
    assert result.compared == 120 and result.max_demand_difference_w == 0.0
    # the gateway's own (Tx) frames of every tick, byte for byte: all its mapped output messages
    assert result.own_ticks and result.frames_differing == 0
    assert result.frames_compared == 120 * len(codec.output_messages)
    assert core.counts()["mode_ticks"] == run.gateway_core.counts()["mode_ticks"]
    assert core.counts()["rejected"] == 0


# -- the TX side: only the mapped output messages, whatever happens ---------------------
def test_the_gateway_port_refuses_every_other_id() -> None:
    codec = CODECS["genset_apu"]
    settings = BusSettings("virtual", unique_channel(), fd=True)
    with BusPort(settings, SimClock(), name="gw", **bus_ports_ids(codec, "gateway")) as gw, \
            BusPort(settings, SimClock(), name="peer") as peer:
        allowed = codec.out_frame("EMS_GenCommand", codec.encode("EMS_GenCommand",
                                                                {"apu_enable": 0.0, "apu_power_demand_w": 0.0}, 0))
        others = [OutFrame(0x200, bytes(8)),  # our own DBC's demand id: not an output of this map
                  OutFrame(0x3B0, bytes(8), is_extended_id=True),  # the right number, but 29-bit
                  codec.out_frame("GEN_Status", bytes(16)),  # an input of the map
                  OutFrame(0x004, bytes(8), is_error_frame=True)]
        assert [gw.send(f) for f in others] == [False] * 4
        assert gw.counts["tx_refused"] == 4 and gw.counts["tx"] == 0
        assert gw.send(allowed)
        rx = peer.get(5.0)
        assert rx is not None and rx.key == (0x3B0, False) and rx.data == allowed.data
        assert peer.get(0.05) is None  # nothing else reached the bus
    with pytest.raises(BusError, match="TX allow-list is empty"):
        BusPort(settings, SimClock(), send_ids=[])
    with pytest.raises(BusError, match="not a valid 11-bit id"):
        BusPort(settings, SimClock(), send_ids=[0x800])


def test_socketcan_kernel_filters_name_11_and_29_bit_ids_apart() -> None:
    from runtime.bus import kernel_filters

    codec = CODECS["pack_bms"]
    filters = kernel_filters(bus_ports_ids(codec, "gateway")["receive_ids"])
    assert {"can_id": 0x18FF01F3, "can_mask": 0x1FFFFFFF, "extended": True} in filters
    assert {"can_id": 0x050, "can_mask": 0x7FF, "extended": False} in filters
    assert len(filters) == len(codec.monitored)
    assert kernel_filters([0x110, (0x110, False)]) == [{"can_id": 0x110, "can_mask": 0x7FF, "extended": False}]


@pytest.mark.parametrize("name", sorted(MAPS))
def test_whatever_the_inputs_the_core_only_builds_mapped_output_frames(name: str) -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    codec = CODECS[name]
    allowed = {codec.frame_key(m) for m in codec.output_messages}
    known = [codec.frame_key(m) for m in codec.messages]

    @settings(max_examples=80, deadline=None, derandomize=True)
    @given(st.lists(st.tuples(st.one_of(st.sampled_from(known), st.tuples(st.integers(0, 0x1FFFFFFF), st.booleans())),
                              st.binary(min_size=0, max_size=64), st.booleans()), max_size=40))
    def check(frames: list[tuple[tuple[int, bool], bytes, bool]]) -> None:
        core = GatewayCore(codec, make_ems_config(), PLANT)
        for k, ((fid, ext), data, err) in enumerate(frames):
            core.on_frame(k * 10**7, RxFrame(fid, data, is_extended_id=ext, is_error_frame=err))
            out = core.tick(k * 10**7)
            assert {f.key for f in out.frames} == allowed and not any(f.is_error_frame for f in out.frames)
        assert {f.key for f in core.shutdown_frames()} == allowed

    check()


# -- faults and absent fields through a mapped DBC --------------------------------------
@pytest.mark.parametrize(("name", "spec", "first", "back"), [
    ("genset_apu", "corrupt-crc:GEN_Status@2-4", 23, 49),  # J1850 CRC: the same row as our CRC
    ("pack_bms", "freeze-counter:BMS_PackInfo@2-3", 24, 41),  # counter only: still caught
    ("pack_bms", "drop:BMS_PackInfo@2-4", 23, 49),
])
def test_faults_through_a_mapped_dbc_follow_the_fault_table(name: str, spec: str, first: int, back: int) -> None:
    run = pure(name, back + 5, faults=(spec,), strategy="load-following")
    ticks: dict[int, TickOutput] = run["ticks"]  # type: ignore[assignment]
    for k in range(back + 5):
        expected = "fault" if first <= k < back else "charge_sustaining"
        assert ticks[k].mode.label == expected, (k, ticks[k].mode.label)
        if expected == "fault":
            assert (ticks[k].apu_enable, ticks[k].apu_demand_w) == (False, 0.0)


def test_faults_a_message_cannot_take_are_refused() -> None:
    from plant_emulator.faults import parse_fault

    with pytest.raises(FaultSpecError, match="BMS_PackInfo has no checksum"):
        parse_fault("corrupt-crc:BMS_PackInfo@2-3", CODECS["pack_bms"])
    with pytest.raises(FaultSpecError, match="unknown message 'BMS_PackStatus'"):
        parse_fault("drop:BMS_PackStatus@2-3", CODECS["pack_bms"])


def test_the_emulator_refuses_a_cycle_time_it_cannot_play(tmp_path: Path) -> None:
    text = Path(MAPS["pack_bms"]).read_text().replace('dbc = ["', f'dbc = ["{EXAMPLES}/').replace(
        '", "../', f'", "{EXAMPLES}/../')
    path = tmp_path / "odd.toml"
    path.write_text(text.replace('counter_signal = "PackAlive"', 'counter_signal = "PackAlive"\ncycle_time_ms = 150'))
    codec = codec_from_files(None, str(path))
    assert codec.period_ms["BMS_PackInfo"] == 150  # the gateway is fine with it (timeout 450 ms)
    with pytest.raises(ValueError, match="message BMS_PackInfo: cycle time 150 ms is not a whole number of plant "
                                         r"steps \(100 ms\)"):
        make_cores(RunSpec(soc_start_frac=0.40), codec=codec, plant=PLANT)


def test_absent_fields_read_their_fallbacks(tmp_path: Path) -> None:
    text = Path(MAPS["genset_apu"]).read_text().replace('dbc = ["', f'dbc = ["{EXAMPLES}/').replace(
        '", "../', f'", "{EXAMPLES}/../')
    for field, signal in (("vehicle_speed_kmh", "VCU_VehicleSpeed"), ("traction_power_req_kw", "VCU_TractionPowerReq"),
                          ("charger_power_kw", "VCU_ChargerPower"), ("dc_bus_voltage_v", "GEN_DcVoltage")):
        message = "GEN_Status" if field.startswith("dc") else "VCU_Vehicle"
        text = text.replace(f'[bus_map.fields.{field}]\nmessage = "{message}"\nsignal = "{signal}"',
                            f"[bus_map.fields.{field}]\nabsent = true")
    text = text.replace('[bus_map.messages.VCU_Vehicle]\nprotection = "e2e_profile2"\nchecksum_signal = '
                        '"VCU_Vehicle_CRC"\ncounter_signal = "VCU_Vehicle_Counter"', "")
    path = tmp_path / "no_vcu.toml"
    path.write_text(text)
    codec = codec_from_files(None, str(path))
    assert codec.groups["VCU_Vehicle"] == () and "VCU_Vehicle" not in codec.inbound_messages
    gateway, emulator = make_cores(RunSpec(soc_start_frac=0.40), codec=codec, plant=PLANT)
    ticks: list[TickOutput] = []
    run_lockstep(gateway, emulator, 80, lambda step, frames, tick: ticks.append(tick) if tick else None)
    assert {t.mode.label for t in ticks} == {"charge_sustaining"}  # no VCU at all: never Degraded
    for t in ticks:
        assert t.inputs is not None and t.inputs.vehicle_speed_mps == 0.0 and t.inputs.charger_power_w == 0.0
        assert t.inputs.dc_bus_voltage_v == t.inputs.pack_voltage_v  # one DC node


def test_the_flood_budget_tells_29_bit_ids_from_11_bit_ones() -> None:
    # gateway/intake.py on a map with 29-bit inputs: an id is its number and its format
    from gateway.intake import Shed, within_budget

    codec = CODECS["pack_bms"]
    monitored = [codec.frame_key(m) for m in codec.monitored]
    pack_id, pack_ext = codec.frame_key("BMS_PackInfo")
    apu_id, apu_ext = codec.frame_key("APU_Status")
    assert pack_ext and not apu_ext

    def genuine(message: str, n: int) -> RxFrame:
        arbitration_id, extended = codec.frame_key(message)
        data = codec.encode(message, dict.fromkeys(codec.fields_of(message), 0.0), n)
        return RxFrame(arbitration_id, data, n, is_extended_id=extended)

    apu = genuine("APU_Status", 0)
    frames = [RxFrame(apu_id, apu.data, i, is_extended_id=True) for i in range(100)]  # 29-bit: not ours
    frames += [RxFrame(apu_id, bytes([apu.data[0] ^ 0xFF]) + apu.data[1:], 100 + i) for i in range(10)]  # bad CRC
    frames += [genuine("BMS_PackInfo", 200 + i) for i in range(6)] + [genuine("APU_Status", 300)]
    kept, shed = within_budget(frames, monitored, 16, 2, codec.crc_ok)
    assert shed == Shed(foreign=100, corrupt=10, older=4, over_budget=0)
    assert [(f.t_ns, f.is_extended_id) for f in kept] == [(204, True), (205, True), (300, False)]
    assert codec.crc_ok(pack_id, genuine("BMS_PackInfo", 1).data, True)
    assert not codec.crc_ok(pack_id, genuine("BMS_PackInfo", 1).data, False)  # the 11-bit id is not the map's
