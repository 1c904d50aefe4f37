"""One time base per run (runtime/timebase.py, docs/TELEMETRY.md "Time"): the gateway follows
the emulator's real-time SIM_Step, lock-step keeps k * period, the emulator catches up missed
deadlines, and the recorder puts a producer that started later on the recording's timeline.
All on injected time (SimClock or plain numbers): nothing here depends on machine load."""

from __future__ import annotations

from pathlib import Path

import pytest
from hil_support import CODEC, PLANT

from dbc.frames import OutFrame, RxFrame
from dbc.messages import STEP_MODE_LOCKSTEP, STEP_MODE_REALTIME
from gateway.app.lockstep import RunSpec, make_cores, run_lockstep
from gateway.core import GatewayConfig, GatewayCore
from gateway.ems.config import make_ems_config
from plant_emulator.runner import EmulatorRunner
from runtime.clock import SimClock
from runtime.telemetry.publisher import ListPublisher
from runtime.timebase import REBASE_TOLERANCE_NS, RunTimeBase, TimeSource

MS = 1_000_000
S = 1_000_000_000
EPOCH = 1_700_000_000 * S
IDS = CODEC.frame_ids


def step_frame(step: int, counter: int, t_ns: int, mode: int = STEP_MODE_REALTIME) -> RxFrame:
    data = CODEC.encode("SIM_Step", {"step_mode": float(mode), "step_number": float(step),
                                     "step_period_ms": 100.0}, counter)
    return RxFrame(IDS["SIM_Step"], data, t_ns)


# -- the pure time base ----------------------------------------------------------------------

def test_own_origin_until_the_emulator_is_heard_then_its_step_zero() -> None:
    tb = RunTimeBase(epoch_offset_ns=EPOCH)
    assert tb.run_start_ns is None
    tb.start(10 * S)
    tb.start(11 * S)  # only the first tick sets it
    assert (tb.source, tb.sim_time_s(12 * S), tb.run_start_ns) == (TimeSource.OWN, 2.0, EPOCH + 10 * S)
    notice = tb.follow_step(15 * S + 3 * MS, step=20, period_ns=100 * MS)  # plant started at 13.003 s
    assert notice is not None and "follows the emulator" in notice and "+3.003 s" in notice
    assert tb.source is TimeSource.EMULATOR and tb.origin_ns == 13 * S + 3 * MS
    assert tb.sim_time_s(15 * S + 3 * MS) == pytest.approx(2.0)


def test_jitter_is_ignored_a_new_run_or_a_jump_rebases_once_three_steps_agree() -> None:
    tb = RunTimeBase()
    tb.follow_step(1 * S, 0, 100 * MS)
    assert tb.follow_step(1 * S + 100 * MS + 40 * MS, 1, 100 * MS) is None  # 40 ms late frame
    assert tb.origin_ns == 1 * S and tb.rebases == 0
    shift = REBASE_TOLERANCE_NS + 1  # the emulator's clock moved by more than 1 s
    assert tb.follow_step(1 * S + 200 * MS + shift, 2, 100 * MS) is None  # 1st and 2nd vote
    assert tb.follow_step(1 * S + 300 * MS + shift, 3, 100 * MS) is None and tb.origin_ns == 1 * S
    notice = tb.follow_step(1 * S + 400 * MS + shift, 4, 100 * MS)
    assert notice is not None and "clock moved" in notice and "3 consecutive" in notice
    assert (tb.origin_ns, tb.rebases, tb.ignored_steps) == (1 * S + shift, 1, 2)
    for k in range(3):  # steps went back: a new emulator run, followed at its 3rd step
        notice = tb.follow_step(60 * S + k * 100 * MS, k, 100 * MS)
    assert notice is not None and "new run" in notice and tb.origin_ns == 60 * S and tb.rebases == 2


