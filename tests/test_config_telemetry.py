"""The ``[telemetry]`` and ``[recorder]`` sections of the one config system.

Same precedence as every section (gateway/app/config.py): ``--set`` and the flags that name one
setting > ``HIL_<SECTION>__<KEY>`` > ``--config FILE`` > defaults; errors name the source; no
source can switch zenoh multicast scouting on. The last test starts ``hil record`` and
``hil gateway`` as separate processes configured by files alone (about 15 s: two interpreter
start-ups and 30 real-time ticks).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from net_support import free_port

from dashboards import readback
from dashboards.record_cli import flags_only
from dashboards.recorder_settings import RecorderSettings
from gateway.app.cli import main
from gateway.app.config import from_args, layer, record_settings, resolve, telemetry_of
from gateway.app.demo import unique_channel
from gateway.app.telemetry_wiring import make_publisher
from runtime.config import ConfigError, coerce
from runtime.telemetry.publisher import NullPublisher
from runtime.telemetry.settings import (
    TelemetrySettings,
    get_value,
    resolve_file,
    rig_port,
    zenoh_config,
)

ROOT = Path(__file__).resolve().parents[1]
EP = "tcp/127.0.0.1:7447"


def settings(**kw):  # type: ignore[no-untyped-def]
    kw.setdefault("environ", {})
    return resolve(layer(**kw))


def namespace(**kw: object) -> argparse.Namespace:
    base: dict[str, object] = {"vehicle": None, "config": [], "set": [], "bus_map": None, "rig": None,
                               "telemetry": None, "zenoh_config": None, "zenoh_mode": None, "connect": [],
                               "listen": []}
    return argparse.Namespace(**{**base, **kw})


# -- coerce: tuples of strings ---------------------------------------------------------------

@pytest.mark.parametrize(("value", "expected"), [
    (["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"], ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")),
    ("tcp/127.0.0.1:1", ("tcp/127.0.0.1:1",)),  # one string is a list of one
    ([], ()),
])
def test_coerce_takes_lists_of_strings(value: object, expected: tuple[str, ...]) -> None:
    assert coerce("x.y", "tuple[str, ...]", value) == expected


@pytest.mark.parametrize(("value", "message"), [
    ([7447], "x.y: every entry must be a string, got 7447 in [7447]"),
    (["tcp/127.0.0.1:1", True], "x.y: every entry must be a string, got True"),
    (7447, "x.y: expected a list of strings, got 7447"),
])
def test_coerce_rejects_lists_that_are_not_strings(value: object, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        coerce("x.y", "tuple[str, ...]", value)
    assert message in str(err.value)


def test_tuples_of_numbers_are_unchanged() -> None:
    assert coerce("x.y", "tuple[float, ...]", [1, 2.5]) == (1.0, 2.5)
    with pytest.raises(ConfigError, match="every entry must be a number"):
        coerce("x.y", "tuple[float, ...]", ["a"])


# -- precedence and origins ----------------------------------------------------------------

def test_each_source_beats_the_one_below_for_telemetry_and_recorder(tmp_path: Path) -> None:
    cfg = tmp_path / "my.toml"
    cfg.write_text('[telemetry]\nrig = "bench1"\nconnect = ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]\n'
                   "\n[recorder]\nflush_s = 2.0\nrotate_mb = 100\n")
    s = settings()
    assert (s.telemetry.connect, s.telemetry.listen, s.recorder.flush_s) == ((), (), 10.0)
    assert s.layers.origin("telemetry", "connect") == "default"
    s = settings(config_files=[cfg])
    assert s.telemetry.rig == "bench1" and s.telemetry.connect == ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002")
    assert (s.recorder.flush_s, s.recorder.rotate_mb) == (2.0, 100.0)
    assert s.layers.origin("telemetry", "connect") == f"{cfg}:3"
    assert s.layers.origin("recorder", "flush_s") == f"{cfg}:6"
    env = {"HIL_TELEMETRY__CONNECT": "tcp/127.0.0.1:7003", "HIL_RECORDER__FLUSH_S": "3"}
    s = settings(config_files=[cfg], environ=env)
    assert s.telemetry.connect == ("tcp/127.0.0.1:7003",) and s.recorder.flush_s == 3.0
    assert s.layers.origin("telemetry", "connect") == "HIL_TELEMETRY__CONNECT"
    assert s.telemetry.rig == "bench1"  # not in the environment: the file's stays
    s = settings(config_files=[cfg], environ=env,
                 sets=['telemetry.connect=["tcp/127.0.0.1:7004"]', "recorder.flush_s=4"])
    assert s.telemetry.connect == ("tcp/127.0.0.1:7004",) and s.recorder.flush_s == 4.0
    assert s.layers.origin("telemetry", "connect") == "--set telemetry.connect"


def test_a_flag_is_the_same_as_its_set(tmp_path: Path) -> None:
    cfg = tmp_path / "my.toml"
    cfg.write_text('[telemetry]\nrig = "bench1"\npublish = "off"\nzenoh_mode = "client"\n')
    s = from_args(namespace(config=[str(cfg)], rig="bench2", connect=["tcp/127.0.0.1:7005"],
                            telemetry="zenoh"))
    assert (s.telemetry.rig, s.telemetry.publish, s.telemetry.zenoh_mode) == ("bench2", "zenoh", "client")
    assert s.telemetry.connect == ("tcp/127.0.0.1:7005",)
    assert s.layers.origin("telemetry", "rig") == "--rig"
    assert s.layers.origin("telemetry", "connect") == "--connect"
    assert s.layers.origin("telemetry", "zenoh_mode") == f"{cfg}:4"
    # the same value by --set and by its flag is fine; two different ones are an error
    same = from_args(namespace(set=["telemetry.connect=tcp/127.0.0.1:7005"], connect=["tcp/127.0.0.1:7005"]))
    assert same.telemetry.connect == ("tcp/127.0.0.1:7005",)
    with pytest.raises(ConfigError, match=r"--rig bench2 and --set telemetry\.rig=bench3 disagree"):
        from_args(namespace(set=["telemetry.rig=bench3"], rig="bench2"))


def test_an_empty_rig_is_the_users_default_rig_and_show_says_so() -> None:
    layers = layer(environ={})
    assert telemetry_of(layers, {"HIL_RIG": "desk7", "USER": "ann"}).rig == "desk7"
    assert layers.origin("telemetry", "rig") == "default ($HIL_RIG)"
    layers = layer(environ={})
    assert telemetry_of(layers, {"USER": "ann"}).rig == "rig-ann"
    assert layers.origin("telemetry", "rig") == "default (rig-<user>)"
    layers = layer(environ={}, sets=["telemetry.rig=bench9"])
    assert telemetry_of(layers, {"HIL_RIG": "desk7"}).rig == "bench9"
    assert layers.origin("telemetry", "rig") == "--set telemetry.rig"


def test_resolved_telemetry_builds_the_zenoh_config_with_multicast_off(tmp_path: Path) -> None:
    cfg = tmp_path / "my.toml"
    cfg.write_text('[telemetry]\nrig = "bench1"\nconnect = ["tcp/127.0.0.1:7006"]\nzenoh_mode = "peer"\n')
    t = settings(config_files=[cfg]).telemetry
    config = zenoh_config(t.zenoh(), {}, rig=t.rig)
    assert get_value(config, "connect/endpoints") == ["tcp/127.0.0.1:7006"]
    assert get_value(config, "listen/endpoints") == [f"tcp/127.0.0.1:{rig_port('bench1')}", "tcp/127.0.0.1:0"]
    assert get_value(config, "scouting/multicast/enabled") is False


def test_zenoh_config_beats_the_zenoh_variable_only_when_set(tmp_path: Path) -> None:
    env = {"ZENOH_CONFIG": "from-env.json5"}
    assert resolve_file(settings().telemetry.zenoh(), env) == "from-env.json5"  # "" : $ZENOH_CONFIG
    t = settings(environ={"HIL_TELEMETRY__ZENOH_CONFIG": "./rig.json5"}).telemetry
    assert t.zenoh_config == "./rig.json5" and resolve_file(t.zenoh(), env) == "./rig.json5"


def test_publish_off_gives_the_null_publisher() -> None:
    assert isinstance(make_publisher(TelemetrySettings(publish="off", rig="r"), "gateway"), NullPublisher)


# -- errors name their source; multicast cannot be switched on ------------------------------

@pytest.mark.parametrize(("kw", "message"), [
    ({"sets": ["telemetry.connect=foo"]},
     "--set telemetry.connect: endpoint 'foo' must look like tcp/HOST:PORT"),
    ({"environ": {"HIL_TELEMETRY__CONNECT": "[1]"}},
     "HIL_TELEMETRY__CONNECT: telemetry.connect: every entry must be a string"),
    ({"sets": ["telemetry.listen=udp/224.0.0.224:7446"]},
     "--set telemetry.listen: endpoint 'udp/224.0.0.224:7446' is a multicast address"),
    ({"sets": ["telemetry.connect=udp/[ff02::1]:7446"]}, "is a multicast address"),
    ({"sets": ["telemetry.zenoh_mode=bridge"]}, "--set telemetry.zenoh_mode = 'bridge'; allowed: \"\", peer"),
    ({"sets": ["telemetry.rig=a/b"]}, "--set telemetry.rig: rig name 'a/b' must be non-empty"),
    ({"sets": ["telemetry.multicast=true"]},
     "--set telemetry.multicast: zenoh multicast scouting is always off on these rigs and no setting"),
    ({"environ": {"HIL_TELEMETRY__SCOUTING_MULTICAST_ENABLED": "true"}},
     "HIL_TELEMETRY__SCOUTING_MULTICAST_ENABLED: telemetry.scouting_multicast_enabled: zenoh multicast"),
    ({"sets": ["recorder.flush_s=0"]}, "--set recorder.flush_s = 0.0 is outside the allowed range [0.01, 3600] s"),
    ({"sets": ["recorder.live_port=70000"]}, "--set recorder.live_port = 70000 is outside"),
    ({"sets": ["recorder.key=other/**"]}, "--set recorder.key: key expression 'other/**' must start with hil/"),
    ({"sets": ["recorder.rig=r1", "recorder.key=hil/r2/**"]}, "recorder.rig 'r1' and recorder.key 'hil/r2/**'"),
])
def test_errors_name_the_source(kw: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError) as err:
        settings(**kw)
    assert message in str(err.value)


def test_file_errors_name_the_file_and_line(tmp_path: Path) -> None:
    cfg = tmp_path / "my.toml"
    cfg.write_text('[telemetry]\n# loopback only\nconnect = ["tcp/127.0.0.1:7447", "tcp127.0.0.1"]\n')
    with pytest.raises(ConfigError, match=r"my\.toml:3: telemetry\.connect: endpoint 'tcp127\.0\.0\.1'"):
        settings(config_files=[cfg])
    cfg.write_text("[telemetry]\n\n[telemetry.scouting]\nmulticast = true\n")
    with pytest.raises(ConfigError, match=r"my\.toml:3: telemetry\.scouting: zenoh multicast scouting is always off"):
        settings(config_files=[cfg])
    cfg.write_text("[recorder]\nrotate_s = -5\n")
    with pytest.raises(ConfigError, match=r"my\.toml:2: recorder\.rotate_s = -5\.0 is outside"):
        settings(config_files=[cfg])


# -- hil config show / default ----------------------------------------------------------------

def test_config_show_lists_both_sections_with_their_sources(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    cfg = tmp_path / "my.toml"
    cfg.write_text('[recorder]\noutput = "runs/{rig}.rrd"\n')
    os.environ.pop("HIL_TELEMETRY__LISTEN", None)
    assert main(["config", "show", "--json", "--config", str(cfg), "--set", "telemetry.listen=tcp/127.0.0.1:0"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows["recorder.output"] == {"value": "runs/{rig}.rrd", "source": f"{cfg}:2", "unit_range": ""}
    assert rows["telemetry.listen"]["value"] == ["tcp/127.0.0.1:0"]
    assert rows["telemetry.listen"]["source"] == "--set telemetry.listen"
    assert rows["recorder.flush_s"] == {"value": 10.0, "source": "default", "unit_range": "[0.01, 3600] s"}
    assert {k for k in rows if k.startswith(("telemetry.", "recorder."))} == {
        *(f"telemetry.{k}" for k in ("rig", "publish", "zenoh_config", "zenoh_mode", "connect", "listen")),
        *(f"recorder.{k}" for k in ("output", "rig", "key", "rotate_mb", "rotate_s", "flush_s", "disk_reserve_mb",
                                    "progress_s", "quiet", "compact", "live_port"))}


def test_config_default_writes_both_sections(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["config", "default"]) == 0
    text = capsys.readouterr().out
    assert "\n[telemetry]\n" in text and "\n[recorder]\n" in text
    assert "connect = []" in text and "flush_s = 10.0" in text


# -- hil record: flags, files, errors ---------------------------------------------------------

def test_record_flags_beat_the_file_and_name_themselves(tmp_path: Path) -> None:
    cfg = tmp_path / "rec.toml"
    cfg.write_text('[recorder]\noutput = "a.rrd"\nflush_s = 2.0\nprogress_s = 1.0\n'
                   '[telemetry]\nlisten = ["tcp/127.0.0.1:7010"]\n')
    telemetry, rec = record_settings([str(cfg)], ["recorder.progress_s=0.5"],
                                     [("recorder", "flush_s", 0.25, "--flush-s")], environ={})
    assert (rec.output, rec.flush_s, rec.progress_s) == ("a.rrd", 0.25, 0.5)
    assert telemetry.listen == ("tcp/127.0.0.1:7010",)
    with pytest.raises(ConfigError, match=r"--flush-s: recorder\.flush_s: must be finite"):
        record_settings([], [], [("recorder", "flush_s", float("nan"), "--flush-s")], environ={})
    # python -m dashboards.recorder: the flags alone, the same checks
    telemetry, rec = flags_only([], [], [("recorder", "output", "b.rrd", "FILE.rrd"),
                                         ("telemetry", "connect", ("tcp/127.0.0.1:7011",), "--connect")])
    assert rec == RecorderSettings(output="b.rrd") and telemetry.connect == ("tcp/127.0.0.1:7011",)
    with pytest.raises(ConfigError, match=r"--connect: telemetry\.connect: endpoint 'nope'"):
        flags_only([], [], [("telemetry", "connect", ("nope",), "--connect")])


@pytest.mark.parametrize(("argv", "message"), [
    (["--set", "recorder.flush_s=0"], "error: --set recorder.flush_s = 0.0 is outside the allowed range"),
    (["--rotate-mb", "-1"], "error: --rotate-mb: recorder.rotate_mb = -1.0 is outside the allowed range"),
    (["--connect", "udp/239.1.2.3:7446"], "error: --connect: telemetry.connect: endpoint 'udp/239.1.2.3:7446' is a"),
    (["--set", "telemetry.scouting=true"], "error: --set telemetry.scouting: zenoh multicast scouting is always off"),
])
def test_record_errors_are_one_line_naming_the_source_and_write_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    assert main(["record", str(tmp_path / "x.rrd"), "--rig", "r", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message), err
    assert not list(tmp_path.iterdir())


def test_record_without_an_output_says_how_to_give_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["record", "--rig", "r"]) == 2
    assert capsys.readouterr().err == "error: no output file: give FILE.rrd or set recorder.output (hil record -h)\n"


# -- separate processes, configured by files alone ----------------------------------------------

def _wait_text(path: Path, needle: str, proc: subprocess.Popen, timeout_s: float = 60.0) -> bool:  # type: ignore[type-arg]
    done = threading.Event()
    for _ in range(int(timeout_s / 0.05)):
        if needle in path.read_text(errors="replace") or proc.poll() is not None:
            break
        done.wait(0.05)
    return needle in path.read_text(errors="replace")


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_record_and_gateway_processes_run_from_config_files_only(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "cfg.rrd"
    rec_toml, gw_toml = tmp_path / "rec.toml", tmp_path / "gw.toml"
    rec_toml.write_text(f'[telemetry]\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = []\n\n'
                        f'[recorder]\noutput = "{out}"\nrig = "cfgrig"\nflush_s = 0.2\nprogress_s = 0.1\n')
    gw_toml.write_text(f'[telemetry]\nrig = "cfgrig"\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                       'listen = ["tcp/127.0.0.1:0"]\n')
    # the bus from python-can's own variables, so neither command has a flag but --config
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CAN_INTERFACE": "virtual", "CAN_CHANNEL": unique_channel()}
    for name in [k for k in env if k.startswith(("HIL_", "ZENOH_"))]:
        del env[name]
    log = tmp_path / "record.err"
    with log.open("w") as err:
        recorder = subprocess.Popen([sys.executable, "-m", "gateway.app.cli", "record", "--config", str(rec_toml)],
                                    cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    watchdog = threading.Timer(120.0, recorder.kill)  # a hung child must not hang the suite
    watchdog.start()
    try:
        assert _wait_text(log, "recorded 0 records", recorder), log.read_text()
        gateway = subprocess.run([sys.executable, "-m", "gateway.app.cli", "gateway", "--config", str(gw_toml),
                                  "--max-ticks", "30"], cwd=ROOT, capture_output=True, text=True, env=env,
                                 timeout=120)
        assert gateway.returncode == 0, gateway.stderr
        assert "gateway: 30 ticks" in gateway.stdout
        recorder.send_signal(signal.SIGTERM)
        stdout, _ = recorder.communicate(timeout=60)
    finally:
        watchdog.cancel()
        watchdog.join()
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 0, log.read_text()
    assert f"wrote {out}" in stdout  # recorder.rig given: exactly recorder.output, no {rig} part
    _, steps = readback.read_scalars(out, "/gateway/status/step")
    real = [int(s) for s in steps if s >= 0]
    # zenoh keeps no history: ticks published before the link came up may be missing, but
    # what arrived is the gateway's 30 ticks in order, ending with the last one
    assert real and real == sorted(set(real)) and set(real) <= set(range(30)) and real[-1] == 29, real
