"""Section 6 weights changed during a journey, on the bus: gateway and emulator in lock-step
on a uniquely named python-can virtual channel, a third node (the VCU, or a rig tool in its
place) sending ``EMS_WeightCmd`` mid-run.

Lock-step makes it deterministic: the tool sends from the emulator's ``on_step(k)`` hook,
i.e. after the gateway answered step k and before ``SIM_Step(k+1)``, so the gateway judges
the frame at tick k+1 and the EMS uses the new weights from that tick on. Without the frame
(and with every bad variant) the run is bit for bit the reference run.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hil_support import CODEC

from dbc.frames import OutFrame
from dbc.messages import DEMAND_MESSAGE, WEIGHT_MESSAGE
from gateway.app.demo import run_bus_lockstep, unique_channel
from gateway.app.lockstep import RunSpec
from runtime.bus import BusPort, BusSettings, read_log
from runtime.clock import SimClock
from runtime.telemetry.publisher import ListPublisher

N_STEPS = 1000  # 100 s of NEDC from 40 % SoC: charge sustaining from the first tick, APU on from tick 601
FIRST_STEP = 650  # the tool's first frame goes out after step 650: the gateway uses it at tick 651
SPEC = RunSpec(soc_start_frac=0.40, strategy="adaptive")
ZONE = {"wear_weight_kg_per_pct": 0.0, "zone_weight": 3.0}
CONFIGURED = {"wear_weight_kg_per_pct": 0.0, "zone_weight": 0.0}

Frames = Callable[[int], list[bytes]]  # the n-th send (from 0) -> payloads to send then


def weight_payload(fields: dict[str, float], counter: int, *, raw: bool = False, crc: int | None = None) -> bytes:
    """``raw``/``crc``: fault injection, values not clamped into range / a forced CRC byte."""
    if raw or crc is not None:
        return CODEC.encode_raw(WEIGHT_MESSAGE, fields, counter, crc=crc)
    return CODEC.encode(WEIGHT_MESSAGE, fields, counter)


def run(frames: Frames | None, tmp_path, name: str) -> tuple[np.ndarray, list[dict], dict]:  # type: ignore[no-untyped-def]
    """One lock-step run; ``frames(n)``: what the tool sends at its n-th send, one send per
    DBC cycle (10 steps) from FIRST_STEP on. Returns the demand of every EMS_ApuDemand frame
    the gateway sent (CAN log, W), its gateway/ems records and its counts."""
    channel = unique_channel("weights")
    log = tmp_path / f"{name}.log"
    publisher = ListPublisher()
    tool = BusPort(BusSettings("virtual", channel), SimClock(), receive_ids=[(0x7FF, False)],
                   send_ids=[CODEC.frame_key(WEIGHT_MESSAGE)], name="tool")
    period_steps = CODEC.period_ms[WEIGHT_MESSAGE] // CODEC.period_ms[DEMAND_MESSAGE]

    def on_step(step: int, _frames: list[OutFrame]) -> None:
        if frames is None or step < FIRST_STEP or (step - FIRST_STEP) % period_steps:
            return
        for data in frames((step - FIRST_STEP) // period_steps):
            assert tool.send(OutFrame(CODEC.frame_ids[WEIGHT_MESSAGE], data))

    with tool:
        result = run_bus_lockstep(SPEC, N_STEPS, channel=channel, log_path=log, gateway_publisher=publisher,
                                  sync_timeout_s=10.0, on_step=on_step)
    assert result.emulator["sync_timeouts"] == 0 and result.gateway["internal_errors"] == 0
    demand_id = CODEC.frame_ids[DEMAND_MESSAGE]
    demands = [CODEC.decode(f.arbitration_id, f.data) for f in read_log(log)
               if f.arbitration_id == demand_id and not f.is_error_frame]
    assert all(d.ok for d in demands)
    demand_w = np.array([d.fields["apu_power_demand_w"] for d in demands[:N_STEPS]])  # the final safe frame after
    assert len(demand_w) == N_STEPS
    return demand_w, publisher.by_stream("gateway/ems"), result.gateway_core.counts()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[np.ndarray, list[dict], dict]:  # type: ignore[no-untyped-def]
    return run(None, tmp_path_factory.mktemp("reference"), "reference")


def test_a_zone_weight_frame_mid_run_lowers_the_apu_demand_from_its_tick_on(reference, tmp_path) -> None:  # type: ignore[no-untyped-def]
    base_w, base_records, _ = reference
    demand_w, records, counts = run(lambda n: [weight_payload(ZONE, n % 16)], tmp_path, "zone")
    first = FIRST_STEP + 1
    # up to the tick before the frame: the very same run
    assert np.array_equal(demand_w[:first], base_w[:first])
    # from its tick on the EMS prices fuel at (1 + 3) times its mass: it runs the APU less
    assert demand_w[first] != base_w[first]
    assert demand_w[first:].mean() < 0.9 * base_w[first:].mean()
    assert demand_w.max() <= 35_000.0
    # the recording shows when the weights changed, and where they came from
    assert [r["zone_weight"] for r in records[first - 1:first + 1]] == [0.0, 3.0]
    assert [r["weights_source"] for r in records[first - 1:first + 1]] == ["config", "bus"]
    assert all(r["zone_weight"] == 0.0 for r in base_records)
    w = counts["weights"]
    assert w["source"] == "bus" and w["zone_weight"] == 3.0 and w["changes"] == 1
    assert w["bus_accepted"] == len(range(FIRST_STEP, N_STEPS, 10)) and w["bus_rejected"] == 0


def _forged_after_genuine(kind: str) -> Frames:
    """A genuine sender repeats the configured weights; a forger adds zone-3 frames whose
    counter is a replay of the genuine one (``repeat``) or far ahead of it (``jump``)."""
    def frames(n: int) -> list[bytes]:
        genuine = weight_payload(CONFIGURED, n % 16)
        forged = weight_payload(ZONE, n % 16 if kind == "repeat" else (n + 8) % 16)
        return [genuine, forged]
    return frames


BAD: dict[str, tuple[Frames, str]] = {
    "bad_crc": (lambda n: [weight_payload(ZONE, n % 16, crc=(0x5A + n) & 0xFF)], "bad_crc"),
    "out_of_range_zone": (lambda n: [weight_payload({**ZONE, "zone_weight": 150.0}, n % 16, raw=True)], "out_of_range"),
    "out_of_range_wear": (lambda n: [weight_payload({**ZONE, "wear_weight_kg_per_pct": 1200.0}, n % 16, raw=True)],
                          "out_of_range"),
    "garbage_crc_valid": (lambda n: [weight_payload({"wear_weight_kg_per_pct": 1310.7, "zone_weight": 655.35},
                                                    n % 16, raw=True)], "out_of_range"),  # raw 0xFFFF, 0xFFFF
    "short_frame": (lambda n: [weight_payload(ZONE, n % 16)[:7]], "bad_length"),
    "counter_repeat": (_forged_after_genuine("repeat"), "counter_repeat"),
    "counter_jump": (_forged_after_genuine("jump"), "counter_jump"),
}


@pytest.mark.parametrize("variant", sorted(BAD))
def test_a_bad_weight_command_changes_nothing(reference, tmp_path, variant: str) -> None:  # type: ignore[no-untyped-def]
    base_w, _, _ = reference
    frames, reason = BAD[variant]
    demand_w, records, counts = run(frames, tmp_path, variant)
    assert np.array_equal(demand_w, base_w)
    assert all(r["zone_weight"] == 0.0 and r["wear_weight_kg_per_pct"] == 0.0 for r in records)
    assert counts["weights"]["zone_weight"] == 0.0 and counts["weights"]["changes"] == 0
    assert counts["rejected_by_reason"].get(reason, 0) >= 10, counts["rejected_by_reason"]
    assert counts["weights"]["bus_rejected"] >= 10
