"""Telemetry registry, codec, settings and publishers (in memory; zenoh on loopback only)."""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from net_support import free_port, wait_for

from runtime.telemetry import codec, registry
from runtime.telemetry.liveliness import parse_alive_key, query_status, watch_alive
from runtime.telemetry.publisher import (
    ListPublisher,
    NullPublisher,
    Publisher,
    QueuedPublisher,
    ZenohPublisher,
    snapshot,
)
from runtime.telemetry.settings import (
    DEFAULT_CONNECT,
    DEFAULT_LISTEN,
    TelemetryConfigError,
    ZenohSettings,
    add_zenoh_arguments,
    get_value,
    settings_from_args,
    zenoh_config,
)

# -- registry ---------------------------------------------------------------------------------

def test_registry_keys_and_paths():
    assert registry.key_for("rig1", "gateway/ems") == "hil/rig1/gateway/ems"
    assert registry.liveliness_key("rig1", "gateway") == "hil/rig1/alive/gateway"
    assert registry.status_key("rig1", "emulator") == "hil/rig1/emulator/status"
    assert registry.split_key("hil/rig1/gateway/ems") == ("rig1", "gateway/ems")
    assert registry.split_key("other/rig1/x") is None
    assert registry.split_key("hil/rig1") is None
    for bad in ("", "a/b", "r*", "r ig"):
        with pytest.raises(ValueError, match="rig name"):
            registry.key_for(bad, "gateway/ems")


def test_registry_every_timeseries_path_is_unique_and_units_are_in_names():
    seen: dict[str, str] = {}
    for stream in registry.STREAMS.values():
        if stream.kind != "timeseries":
            continue
        for f in stream.fields:
            assert f.entity_path not in seen, (f.entity_path, seen.get(f.entity_path))
            seen[f.entity_path] = f"{stream.name}.{f.name}"
            assert f.entity_path.endswith("/" + f.name)
        for d in stream.derived:
            assert d.entity_path not in seen
            seen[d.entity_path] = d.name
    ems = registry.STREAMS["gateway/ems"]
    assert ems.rate_hz == 10.0
    assert ems.field("trial_cost_kg_s").length == 21  # windows 0..20 s
    assert ems.field("p_dem_w").entity_path == "/gateway/power/p_dem_w"
    assert registry.fallback_entity_path("gateway/ems", "new_x") == "/gateway/other/new_x"
    assert registry.fallback_entity_path("lab/thing", "y") == "/other/lab/thing/y"


# -- codec ------------------------------------------------------------------------------------

def test_codec_round_trip_is_exact_including_non_finite_and_numpy():
    record = {"sim_time_s": 0.1 + 0.2, "t_ns": 1_700_000_000_123_456_789, "step": 3,
              "x": -1e-300, "cost": [math.inf, 1 / 3, -math.inf], "mode": "CS",
              "arr": np.array([0.5, 2.0]), "n": np.int64(7), "f": np.float64(1e-17)}
    back = codec.decode(codec.encode(record))
    assert back["sim_time_s"] == 0.1 + 0.2
    assert back["t_ns"] == 1_700_000_000_123_456_789
    assert back["cost"] == [math.inf, 1 / 3, -math.inf]
    assert back["arr"] == [0.5, 2.0] and back["n"] == 7 and back["f"] == 1e-17
    assert math.isnan(codec.decode(codec.encode({"v": math.nan}))["v"])
    with pytest.raises(ValueError):
        codec.decode(b"[1, 2]")
    with pytest.raises(TypeError):
        codec.encode({"bad": object()})


# -- in-memory publishers ----------------------------------------------------------------------

def test_list_publisher_keeps_a_snapshot_the_caller_can_mutate():
    pub = ListPublisher()
    assert isinstance(pub, Publisher)
    powers = [1.0, 2.0]
    buf = np.array([3.0, 4.0])
    record = {"p_dem_w": 5.0, "trial_power_w": powers, "trial_cost_kg_s": buf}
    pub.publish("gateway/ems", record)
    powers[0] = 99.0
    buf[0] = 99.0
    record["p_dem_w"] = -1.0
    assert pub.by_stream("gateway/ems") == [{"p_dem_w": 5.0, "trial_power_w": [1.0, 2.0],
                                             "trial_cost_kg_s": [3.0, 4.0]}]
    assert pub.stats["published"] == 1 and pub.stats["dropped"] == 0
    pub.close()
    assert pub.stats["state"] == "closed"


