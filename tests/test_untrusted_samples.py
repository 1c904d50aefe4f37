"""Untrusted zenoh samples (issue 13.2): any local peer can publish anything on hil/**.

The recorder's handler checks each sample (runtime/telemetry/validate.py), counts rejects
by reason and keeps recording; nothing a peer sends can make it raise or stop.
"""

from __future__ import annotations

import json
import math
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from net_support import free_port, wait_for
from test_recorder import ems_record, rrd_verify

from dashboards import readback
from dashboards.recorder import Recorder
from runtime.telemetry import validate
from runtime.telemetry.publisher import ZenohPublisher
from runtime.telemetry.settings import ZenohSettings

KEY = "hil/rigP/gateway/ems"
# the three samples of issue 13.2 that each ended `hil record`
POISON = {
    "nested 200k deep": (KEY, b"[" * 200_000 + b"]" * 200_000),
    "sim_time_s = 1e300": (KEY, json.dumps({"sim_time_s": 1e300, "t_ns": 1, "step": 1}).encode()),
    "t_ns = 2**70": (KEY, json.dumps({"sim_time_s": 1.0, "t_ns": 2**70, "step": 1}).encode()),
    # and the same nesting within the size limit, so the depth check itself is hit
    "nested 100k deep": (KEY, b"[" * 100_000 + b"]" * 100_000),
}


def genuine(i: int) -> bytes:
    return json.dumps({"sim_time_s": 0.1 * i, "t_ns": 1_760_000_000_000_000_000 + i, "step": i,
                       "p_dem_w": 10.0 * i}).encode()


@pytest.mark.parametrize("key, payload, reason", [
    (*POISON["nested 200k deep"], "too_large"),
    (*POISON["nested 100k deep"], "too_deep"),
    (KEY, b"{\"a\":" * 40_000 + b"1" + b"}" * 40_000, "too_deep"),
    ("hil/rigP/gateway/config", b'{"config":' + b'{"a":' * 16 + b"1" + b"}" * 17, "too_deep"),
    (*POISON["sim_time_s = 1e300"], "bad_time"),
    (*POISON["t_ns = 2**70"], "bad_time"),
    (KEY, b'{"sim_time_s": NaN}', "bad_time"),
    (KEY, b'{"sim_time_s": Infinity}', "bad_time"),
    (KEY, b'{"sim_time_s": true}', "bad_time"),
    (KEY, b'{"t_ns": -1}', "bad_time"),
    (KEY, b'{"t_ns": 1.5}', "bad_time"),
    (KEY, b" " * (validate.MAX_PAYLOAD_BYTES + 1), "too_large"),
    (KEY, b"\xff\xfe not utf-8", "not_json"),
    (KEY, b"{", "not_json"),
    (KEY, b'{"x": ' + b"9" * 5000 + b"}", "not_json"),  # Python's int digit limit
    (KEY, b"[1, 2]", "not_object"),
    (KEY, b'"text"', "not_object"),
    (KEY, json.dumps({"x": 2**64}).encode(), "bad_field"),
    (KEY, json.dumps({"x": {"nested": 1}}).encode(), "bad_field"),
    (KEY, json.dumps({"x": [[1]]}).encode(), "bad_field"),
    (KEY, json.dumps({"x": list(range(validate.MAX_LIST_LEN + 1))}).encode(), "bad_field"),
    (KEY, json.dumps({f"f{i}": i for i in range(validate.MAX_FIELDS + 1)}).encode(), "bad_field"),
    (KEY, json.dumps({"n" * 200: 1}).encode(), "bad_field"),
    ("hil/rigP/made/up/stream", genuine(1), "unknown_stream"),
    ("elsewhere/rigP/gateway/ems", genuine(1), "bad_key"),
    ("hil/" + "r" * 65 + "/gateway/ems", genuine(1), "bad_key"),
    ("hil/rig\x00P/gateway/ems", genuine(1), "bad_key"),
])
def test_each_bad_sample_is_rejected_with_its_reason(key, payload, reason):
    with pytest.raises(validate.Rejected) as info:
        validate.check_sample(key, payload)
    assert info.value.reason == reason
    assert reason in validate.REASONS


def test_genuine_records_pass_unchanged_including_inf_costs():
    record = ems_record(7)  # every registered field; trial_cost_kg_s holds inf
    assert any(math.isinf(c) for c in record["trial_cost_kg_s"])
    payload = json.dumps(record).encode()
    rig, stream, checked = validate.check_sample(KEY, payload)
    assert (rig, stream) == ("rigP", "gateway/ems")
    assert checked == record
    config = json.dumps({"config": {"ems": {"dt_s": 0.1, "windows_s": list(range(21))}}}).encode()
    assert validate.check_sample("hil/rigP/gateway/config", config)[2]["config"]["ems"]["dt_s"] == 0.1


@pytest.fixture()
def recorder(tmp_path):
    rec = Recorder("rigP", tmp_path / "p.rrd", ZenohSettings.loopback(), compact=False, warn_interval_s=3600)
    yield rec
    rec.open_rig("rigP").close()


