"""The rig's zenoh weight commands: every sample checked (runtime/telemetry/commands.py), and
a separate-process run: ``hil gateway`` takes ``hil weights`` and drops poisoned samples.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import uuid
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from net_support import free_port, wait_for

from gateway.app.demo import unique_channel
from gateway.app.gateway_cli import weight_inbox
from runtime.telemetry.commands import MAX_COMMAND_BYTES, REASONS, command_key, parse_command

ROOT = Path(__file__).resolve().parents[1]
LIMITS = weight_inbox().limits


@pytest.mark.parametrize(("payload", "reason"), [
    (b"x" * (MAX_COMMAND_BYTES + 1), "too_large"),
    (b"{", "not_json"),
    (b"\xff\xfe", "not_json"),
    # the size limit bounds the depth (<= 256 in 512 bytes), far inside json's recursion limit
    (b"[" * 256 + b"]" * 256, "not_object"),
    (b"[" * 100_000, "too_large"),
    (b"[1, 2]", "not_object"),
    (b'"zone_weight"', "not_object"),
    (b"{}", "bad_field"),
    (b'{"zone": 1}', "bad_field"),
    (b'{"zone_weight": 1, "mode": "x"}', "bad_field"),
    (b'{"zone_weight": NaN}', "not_number"),
    (b'{"zone_weight": Infinity}', "not_number"),
    (b'{"zone_weight": true}', "not_number"),
    (b'{"zone_weight": null}', "not_number"),
    (b'{"zone_weight": "3"}', "not_number"),
    (b'{"zone_weight": 100.001}', "out_of_range"),
    (b'{"wear_weight_kg_per_pct": -0.5}', "out_of_range"),
    (b'{"wear_weight_kg_per_pct": 1' + b"0" * 300 + b"}", "out_of_range"),  # a 301-digit int
])
def test_a_bad_sample_is_rejected_with_its_reason(payload: bytes, reason: str) -> None:
    inbox = weight_inbox()
    assert inbox.offer(payload) == reason
    command, rejects = inbox.take()
    assert command is None and sum(rejects.values()) >= 1


def test_good_samples_merge_until_taken() -> None:
    inbox = weight_inbox()
    assert inbox.offer(b'{"zone_weight": 3}') is None
    assert inbox.offer(json.dumps({"wear_weight_kg_per_pct": 12.5}).encode()) is None
    assert inbox.take() == ({"zone_weight": 3.0, "wear_weight_kg_per_pct": 12.5}, {})
    assert inbox.take() == (None, {})
    assert inbox.counts() == {"accepted": 2, "rejected": {}}
    assert command_key("rig-a") == "hil/rig-a/cmd/ems_weights"


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.one_of(st.binary(max_size=600),
                 st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
                              lambda kids: st.lists(kids, max_size=3)
                              | st.dictionaries(st.sampled_from(["zone_weight", "wear_weight_kg_per_pct", "x"]),
                                                kids, max_size=3),
                              max_leaves=8).map(lambda obj: json.dumps(obj).encode())))
def test_any_payload_is_taken_within_range_or_rejected_never_raises(payload: bytes) -> None:
    inbox = weight_inbox()
    reason = inbox.offer(payload)
    command, _ = inbox.take()
    if reason is None:
        assert command is not None and command == parse_command(payload, LIMITS)
        for key, value in command.items():
            assert LIMITS[key][0] <= value <= LIMITS[key][1]
    else:
        assert reason in REASONS and reason != "internal" and command is None


def _status(rig: str, endpoint: str) -> dict[str, Any]:
    from runtime.telemetry.liveliness import query_status
    from runtime.telemetry.settings import ZenohSettings

    for reply in query_status(rig, "gateway", ZenohSettings(connect=(endpoint,), listen=("tcp/127.0.0.1:0",)),
                              timeout_s=1.0):
        if "error" not in reply:
            return reply
    return {}


def test_hil_weights_reaches_a_gateway_process_and_poisoned_samples_are_dropped(tmp_path: Path) -> None:
    """Two processes on loopback zenoh (multicast off): ``hil gateway`` (real time, virtual bus,
    no inputs) and ``hil weights``; then this process puts poisoned samples on the key.
    Real time, so only what load cannot break is asserted; every wait is bounded."""
    import zenoh

    from runtime.telemetry.settings import ZenohSettings, open_session, zenoh_config

    rig = f"wtest-{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    gateway = subprocess.Popen(
        [sys.executable, "-m", "gateway.app.cli", "gateway", "--interface", "virtual", "--channel",
         unique_channel(), "--rig", rig, "--listen", endpoint],
        cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    watchdog = threading.Timer(120.0, gateway.kill)  # a hung child must not hang the suite
    watchdog.start()
    try:
        assert gateway.stderr is not None
        for line in gateway.stderr:
            if "gateway running" in line:
                break
        sent = subprocess.run(
            [sys.executable, "-m", "gateway.app.cli", "weights", "--rig", rig, "--connect", endpoint,
             "--listen", "tcp/127.0.0.1:0", "--zone", "3", "--timeout-s", "30"],
            cwd=ROOT, capture_output=True, text=True, env=env, timeout=90)
        assert sent.returncode == 0, sent.stderr
        assert f"gateway of rig {rig} took" in sent.stdout
        assert wait_for(lambda: _status(rig, endpoint).get("counts", {}).get("weights", {}).get("source") == "zenoh",
                        30.0)
        weights = _status(rig, endpoint)["counts"]["weights"]
        assert (weights["wear_weight_kg_per_pct"], weights["zone_weight"]) == (0.0, 3.0)

        poison = [b"{", b'{"zone_weight": NaN}', b"x" * 4096, b'{"zone_weight": 500}', b"[1]", b'{"foo": 1}',
                  b"[" * 100_000]
        config = zenoh_config(ZenohSettings(connect=(endpoint,), listen=("tcp/127.0.0.1:0",)), rig=rig)
        session = open_session(config)
        try:
            publisher = session.declare_publisher(command_key(rig))
            # the gateway's subscriber is known here: a put now reaches it (else zenoh drops it)
            assert wait_for(lambda: getattr(publisher.matching_status, "matching", False), 30.0)  # stub says bool
            for payload in poison:
                publisher.put(zenoh.ZBytes(payload))
            assert wait_for(lambda: sum(_status(rig, endpoint).get("rig_commands", {}).get("rejected", {})
                                        .values()) == len(poison), 30.0)
        finally:
            session.close()
        status = _status(rig, endpoint)
        assert status["rig_commands"]["rejected"] == {"not_json": 1, "not_number": 1, "too_large": 2,
                                                      "out_of_range": 1, "not_object": 1, "bad_field": 1}
        assert (status["counts"]["weights"]["zone_weight"], status["counts"]["weights"]["source"]) == (3.0, "zenoh")
        ticks = status["service"]["ticks"]  # two more ticks: the loop took the rejects and reported them
        assert wait_for(lambda: _status(rig, endpoint).get("service", {}).get("ticks", 0) >= ticks + 2, 30.0)
        gateway.send_signal(signal.SIGTERM)
        out, err = gateway.communicate(timeout=60)
    finally:
        watchdog.cancel()
        watchdog.join()
        if gateway.poll() is None:
            gateway.kill()
            gateway.wait()
    assert gateway.returncode == 0, err
    assert "weights now wear 0 kg/%, zone 3 (from zenoh)" in err
    assert "zenoh cmd/ems_weights not_json" in err  # the rate-limited report of the poison


class _Sample:
    def __init__(self, data: bytes, size: int | None = None) -> None:
        self.data, self.size = data, len(data) if size is None else size

    def __len__(self) -> int:
        return self.size

    def to_bytes(self) -> bytes:
        if self.size > MAX_COMMAND_BYTES:
            raise AssertionError("a huge sample must not be copied")
        return self.data


def test_take_drains_at_most_a_ring_of_samples_and_never_copies_a_huge_one() -> None:
    from runtime.telemetry.commands import RING_SAMPLES

    queue = [_Sample(b'{"zone_weight": 1}'), _Sample(b"", size=50_000_000), _Sample(b'{"zone_weight": 2}')]
    queue += [_Sample(b"{") for _ in range(RING_SAMPLES)]
    inbox = weight_inbox()
    inbox.attach(lambda: queue.pop(0) if queue else None)
    command, rejects = inbox.take()
    assert command == {"zone_weight": 2.0}
    assert rejects == {"too_large": 1, "not_json": RING_SAMPLES - 3}
    assert inbox.take() == (None, {"not_json": 3})  # the rest at the next tick

    def broken() -> None:
        raise RuntimeError("subscriber undeclared")

    inbox.attach(broken)
    assert inbox.take() == (None, {"internal": 1})
    inbox.attach(None)
    assert inbox.take() == (None, {})


def test_hil_weights_without_rig_uses_the_gateways_default_rig(monkeypatch, capsys) -> None:
    """No --rig: the same default as hil gateway ($HIL_RIG), named in the one-line error."""
    from gateway.app.cli import main

    rig = f"wt-{uuid.uuid4().hex[:8]}"
    monkeypatch.setenv("HIL_RIG", rig)
    code = main(["weights", "--zone", "1", "--timeout-s", "0.3", "--listen", f"tcp/127.0.0.1:{free_port()}"])
    err = capsys.readouterr().err
    assert code == 2 and f"rig '{rig}'" in err and "nothing sent" in err