def test_null_publisher_counts():
    pub = NullPublisher()
    for _ in range(5):
        pub.publish("gateway/ems", {"x": 1.0})
    assert pub.stats == {"published": 5, "dropped": 0, "errors": 0, "state": "null"}


def test_snapshot_copies_lists_and_tuples():
    inner = [1.0]
    snap = snapshot({"a": inner, "b": (1, 2), "c": "s"})
    inner.append(2.0)
    assert snap == {"a": [1.0], "b": [1, 2], "c": "s"}


class _GatedPublisher(QueuedPublisher):
    """A sink that blocks until released: stands for a stuck network."""

    def __init__(self, queue_size: int, fail_open: bool = False) -> None:
        self.gate = threading.Event()
        self.sent: list[tuple[str, dict]] = []
        self.fail_open = fail_open
        super().__init__(queue_size=queue_size, retry_s=3600.0)

    def _open(self) -> None:
        if self.fail_open:
            raise OSError("no network")

    def _send(self, stream: str, payload: bytes) -> None:
        self.gate.wait()
        self.sent.append((stream, codec.decode(payload)))


def test_queued_publisher_never_blocks_and_counts_drops_when_the_sink_is_stuck():
    pub = _GatedPublisher(queue_size=8)
    for i in range(100):
        pub.publish("gateway/ems", {"step": i})  # returns although nothing gets sent
    stats = pub.stats
    assert stats["published"] == 0
    assert stats["dropped"] >= 100 - 8 - 1  # at most one record in the worker's hands
    assert stats["dropped"] + stats["queued"] == 100
    pub.gate.set()
    assert pub.flush(5.0)
    stats = pub.stats
    assert stats["published"] + stats["dropped"] == 100 and stats["errors"] == 0
    assert [r["step"] for _, r in pub.sent] == sorted(r["step"] for _, r in pub.sent)
    pub.close()
    assert pub.stats["state"] == "closed"
    pub.publish("gateway/ems", {"step": 1})  # after close: counted, not raised
    assert pub.stats["dropped"] == stats["dropped"] + 1


class _SlowPublisher(QueuedPublisher):
    """A sink that takes 20 ms a record: a slow or congested peer."""

    def __init__(self) -> None:
        self.sent = 0
        self.released = False
        super().__init__(queue_size=1000, retry_s=3600.0)

    def _send(self, stream: str, payload: bytes) -> None:
        time.sleep(0.02)
        self.sent += 1

    def _shutdown(self) -> None:
        self.released = True


def test_close_past_its_timeout_drops_the_rest_and_still_releases_the_session():
    """200 records take >= 4 s to send; close(0.1 s) must not leave the worker (and its zenoh
    session) running into interpreter exit, where it aborted the gateway after its summary."""
    pub = _SlowPublisher()
    for i in range(200):
        pub.publish("gateway/ems", {"step": i})
    pub.close(timeout_s=0.1, release_s=60.0)
    stats = pub.stats
    assert pub.released and stats["state"] == "closed"
    assert stats["published"] == pub.sent < 200
    assert stats["published"] + stats["dropped"] == 200 and stats["queued"] == 0


def test_queued_publisher_down_drops_and_counts_without_raising():
    pub = _GatedPublisher(queue_size=8, fail_open=True)
    pub.gate.set()
    for i in range(20):
        pub.publish("gateway/ems", {"step": i})
    assert pub.flush(5.0)
    assert pub.stats["state"] == "down" and "no network" in pub.stats["last_error"]
    assert pub.stats["published"] == 0 and pub.stats["dropped"] == 20
    pub.close()


def test_encoding_errors_are_counted_not_raised():
    pub = _GatedPublisher(queue_size=8)
    pub.gate.set()
    pub.publish("gateway/ems", {"bad": object()})
    pub.publish("gateway/ems", {"good": 1.0})
    assert pub.flush(5.0)
    assert pub.stats["errors"] == 1 and pub.stats["published"] == 1
    pub.close()