def test_poison_samples_are_counted_and_recording_goes_on(recorder):
    for key, payload in POISON.values():
        assert recorder.handle_sample(key, payload) is False
    assert recorder.handle_sample(KEY, genuine(0)) is True
    stats = recorder.stats
    assert dict(stats.rejected) == {"too_large": 1, "too_deep": 1, "bad_time": 2}
    assert stats.decode_errors == 4 and stats.records == 1 and stats.samples == 5


def test_rigs_beyond_the_limit_are_rejected(tmp_path):
    rec = Recorder("hil/**", tmp_path / "{rig}.rrd", ZenohSettings.loopback(), compact=False, max_rigs=2)
    try:
        assert rec.handle_sample("hil/a/gateway/ems", genuine(0))
        assert rec.handle_sample("hil/b/gateway/ems", genuine(0))
        assert not rec.handle_sample("hil/c/gateway/ems", genuine(0))
        assert dict(rec.stats.rejected) == {"too_many_rigs": 1} and rec.stats.rigs == ("a", "b")
    finally:
        for rig in ("a", "b"):
            rec.open_rig(rig).close()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=12), children, max_size=5),
    max_leaves=40,
)
keys = st.sampled_from([KEY, "hil/rigP/emulator/plant", "hil/rigP/gateway/event",
                        "hil/rigP/gateway/config", "hil/rigP/x", "hil/rigP", "hil//gateway/ems"]) | st.text(max_size=40)
field_names = st.sampled_from(["sim_time_s", "t_ns", "step", "p_dem_w", "trial_cost_kg_s", "mode",
                               "text", "level", "config", "chosen_window_s"]) | st.text(max_size=10)
records = st.dictionaries(field_names, json_values, max_size=8)


def _dump(value: object) -> bytes:
    return json.dumps(value, allow_nan=True).encode()


payloads = st.binary(max_size=300) | json_values.map(_dump) | records.map(_dump)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(samples=st.lists(st.tuples(keys, payloads), min_size=1, max_size=6), i=st.integers(0, 10_000))
def test_any_payload_never_raises_and_never_stops_the_recorder(recorder, samples, i):
    for key, payload in samples:
        before = recorder.stats
        accepted = recorder.handle_sample(key, payload)  # must not raise, whatever it is
        after = recorder.stats
        assert after.samples == before.samples + 1
        assert after.records + after.decode_errors == before.records + before.decode_errors + 1
        assert accepted == (after.records == before.records + 1)
    # and a genuine record still gets in afterwards
    records_before = recorder.stats.records
    assert recorder.handle_sample(KEY, genuine(i))
    assert recorder.stats.records == records_before + 1
    recorder.flush()  # whatever was accepted can also be written
    assert not recorder.stats.file_errors


def test_a_hostile_peer_cannot_stop_hil_record_over_zenoh(tmp_path):
    import zenoh

    port = free_port()
    out = tmp_path / "hostile.rrd"
    recorder = Recorder("rigP", out, ZenohSettings.loopback(listen_port=port), flush_interval_s=0.2)
    stop = threading.Event()
    thread = threading.Thread(target=recorder.run, args=(stop,), daemon=True)
    thread.start()
    assert recorder.ready.wait(90)
    from runtime.telemetry.settings import zenoh_config

    hostile = zenoh.open(zenoh_config(ZenohSettings.loopback(connect_ports=[port])))
    pub = ZenohPublisher("rigP", ZenohSettings.loopback(connect_ports=[port]), congestion="block")
    sent = [{"sim_time_s": 0.1 * i, "t_ns": 1_760_000_000_000_000_000 + i, "step": i, "p_dem_w": 2.5 * i}
            for i in range(300)]
    try:
        assert wait_for(lambda: "rigP/gateway" in recorder.stats.alive)

        def probe() -> bool:  # the hostile session's routes reach the recorder too
            hostile.put("hil/rigP/probe/x", b"{}")
            return recorder.stats.decode_errors > 0

        assert wait_for(probe)
        probes = recorder.stats.decode_errors
        for key, payload in POISON.values():
            hostile.put(key, payload)
        assert wait_for(lambda: recorder.stats.decode_errors >= probes + len(POISON))
        assert thread.is_alive()
        for record in sent:
            pub.publish("gateway/ems", record)
        assert pub.flush(30.0) and pub.stats["published"] == 300
        assert wait_for(lambda: recorder.stats.records == 300), recorder.stats.records
    finally:
        pub.close()
        hostile.close()
        stop.set()
        thread.join(60)
    stats = recorder.stats
    rejected = dict(stats.rejected)
    assert rejected["too_large"] == 1 and rejected["too_deep"] == 1 and rejected["bad_time"] == 2
    # probes still in flight when counted arrive later: every reject is a probe or a poison
    assert rejected["unknown_stream"] >= probes
    assert stats.decode_errors == rejected["unknown_stream"] + len(POISON)
    assert rrd_verify(out).returncode == 0
    _, steps = readback.read_scalars(out, "/gateway/status/step")
    assert list(steps) == [float(i) for i in range(300)]
    _, p_dem = readback.read_scalars(out, "/gateway/power/p_dem_w")
    assert list(p_dem) == [2.5 * i for i in range(300)]
    log = readback.read_text_log(out, "/recorder/events")
    assert any("rejected sample" in text and level == "WARN" for _, text, level in log)
