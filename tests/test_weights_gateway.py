"""Section 6 weights in the gateway core: the EMS_WeightCmd frame and the rig's zenoh command,
one test per row of docs/FAULTS.md (rows 30-37). Time is passed in (ns); no bus, no clock.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hil_support import CODEC, PLANT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_gateway_core import NOMINAL

from dbc import DEFAULT_DBC_PATH
from dbc.codec import BusMapError, DbcError, load_codec
from dbc.frames import OutFrame, RxFrame
from dbc.messages import INBOUND, WEIGHT_MESSAGE
from gateway.app.lockstep import RunSpec, make_cores
from gateway.core import GatewayCore, TickOutput
from gateway.ems.config import make_ems_config
from gateway.service import GatewayService
from runtime.busmap_file import read_bus_map
from runtime.clock import SimClock
from runtime.telemetry.publisher import ListPublisher
from runtime.telemetry.registry import GATEWAY_EMS

MS = 1_000_000
TICK_NS = 100 * MS
WEIGHT_ID = CODEC.frame_ids[WEIGHT_MESSAGE]
ZONE3 = {"wear_weight_kg_per_pct": 0.0, "zone_weight": 3.0}


def core(**ems: Any) -> tuple[GatewayCore, ListPublisher]:
    publisher = ListPublisher()
    return GatewayCore(CODEC, make_ems_config(**ems), PLANT, publisher=publisher), publisher


def inputs(c: GatewayCore, k: int) -> None:
    for message in INBOUND:
        c.on_frame(k * TICK_NS, RxFrame(CODEC.frame_ids[message], CODEC.encode(message, NOMINAL[message], k % 16)))


def weight_frame(fields: dict[str, float], counter: int, *, raw: bool = False, crc: int | None = None) -> RxFrame:
    if raw or crc is not None:
        return RxFrame(WEIGHT_ID, CODEC.encode_raw(WEIGHT_MESSAGE, fields, counter, crc=crc))
    return RxFrame(WEIGHT_ID, CODEC.encode(WEIGHT_MESSAGE, fields, counter))


def ticks(c: GatewayCore, k0: int, n: int, weight: dict[int, list[RxFrame]] | None = None) -> list[TickOutput]:
    """Ticks k0..k0+n-1 with every input fresh; ``weight[k]``: weight frames before tick k."""
    outs = []
    for k in range(k0, k0 + n):
        inputs(c, k)
        for rx in (weight or {}).get(k, []):
            c.on_frame(k * TICK_NS, rx)
        outs.append(c.tick(k * TICK_NS))
    return outs


def weights_of(pub: ListPublisher) -> list[tuple[float, float, str]]:
    return [(r["wear_weight_kg_per_pct"], r["zone_weight"], r["weights_source"]) for r in pub.by_stream("gateway/ems")]


def texts(outs: list[TickOutput]) -> list[str]:
    return [text for out in outs for _, text in out.notices]


def test_record_fields_match_the_registry() -> None:
    c, pub = core()
    ticks(c, 0, 1)
    record = pub.by_stream("gateway/ems")[0]
    assert {f.name for f in GATEWAY_EMS.fields} <= set(record) | {"step"}
    assert (record["wear_weight_kg_per_pct"], record["zone_weight"], record["weights_source"]) == (0.0, 0.0, "config")


def test_row30_a_valid_command_acts_from_the_next_tick_and_is_recorded() -> None:
    c, pub = core()
    outs = ticks(c, 0, 3, {1: [weight_frame(ZONE3, 0)]})
    assert weights_of(pub) == [(0.0, 0.0, "config"), (0.0, 3.0, "bus"), (0.0, 3.0, "bus")]
    assert c.strategy.weights() == (0.0, 3.0)
    assert "weights now wear 0 kg/%, zone 3 (from bus)" in texts(outs)
    status = c.counts()["weights"]
    assert status == {"wear_weight_kg_per_pct": 0.0, "zone_weight": 3.0, "source": "bus", "changes": 1,
                      "bus_accepted": 1, "bus_rejected": 0, "rig_accepted": 0, "rig_rejected": 0}
    # the wire's resolution: 0.02 kg/%, 0.01
    ticks(c, 3, 1, {3: [weight_frame({"wear_weight_kg_per_pct": 12.34, "zone_weight": 0.07}, 1)]})
    wear, zone = c.strategy.weights()
    assert wear == pytest.approx(12.34, abs=0.01) and zone == pytest.approx(0.07, abs=0.005)


@pytest.mark.parametrize(("variant", "reason"), [
    ("zone_out_of_range", "out_of_range"), ("wear_out_of_range", "out_of_range"),
    ("bad_crc", "bad_crc"), ("short", "bad_length"), ("raw_all_ones", "out_of_range"), ("masquerade", "bad_crc")])
def test_rows31_32_a_bad_frame_changes_nothing_and_is_counted(variant: str, reason: str) -> None:
    c, pub = core(zone_weight=0.5)

    def bad(k: int) -> RxFrame:  # a new counter each time: only the fault under test
        return {
            "zone_out_of_range": lambda: weight_frame({**ZONE3, "zone_weight": 100.02}, k % 16, raw=True),
            "wear_out_of_range": lambda: weight_frame({**ZONE3, "wear_weight_kg_per_pct": 1000.04}, k % 16, raw=True),
            "bad_crc": lambda: weight_frame(ZONE3, k % 16, crc=(weight_frame(ZONE3, k % 16).data[0] ^ 0x55)),
            "short": lambda: RxFrame(WEIGHT_ID, weight_frame(ZONE3, k % 16).data[:6]),
            # another message's frame under the weight command's id: its data id differs
            "masquerade": lambda: RxFrame(WEIGHT_ID, CODEC.encode("VCU_Vehicle", NOMINAL["VCU_Vehicle"], k % 16)),
            "raw_all_ones": lambda: weight_frame({"wear_weight_kg_per_pct": 1310.7, "zone_weight": 655.35}, k % 16,
                                                 raw=True),
        }[variant]()

    outs = ticks(c, 0, 12, {k: [bad(k)] for k in range(1, 12)})
    assert {w for w in weights_of(pub)} == {(0.0, 0.5, "config")}
    assert c.counts()["rejected_by_reason"] == {reason: 11}
    assert c.counts()["weights"]["bus_rejected"] == 11
    # warned, rate limited to one report per second (gateway.warn_interval_s)
    warnings = [t for t in texts(outs) if "EMS_WeightCmd" in t]
    assert 1 <= len(warnings) <= 2 and f"EMS_WeightCmd {reason}" in warnings[0]


def test_row33_counter_replay_and_jump_are_rejected() -> None:
    c, pub = core()
    genuine = {"wear_weight_kg_per_pct": 0.0, "zone_weight": 0.0}
    frames = {1: [weight_frame(genuine, 4)],
              2: [weight_frame(ZONE3, 4)],  # a replay of the genuine counter: counter_repeat
              3: [weight_frame(ZONE3, 12)],  # 8 ahead: counter_jump, then one resync frame
              4: [weight_frame(ZONE3, 13)]}  # in sequence with the jump, but resync: not used
    ticks(c, 0, 6, frames)
    assert all(w[:2] == (0.0, 0.0) for w in weights_of(pub))
    counts = c.counts()
    assert counts["rejected_by_reason"] == {"counter_repeat": 1, "counter_jump": 1} and counts["resync"] == 1


def test_row34_a_stale_command_falls_back_to_the_configured_weights_after_3_s() -> None:
    c, pub = core(zone_weight=0.5)
    frames = {k: [weight_frame(ZONE3, k // 10)] for k in range(10, 31, 10)}  # at 1, 2, 3 s; then silence
    outs = ticks(c, 0, 70, frames)
    sources = weights_of(pub)
    # the last frame came at tick 30 (3.0 s): fresh up to 6.0 s inclusive, stale at tick 61
    assert sources[9] == (0.0, 0.5, "config") and sources[10] == (0.0, 3.0, "bus")
    assert sources[60] == (0.0, 3.0, "bus") and sources[61] == (0.0, 0.5, "config")
    stale = [t for t in texts(outs) if "stale" in t]
    assert stale == ["weight command EMS_WeightCmd stale: back to the config weights (wear 0 kg/%, zone 0.5)"]
    assert [lvl for out in outs for lvl, t in out.notices if "stale" in t] == ["WARN"]
    # the sender comes back: its first frame re-learns the counter and acts at once
    ticks(c, 70, 1, {70: [weight_frame(ZONE3, 9)]})
    assert weights_of(pub)[-1] == (0.0, 3.0, "bus")


def test_row35_rig_command_is_the_new_base_and_the_bus_overrides_it_while_fresh() -> None:
    c, pub = core()
    assert c.on_rig_weights(0, {"zone_weight": 2.0})
    ticks(c, 0, 1)
    assert weights_of(pub)[-1] == (0.0, 2.0, "zenoh")
    assert c.on_rig_weights(0, {"wear_weight_kg_per_pct": 10.0})  # the other weight stays
    ticks(c, 1, 1, {1: [weight_frame(ZONE3, 0)]})
    assert weights_of(pub)[-1] == (0.0, 3.0, "bus")  # the fresh bus command wins
    assert c.on_rig_weights(0, {"zone_weight": 1.0})  # taken as the base, not in effect yet
    ticks(c, 2, 40)
    assert weights_of(pub)[-1] == (10.0, 1.0, "zenoh")  # bus stale after 3 s: back to the rig's


@pytest.mark.parametrize("bad", [{"zone_weight": 101.0}, {"wear_weight_kg_per_pct": -1.0},
                                 {"zone_weight": math.nan}, {"zone_weight": math.inf}, {"zone": 1.0},
                                 {"zone_weight": True}])
def test_row36_a_bad_rig_command_changes_nothing(bad: dict[str, float]) -> None:
    c, pub = core()
    assert not c.on_rig_weights(0, bad)
    outs = ticks(c, 0, 2)
    assert weights_of(pub) == [(0.0, 0.0, "config")] * 2
    assert c.counts()["weights"]["rig_rejected"] == 1
    assert any("zenoh cmd/ems_weights" in t for t in texts(outs))


def test_row37_a_flood_of_weight_commands_between_two_ticks() -> None:
    """5000 frames between two ticks: CRC-valid in sequence with alternating values, replays
    and garbage. The tick happens, uses the newest accepted frame, warns once."""
    c, pub = core()
    flood = []
    for n in range(5000):
        kind = n % 3
        if kind == 0:
            flood.append(weight_frame({"wear_weight_kg_per_pct": float(n % 7), "zone_weight": float(n % 5)},
                                      (n // 3) % 16))
        elif kind == 1:
            flood.append(flood[-1])  # replay
        else:
            flood.append(RxFrame(WEIGHT_ID, bytes([n % 256]) * 8))
    outs = ticks(c, 0, 2, {1: flood})
    newest = CODEC.decode(WEIGHT_ID, flood[4998].data).fields
    assert weights_of(pub)[1][:2] == (newest["wear_weight_kg_per_pct"], newest["zone_weight"])
    assert [out.step for out in outs] == [0, 1]
    assert len([t for t in texts(outs) if "rejected frames" in t]) == 1


class WeightFloodPort:
    """Real-time service on a SimClock: each drain the plant's frames plus ``flood`` CRC-valid
    weight commands from a sender gone mad (in sequence, a new value every frame)."""

    def __init__(self, clock: SimClock, flood: int) -> None:
        _, self.emulator = make_cores(RunSpec(strategy="load-following", soc_start_frac=0.40), codec=CODEC,
                                      plant=PLANT, send_step_frame=False)
        self.clock, self.flood, self.up, self.drains, self.n = clock, flood, True, 0, 0

    def get(self, timeout_s: float | None) -> RxFrame | None:
        return None

    def drain(self, limit: int = 4096) -> list[RxFrame]:
        t_ns = self.clock.now_ns()
        if self.drains:
            self.emulator.advance(t_ns)
        self.drains += 1
        frames = [f.to_rx(t_ns) for f in self.emulator.emit(t_ns)]
        for _ in range(self.flood):
            self.n += 1
            fields = {"wear_weight_kg_per_pct": float(self.n % 1000), "zone_weight": float(self.n % 100)}
            frames.append(RxFrame(WEIGHT_ID, CODEC.encode(WEIGHT_MESSAGE, fields, self.n % 16), t_ns))
        return frames

    def send(self, frame: OutFrame, t_ns: int | None = None) -> bool:
        self.emulator.on_frame(self.clock.now_ns(), frame.to_rx(self.clock.now_ns()))
        return True


def test_row37_a_weight_command_flood_in_real_time_misses_no_tick() -> None:
    gateway, _ = make_cores(RunSpec(strategy="load-following", soc_start_frac=0.40), codec=CODEC,
                            plant=PLANT, send_step_frame=False)
    clock = SimClock()
    port = WeightFloodPort(clock, 3000)
    modes: list[str] = []
    service = GatewayService(gateway, port, clock, sync=False, on_tick=lambda out: modes.append(out.mode.label))
    summary = service.run(max_ticks=20)
    assert summary["ticks"] == 20 and summary["missed_deadlines"] == 0 and summary["internal_errors"] == 0
    assert set(modes) == {"charge_sustaining"}  # the vehicle inputs are untouched
    shed = summary["shed"]
    assert shed["older"] == 20 * (3000 - gateway.config.keep_frames_per_id)  # the newest 8 of the id kept
    wear, zone = gateway.strategy.weights()
    assert 0.0 <= wear <= 1000.0 and 0.0 <= zone <= 100.0


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.binary(min_size=0, max_size=9), st.booleans()), min_size=1, max_size=40))
def test_arbitrary_weight_payloads_never_raise_and_only_accepted_frames_act(payloads: list[tuple[bytes, bool]]) -> None:
    c, pub = core()
    accepted: tuple[float, float] | None = None
    accepted_k = 0
    for k, (data, tick) in enumerate(payloads):
        inputs(c, k)
        decoded = CODEC.decode(WEIGHT_ID, data)
        verdict = c.on_frame(k * TICK_NS, RxFrame(WEIGHT_ID, data))
        if verdict is not None and verdict.accepted:
            accepted, accepted_k = (decoded.fields["wear_weight_kg_per_pct"], decoded.fields["zone_weight"]), k
        if tick:
            c.tick(k * TICK_NS)
            fresh = accepted is not None and (k - accepted_k) * TICK_NS <= 3_000 * MS
            assert c.strategy.weights() == (accepted if fresh else (0.0, 0.0))
    for wear, zone, _ in weights_of(pub):
        assert 0.0 <= wear <= 1000.0 and 0.0 <= zone <= 100.0


def _rig_map(tmp_path: Path, weight_id: int, rename: str = "") -> Path:
    """The genset example's map with our DBC copied, its EMS_WeightCmd moved to ``weight_id``
    (and renamed to ``rename``: then the rig's DBC has no weight command of its own)."""
    examples = DEFAULT_DBC_PATH.parent / "examples"
    ours = DEFAULT_DBC_PATH.read_text().replace("BO_ 320 ", f"BO_ {weight_id} ").replace("SG_ 320 ", f"SG_ {weight_id} ")
    (tmp_path / "ours.dbc").write_text(ours.replace("EMS_WeightCmd", rename) if rename else ours)
    text = (examples / "genset_apu.busmap.toml").read_text()
    text = text.replace('dbc = ["genset_apu.dbc", "../lotus_414e.dbc"]',
                        f'dbc = ["{examples / "genset_apu.dbc"}", "{tmp_path / "ours.dbc"}"]')
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def test_a_rig_dbc_may_carry_the_weight_command_at_its_own_id(tmp_path: Path) -> None:
    codec = load_codec(bus_map=read_bus_map(_rig_map(tmp_path, 0x3F0)))
    assert codec.frame_key(WEIGHT_MESSAGE) == (0x3F0, False) and WEIGHT_MESSAGE in codec.monitored
    c = GatewayCore(codec, make_ems_config(), PLANT)
    c.on_frame(0, RxFrame(0x3F0, codec.encode(WEIGHT_MESSAGE, ZONE3, 0)))
    c.tick(0)
    assert c.strategy.weights() == (0.0, 3.0)


def test_a_weight_command_id_taken_by_a_rig_message_is_one_line(tmp_path: Path) -> None:
    # a rig DBC without EMS_WeightCmd: ours at 0x140 is bound, and a rig message sits there
    with pytest.raises(BusMapError, match="message RIG_Other: id 0x140 is also the weight command EMS_WeightCmd's: "
                       "define EMS_WeightCmd in the rig's DBC at a free id"):
        load_codec(bus_map=read_bus_map(_rig_map(tmp_path, 0x140, rename="RIG_Other")))
    with pytest.raises(DbcError, match="id 0x3a0 is also GEN_Status's"):  # two DBCs of one bus
        load_codec(bus_map=read_bus_map(_rig_map(tmp_path, 0x3A0)))
