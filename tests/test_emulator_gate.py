"""The real-time emulator's start gate (``hil emulator --await-gateway-s S``): step 0 waits
until a gateway is heard (its first EMS_ApuDemand), at most S wall seconds; none by then: no
step, a clear error and exit 3. On SimClock with an in-memory port: nothing waits for real."""

from __future__ import annotations

import pytest
from hil_support import CODEC, PLANT

from dbc.frames import OutFrame, RxFrame
from gateway.app.lockstep import RunSpec, make_cores
from plant_emulator.runner import EmulatorRunner
from runtime.clock import SimClock

MS = 1_000_000
S = 1_000_000_000
IDS = CODEC.frame_ids


def demand(t_ns: int) -> RxFrame:
    data = CODEC.encode("EMS_ApuDemand", {"apu_enable": 0.0, "apu_power_demand_w": 0.0}, 0)
    return RxFrame(IDS["EMS_ApuDemand"], data, t_ns)


class GatePort:
    """Nothing arrives until ``demand_at_ns`` (SimClock); each empty ``get`` lets its timeout
    pass on the clock, as a blocking read would."""

    def __init__(self, clock: SimClock, demand_at_ns: int | None) -> None:
        self.clock = clock
        self.demand_at_ns = demand_at_ns
        self.up = True
        self.gets = 0
        self.sent: list[tuple[OutFrame, int | None]] = []

    def get(self, timeout_s: float | None) -> RxFrame | None:
        self.gets += 1
        now = self.clock.now_ns()
        wait_ns = round((timeout_s or 0.0) * 1e9)
        if self.demand_at_ns is not None and now + wait_ns >= self.demand_at_ns:
            self.clock.set_ns(max(now, self.demand_at_ns))
            self.demand_at_ns = None
            return demand(self.clock.now_ns())
        self.clock.advance_ns(wait_ns)
        return None

    def drain(self, limit: int = 4096) -> list[RxFrame]:
        return []

    def send(self, frame: OutFrame, t_ns: int | None = None) -> bool:
        self.sent.append((frame, t_ns))
        return True


def runner_for(port: GatePort, clock: SimClock, await_s: float) -> EmulatorRunner:
    _, emulator = make_cores(RunSpec(soc_start_frac=0.40), codec=CODEC, plant=PLANT)
    return EmulatorRunner(emulator, port, clock, sync=False, await_gateway_s=await_s)


def test_step_zero_waits_for_the_gateways_first_demand() -> None:
    clock = SimClock(start_ns=10 * S)
    port = GatePort(clock, demand_at_ns=40 * S)  # the gateway's process takes 30 s to start
    runner = runner_for(port, clock, await_s=120.0)
    s = runner.run(max_steps=5)
    assert not s["gateway_wait_timed_out"] and s["steps"] == 5
    first_send = min(t for _, t in port.sent if t is not None)
    assert first_send >= 40 * S  # nothing sent, no step taken, before the gateway was heard
    origin_ns = runner.core.time_base.origin_ns
    assert origin_ns is not None and origin_ns >= 40 * S  # step 0 after the gateway was heard


def test_no_gateway_within_the_wait_is_a_clear_failure_with_no_step(caplog: pytest.LogCaptureFixture) -> None:
    clock = SimClock(start_ns=10 * S)
    port = GatePort(clock, demand_at_ns=None)
    runner = runner_for(port, clock, await_s=2.0)
    s = runner.run(max_steps=5)
    assert s["gateway_wait_timed_out"] and s["steps"] == 0 and port.sent == []
    assert clock.now_ns() - 10 * S == pytest.approx(2 * S, abs=100 * MS)  # waited the 2 s, no longer
    assert any("no gateway heard within 2 s" in r.getMessage() for r in caplog.records)


def test_without_a_wait_the_emulator_starts_at_once() -> None:
    clock = SimClock(start_ns=10 * S)
    port = GatePort(clock, demand_at_ns=None)
    s = runner_for(port, clock, await_s=0.0).run(max_steps=3)
    assert s["steps"] == 3 and port.gets == 0 and not s["gateway_wait_timed_out"]


@pytest.mark.parametrize("bad", [-1.0, float("nan"), 1e9])
def test_an_out_of_range_wait_is_refused(bad: float) -> None:
    clock = SimClock()
    with pytest.raises(ValueError, match="await_gateway_s"):
        runner_for(GatePort(clock, None), clock, await_s=bad)


def test_cli_without_a_gateway_exits_3_with_one_error_line(capsys: pytest.CaptureFixture[str]) -> None:
    import uuid

    from gateway.app.cli import main

    rc = main(["emulator", "--interface", "virtual", "--channel", f"gate-{uuid.uuid4().hex[:8]}",
               "--telemetry", "off", "--await-gateway-s", "0.3", "--duration-s", "1"])
    err = capsys.readouterr().err
    assert rc == 3
    assert "error: real time: no gateway heard within --await-gateway-s 0.3 s" in err


def test_cli_refuses_a_negative_wait(capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.app.cli import main

    rc = main(["emulator", "--interface", "virtual", "--channel", "gate-bad", "--telemetry", "off",
               "--await-gateway-s", "-1"])
    assert rc == 2 and "--await-gateway-s -1" in capsys.readouterr().err