def test_a_forged_real_time_step_costs_nothing_and_is_counted() -> None:
    """Chaos run finding: one CRC-valid SIM_Step with a random step number moved sim_time by
    ~1e11 s and back at the next genuine step (the recorder then rejected the records)."""
    tb = RunTimeBase()
    for k in range(5):
        tb.follow_step(10 * S + k * 100 * MS, 100 + k, 100 * MS)
    origin = tb.origin_ns
    assert tb.follow_step(10 * S + 520 * MS, 3_523_120_805, 100 * MS) is None  # forged, huge
    assert tb.follow_step(10 * S + 540 * MS, 7, 100 * MS) is None  # forged, going back
    for k in range(5, 10):  # the genuine steps go on as if nothing happened
        assert tb.follow_step(10 * S + k * 100 * MS, 100 + k, 100 * MS) is None
    assert (tb.origin_ns, tb.rebases, tb.ignored_steps, tb.last_step) == (origin, 0, 2, 109)
    # forged steps interleaved with a genuine new run only delay it: k, k+1, k+2 must be consecutive
    steps = [0, 2_956_491_328, 1, 2, 3]
    notices = [tb.follow_step(90 * S + k * 100 * MS, k, 100 * MS) if k < 100 else
               tb.follow_step(90 * S + 150 * MS, k, 100 * MS) for k in steps]
    assert notices[:4] == [None] * 4 and notices[4] is not None and tb.origin_ns == 90 * S


def test_lockstep_time_is_the_step_time_and_has_no_run_start() -> None:
    tb = RunTimeBase(epoch_offset_ns=EPOCH)
    tb.use_lockstep()
    tb.start(5 * S)
    assert tb.follow_step(9 * S, 3, 100 * MS) is None
    assert tb.sim_time_s(300 * MS) == pytest.approx(0.3) and tb.run_start_ns is None


# -- the gateway core ------------------------------------------------------------------------

def test_gateway_in_real_time_takes_the_run_start_from_real_time_steps_only() -> None:
    pub = ListPublisher()
    core = GatewayCore(CODEC, make_ems_config(), PLANT, GatewayConfig(epoch_offset_ns=EPOCH), pub)
    core.tick(1 * S)  # before any plant frame: its own first tick is sim_time 0
    core.on_frame(1 * S + 50 * MS, step_frame(5, 0, 0, mode=STEP_MODE_LOCKSTEP))  # not a time reference
    core.tick(1 * S + 100 * MS)
    core.on_frame(2 * S + 7 * MS, step_frame(7, 1, 0))  # real time: the run started at 1.307 s
    core.tick(2 * S + 50 * MS)
    ems = pub.by_stream("gateway/ems")
    assert [r["sim_time_s"] for r in ems] == pytest.approx([0.0, 0.1, 0.743])
    assert [r["run_start_ns"] for r in ems] == [EPOCH + 1 * S] * 2 + [EPOCH + 1307 * MS]
    assert [r["t_ns"] for r in ems] == [EPOCH + 1 * S, EPOCH + 1100 * MS, EPOCH + 2050 * MS]
    assert any("follows the emulator" in e["text"] for e in pub.by_stream("gateway/event"))


def test_lockstep_records_carry_step_time_and_the_bus_time_of_the_step() -> None:
    from gateway.sync import SyncSequencer

    pub = ListPublisher()
    core = GatewayCore(CODEC, make_ems_config(), PLANT, GatewayConfig(epoch_offset_ns=EPOCH), pub)
    seq = SyncSequencer(core)
    for k in range(3):
        seq.feed(step_frame(k, k, t_ns=77 * S + k * 7 * MS, mode=STEP_MODE_LOCKSTEP))  # 7 ms per step
    ems = pub.by_stream("gateway/ems")
    assert [r["sim_time_s"] for r in ems] == pytest.approx([0.0, 0.1, 0.2])
    assert [r["t_ns"] for r in ems] == [EPOCH + 77 * S + k * 7 * MS for k in range(3)]
    assert all("run_start_ns" not in r for r in ems)
    core.publish_config(123 * S)
    (config,) = pub.by_stream("gateway/config")
    assert config["sim_time_s"] == pytest.approx(0.2) and config["t_ns"] == EPOCH + 123 * S