def test_zenoh_absent_never_raises(monkeypatch):
    monkeypatch.setitem(sys.modules, "zenoh", None)  # "import zenoh" now raises ImportError
    pub = ZenohPublisher("rig1", ZenohSettings.loopback(), retry_s=3600.0)
    pub.publish("gateway/ems", {"step": 1})
    assert pub.flush(5.0)
    assert pub.stats["state"] == "down" and "zenoh unavailable" in pub.stats["last_error"]
    assert pub.stats["dropped"] == 1
    pub.close()


# -- settings ---------------------------------------------------------------------------------

def test_zenoh_defaults_are_peer_loopback_without_multicast():
    config = zenoh_config(ZenohSettings(), environ={})
    assert get_value(config, "mode") == "peer"
    assert get_value(config, "scouting/multicast/enabled") is False
    assert get_value(config, "listen/endpoints") == list(DEFAULT_LISTEN)
    assert get_value(config, "connect/endpoints") == list(DEFAULT_CONNECT)
    assert all("127.0.0.1" in e for e in DEFAULT_LISTEN + DEFAULT_CONNECT)


def test_zenoh_precedence_cli_over_file_over_env_over_defaults(tmp_path):
    env_file = tmp_path / "env.json5"
    env_file.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1111"] } }')
    cli_file = tmp_path / "cli.json5"
    cli_file.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:2222"] },'
                        ' scouting: { multicast: { enabled: true } } }')
    env = {"ZENOH_CONFIG": str(env_file)}
    from_env = zenoh_config(ZenohSettings(), environ=env)
    assert get_value(from_env, "mode") == "client"
    assert get_value(from_env, "connect/endpoints") == ["tcp/127.0.0.1:1111"]
    from_cli_file = zenoh_config(ZenohSettings(config_file=str(cli_file)), environ=env)
    assert get_value(from_cli_file, "connect/endpoints") == ["tcp/127.0.0.1:2222"]
    assert get_value(from_cli_file, "mode") == "peer"  # the file leaves it: default
    assert get_value(from_cli_file, "listen/endpoints") == list(DEFAULT_LISTEN)
    assert get_value(from_cli_file, "scouting/multicast/enabled") is False  # policy wins
    cli = ZenohSettings(config_file=str(cli_file), connect=("tcp/127.0.0.1:3333",),
                        listen=("tcp/127.0.0.1:4444",), mode="client")
    config = zenoh_config(cli, environ=env)
    assert get_value(config, "connect/endpoints") == ["tcp/127.0.0.1:3333"]
    assert get_value(config, "listen/endpoints") == ["tcp/127.0.0.1:4444"]
    assert get_value(config, "mode") == "client"


def test_router_mode_does_not_dial_itself():
    config = zenoh_config(ZenohSettings(mode="router", listen=("tcp/127.0.0.1:7447",)), environ={})
    assert get_value(config, "connect/endpoints") == []


@pytest.mark.parametrize("settings, match", [
    (ZenohSettings(config_file="/nonexistent/z.json5"), "/nonexistent/z.json5: no such file"),
    (ZenohSettings(connect=("127.0.0.1:7447",)), "--connect: endpoint '127.0.0.1:7447'"),
    (ZenohSettings(listen=("bogus/x",)), "--listen: endpoint 'bogus/x'"),
    (ZenohSettings(mode="satellite"), "--zenoh-mode 'satellite'"),
])
def test_bad_zenoh_settings_fail_at_start_naming_the_value(settings, match):
    with pytest.raises(TelemetryConfigError, match=match):
        zenoh_config(settings, environ={})


def test_bad_zenoh_file_names_the_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(TelemetryConfigError, match="bad.json5"):
        zenoh_config(ZenohSettings(config_file=str(bad)), environ={})
    with pytest.raises(TelemetryConfigError, match="bad.json5"):
        ZenohPublisher("rig1", ZenohSettings(config_file=str(bad)))


def test_cli_arguments_map_to_settings():
    import argparse

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(["--zenoh-config", "z.json5", "--connect", "tcp/10.0.0.1:7447",
                              "--connect", "tcp/10.0.0.2:7447", "--listen", "tcp/127.0.0.1:0",
                              "--zenoh-mode", "client"])
    assert settings_from_args(args) == ZenohSettings(
        config_file="z.json5", connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"),
        listen=("tcp/127.0.0.1:0",), mode="client")


# -- zenoh on loopback --------------------------------------------------------------------------

def test_publish_with_nobody_listening_never_blocks():
    dead = free_port()  # nothing listens there
    pub = ZenohPublisher("rig1", ZenohSettings.loopback(connect_ports=[dead]))
    for i in range(300):
        pub.publish("gateway/ems", {"step": i, "p_dem_w": float(i)})
    assert pub.flush(10.0)
    assert pub.stats["state"] == "up"
    assert pub.stats["published"] == 300 and pub.stats["errors"] == 0
    pub.close()


def test_status_queryable_and_liveliness_loss():
    import zenoh

    port = free_port()
    observer = zenoh.open(zenoh_config(ZenohSettings.loopback(listen_port=port), environ={}))
    changes: list[tuple[str, str, bool]] = []
    watcher = watch_alive(observer, lambda r, p, a: changes.append((r, p, a)), rig="rig7")
    pub = ZenohPublisher("rig7", ZenohSettings.loopback(connect_ports=[port]), process="gateway",
                         status=lambda: {"mode": "CD", "config": {"ems": {"dt_s": 0.1}}})
    try:
        assert wait_for(lambda: ("rig7", "gateway", True) in changes)
        pub.publish("gateway/ems", {"step": 1})
        assert pub.flush(5.0)
        replies = query_status("rig7", "gateway", session=observer, timeout_s=5.0)
        assert len(replies) == 1
        reply = replies[0]
        assert reply["rig"] == "rig7" and reply["process"] == "gateway" and reply["mode"] == "CD"
        assert reply["config"] == {"ems": {"dt_s": 0.1}}
        assert reply["stats"]["published"] == 1
        assert reply["zenoh"]["scouting/multicast/enabled"] is False
    finally:
        pub.close()
    assert wait_for(lambda: ("rig7", "gateway", False) in changes)
    watcher.undeclare()
    observer.close()
    assert parse_alive_key("hil/rig7/alive/gateway") == ("rig7", "gateway")
    assert parse_alive_key("hil/rig7/gateway/ems") is None


def test_slow_subscriber_does_not_slow_the_caller():
    import zenoh

    port = free_port()
    sub_session = zenoh.open(zenoh_config(ZenohSettings.loopback(listen_port=port), environ={}))
    release = threading.Event()
    received: list[int] = []

    def stuck(sample) -> None:  # a recorder that stopped reading
        received.append(1)
        release.wait(30)

    subscriber = sub_session.declare_subscriber("hil/slow/**", stuck)
    pub = ZenohPublisher("slow", ZenohSettings.loopback(connect_ports=[port]), queue_size=64)
    try:
        assert wait_for(lambda: pub.stats["state"] == "up")
        payload = {"trial_power_w": [float(w) for w in range(21)], "p_dem_w": 1.0}
        n = 3000
        for i in range(n):
            pub.publish("gateway/ems", {**payload, "step": i})
        # the caller got through all of it while the subscriber held at most its first sample
        assert len(received) <= 1
        assert pub.flush(30.0)
        stats = pub.stats
        assert stats["published"] + stats["dropped"] + stats["errors"] == n
        assert stats["errors"] == 0
    finally:
        release.set()
        pub.close()
        subscriber.undeclare()
        sub_session.close()
    assert len(received) <= n



# -- the documentation ------------------------------------------------------------------------------

DOC = Path(__file__).resolve().parents[1] / "docs" / "TELEMETRY.md"


def test_docs_name_every_stream_and_field():
    text = DOC.read_text()
    for stream in registry.STREAMS.values():
        assert f"`hil/<rig>/{stream.name}`" in text, stream.name
        for f in stream.fields:
            assert f"`{f.name}`" in text, f"{stream.name}.{f.name}"
        for d in stream.derived:
            assert d.entity_path in text, d.entity_path


def test_docs_access_control_example_is_valid_zenoh_config():
    import zenoh

    text = DOC.read_text()
    block = text.split("```json5\n", 1)[1].split("```", 1)[0]
    config = zenoh.Config.from_json5(block)
    assert get_value(config, "access_control/enabled") is True
    assert get_value(config, "scouting/multicast/enabled") is False