def test_the_pure_lockstep_sends_lockstep_steps_byte_for_byte_as_before() -> None:
    gateway, emulator = make_cores(RunSpec(), codec=CODEC, plant=PLANT)
    steps: list[OutFrame] = []
    run_lockstep(gateway, emulator, 3, lambda k, frames, tick: steps.extend(
        f for f in frames if f.arbitration_id == IDS["SIM_Step"]))
    for k, f in enumerate(steps):
        d = CODEC.decode(f.arbitration_id, f.data)
        assert d.ok and d.fields["step_mode"] == STEP_MODE_LOCKSTEP and d.fields["step_number"] == k
        assert f.data[1] >> 4 == 0  # bits 12..15 zero, as in logs made before SIM_StepMode existed


def test_gateway_sim_time_survives_a_forged_real_time_step() -> None:
    pub = ListPublisher()
    core = GatewayCore(CODEC, make_ems_config(), PLANT, GatewayConfig(epoch_offset_ns=EPOCH), pub)
    for k in range(6):
        t = 1 * S + k * 100 * MS
        core.on_frame(t + 2 * MS, step_frame(10 + k, k % 16, 0))
        if k == 3:  # a CRC-valid forged step, counter in sequence, a huge step number
            core.on_frame(t + 3 * MS, step_frame(1_566_004_930, (k + 1) % 16, 0))
        core.tick(t + 50 * MS)
    times = [r["sim_time_s"] for r in pub.by_stream("gateway/ems")]
    assert times == pytest.approx([1.05 + 0.1 * k for k in range(6)], abs=0.01)
    assert not any("re-based" in e["text"] for e in pub.by_stream("gateway/event"))
    assert core.time_base.ignored_steps == 1


# -- the emulator in real time ---------------------------------------------------------------

class StallingPort:
    """Takes the emulator's frames; the 5th drain stalls the process for 350 ms (SimClock)."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.up = True
        self.drains = 0
        self.sent: list[tuple[OutFrame, int | None]] = []

    def get(self, timeout_s: float | None) -> RxFrame | None:
        return None

    def drain(self, limit: int = 4096) -> list[RxFrame]:
        self.drains += 1
        if self.drains == 5:
            self.clock.advance_ns(350 * MS)
        return []

    def send(self, frame: OutFrame, t_ns: int | None = None) -> bool:
        self.sent.append((frame, t_ns))
        return True


def test_real_time_emulator_catches_up_missed_deadlines_and_sends_real_time_steps() -> None:
    pub = ListPublisher()
    _, emulator = make_cores(RunSpec(soc_start_frac=0.40), codec=CODEC, plant=PLANT, emulator_publisher=pub,
                             epoch_offset_ns=EPOCH)
    clock = SimClock(start_ns=50 * S)
    port = StallingPort(clock)
    runner = EmulatorRunner(emulator, port, clock, sync=False)
    runner.run(max_steps=20)
    plant = pub.by_stream("emulator/plant")
    # a 350 ms stall after step 4's wake-up (50.4 s): the next wake-up is at 50.75 s, inside
    # step 7's period, so steps 5 and 6 are caught up (stepped, not emitted) and 7 is emitted
    steps = [r["step"] for r in plant]
    assert steps[:6] == [0, 1, 2, 3, 4, 7] and steps[-1] == 20
    assert runner.late_steps == 2 and emulator.step == 20
    for r in plant:  # k * dt since step 0, whatever the stall did; bus time is the emission's
        assert r["run_start_ns"] == EPOCH + 50 * S
        assert r["t_ns"] - r["run_start_ns"] >= round(r["sim_time_s"] * 1e9) - 1
    stamps = {t for f, t in port.sent if f.arbitration_id == IDS["BMS_PackStatus"]}
    assert stamps == {r["t_ns"] - EPOCH for r in plant}  # the log's time = the telemetry's bus time
    modes = {CODEC.decode(f.arbitration_id, f.data).fields["step_mode"] for f, _ in port.sent
             if f.arbitration_id == IDS["SIM_Step"]}
    assert modes == {STEP_MODE_REALTIME}


# -- the recorder ----------------------------------------------------------------------------

def test_recorder_puts_a_later_producer_on_the_recordings_timeline(tmp_path: Path) -> None:
    from dashboards.readback import read_scalars, read_text_log
    from dashboards.rrd_writer import RigRecording

    path = tmp_path / "align.rrd"
    w = RigRecording("align", lambda part: path, clock=lambda: 0.0)
    start_gw, start_emu = EPOCH, EPOCH + 5 * S  # the emulator started 5 s after the gateway
    for k in range(10):
        w.add("gateway/ems", {"sim_time_s": k * 0.1, "t_ns": start_gw + k * 100 * MS, "step": k,
                              "run_start_ns": start_gw, "apu_demand_w": 1.0})
        w.add("emulator/plant", {"sim_time_s": k * 0.1, "t_ns": start_emu + k * 100 * MS, "step": k,
                                 "run_start_ns": start_emu, "soc_frac": 0.4})
        w.add("gateway/event", {"sim_time_s": 0.5, "t_ns": EPOCH, "step": 0, "text": "lock-step style",
                                "level": "INFO"})  # no run start: taken as it is
    w.close()
    t_gw, _ = read_scalars(path, "/gateway/power/apu_demand_w")
    t_emu, _ = read_scalars(path, "/plant/soc/soc_frac")
    assert list(t_gw) == [k * 100 * MS for k in range(10)]
    assert list(t_emu) == [5 * S + k * 100 * MS for k in range(10)]
    events = [text for _, text, _ in read_text_log(path, "/recorder/events")]
    assert any("emulator: sim_time aligned" in e and "+5.000 s" in e for e in events)
    assert {t for t, _, _ in read_text_log(path, "/gateway/events")} == {500 * MS}


def test_lockstep_bus_time_in_telemetry_is_the_can_logs_time(tmp_path: Path) -> None:
    """The issue's lock-step run: the .rrd's bus_time started minutes before the CAN log."""
    from gateway.app.demo import run_bus_lockstep
    from runtime.bus import read_log

    pub = ListPublisher()
    log = tmp_path / "gw.log"
    run = run_bus_lockstep(RunSpec(soc_start_frac=0.40), 30, log_path=log, gateway_publisher=pub,
                           emulator_publisher=pub, sync_timeout_s=10.0)
    assert run.gateway["ticks"] == 30
    tx = sorted(f.t_ns for f in read_log(log) if not f.is_rx and f.arbitration_id == IDS["EMS_ApuDemand"])
    steps = sorted(f.t_ns for f in read_log(log) if f.arbitration_id == IDS["SIM_Step"])
    ticks = [r["t_ns"] for r in pub.by_stream("gateway/ems")]
    # every tick's bus time is its SIM_Step's receipt and its own frames' log time (candump
    # keeps 6 decimals of a float64 epoch second: within 2 us)
    assert all(min(abs(t - x) for x in tx) <= 2_000 and min(abs(t - x) for x in steps) <= 2_000 for t in ticks)
    plant = [r["t_ns"] for r in pub.by_stream("emulator/plant")]
    assert min(plant) >= min(steps) - 1 * S and max(plant) <= max(tx) + 1 * S  # the same clock, same run
    assert [r["sim_time_s"] for r in pub.by_stream("gateway/ems")] == pytest.approx([k * 0.1 for k in range(30)])
