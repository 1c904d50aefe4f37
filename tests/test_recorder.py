"""Recorder: records -> .rrd (direct and over zenoh on loopback), read back with Rerun's reader."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from net_support import free_port, wait_for

from dashboards import readback
from dashboards.recorder import Recorder, output_path, subscription
from dashboards.rrd_writer import RigRecording
from runtime.telemetry.publisher import ZenohPublisher
from runtime.telemetry.registry import STREAMS
from runtime.telemetry.settings import ZenohSettings

ROOT = Path(__file__).resolve().parents[1]
RERUN = Path(sys.executable).parent / "rerun"
T0_NS = 1_760_000_000_000_000_000




def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, XDG_CONFIG_HOME=str(path.parent / ".xdg"))  # no analytics prompt
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                          env=env, timeout=60)


def ems_record(i: int) -> dict:
    """A deterministic gateway/ems record with every registered field."""
    costs = [math.inf if (w + i) % 7 == 0 else 1e-3 * (w + 1) + 1e-6 * i for w in range(21)]
    return {
        "sim_time_s": i * 0.1, "t_ns": T0_NS + i * 100_000_000, "step": i,
        "pack_voltage_v": 380.0 - 0.01 * i, "pack_current_a": 50.0 * math.sin(i / 17),
        "dc_bus_voltage_v": 379.5, "apu_current_a": 20.0 + (i % 5), "soc_frac": 0.9 - 1e-4 * i,
        "vehicle_speed_mps": 10.0 + math.cos(i / 30), "p_dem_w": 15000.0 * math.sin(i / 50),
        "p_dem_perceived_w": 16000.0 * math.sin(i / 50), "apu_demand_raw_w": 1234.5 + i,
        "apu_demand_w": 1200.25 + i, "trial_power_w": [1000.0 * w + i for w in range(21)],
        "trial_cost_kg_s": costs, "chosen_window_s": -1 if i % 11 == 0 else i % 21,
        "delta": 1.0 + 1e-3 * i, "mean_apu_specific_cost_kg_j": 7.1e-8 + 1e-12 * i,
        "mean_eta_dis": 0.93, "mean_eta_chg": 0.91, "mean_chg_specific_cost_kg_j": 8.2e-8,
        "socl_frac": 0.45, "mode": "CD" if i < 300 else "CS",
        "protections": "" if i % 200 < 150 else "cell_voltage_low", "fault_count": i // 100,
        "frames_ok": 3 * i, "frames_bad": i // 250, "tick_lag_s": 1e-4 * (i % 3),
        "wear_weight_kg_per_pct": 0.0 if i < 200 else 12.5, "zone_weight": 0.0 if i < 250 else 3.0,
        "weights_source": "config" if i < 200 else "bus",
    }


def plant_record(i: int) -> dict:
    return {"sim_time_s": i * 0.1, "t_ns": T0_NS + i * 100_000_000 + 5, "step": i,
            "soc_frac": 0.9 - 1.1e-4 * i, "min_cell_voltage_v": 3.2 - 1e-4 * i,
            "max_cell_voltage_v": 3.3, "pack_voltage_v": 380.0, "pack_current_a": -3.0,
            "soh_frac": 0.85 - 1e-9 * i, "cell_temperature_c": 25.0 + 1e-3 * i,
            "apu_power_w": 20000.0 + i, "fuel_used_kg": 1e-4 * i, "fuel_level_l": 30.0 - 1e-4 * i,
            "speed_mps": 12.5, "traction_power_w": 3e4 * math.sin(i / 40), "distance_m": 1.25 * i}


CONFIG = {"rig": "r", "ems": {"dt_s": 0.1, "windows_s": list(range(21))}, "zenoh": "loopback"}


def check_recording(path: Path, ems: list[dict], plant: list[dict]) -> None:
    """Every published value is in the file, exactly, at its exact times."""
    store = readback.load_store(path)
    sim_ns = np.asarray([round(r["sim_time_s"] * 1e9) for r in ems], dtype=np.int64)
    for f in STREAMS["gateway/ems"].fields:
        if f.kind in ("float", "int"):
            times, values = readback.read_scalars(store, f.entity_path)
            np.testing.assert_array_equal(times, sim_ns, err_msg=f.name)
            np.testing.assert_array_equal(values, [float(r[f.name]) for r in ems], err_msg=f.name)
        elif f.kind == "list":
            times, rows = readback.read_rows(store, f.entity_path)
            np.testing.assert_array_equal(times, sim_ns)
            assert len(rows) == len(ems)
            for row, r in zip(rows, ems, strict=True):
                np.testing.assert_array_equal(row, np.asarray(r[f.name]), err_msg=f.name)
        else:  # strings: changes only, latest-at gives every tick back
            changes = readback.read_states(store, f.entity_path)
            expected = [(int(sim_ns[k]), r[f.name]) for k, r in enumerate(ems)
                        if k == 0 or ems[k - 1][f.name] != r[f.name]]
            assert changes == expected, f.name
    bus_times, _ = readback.read_scalars(store, "/gateway/power/p_dem_w", index="bus_time")
    np.testing.assert_array_equal(bus_times, [r["t_ns"] for r in ems])
    plant_ns = np.asarray([round(r["sim_time_s"] * 1e9) for r in plant], dtype=np.int64)
    for f in STREAMS["emulator/plant"].fields:
        times, values = readback.read_scalars(store, f.entity_path)
        np.testing.assert_array_equal(times, plant_ns, err_msg=f.name)
        np.testing.assert_array_equal(values, [float(r[f.name]) for r in plant], err_msg=f.name)
    _, chosen_cost = readback.read_scalars(store, "/gateway/windows/chosen_cost_kg_s")
    expected_cost = [r["trial_cost_kg_s"][r["chosen_window_s"]] if r["chosen_window_s"] >= 0
                     else math.nan for r in ems]
    np.testing.assert_array_equal(chosen_cost, expected_cost)
    _, battery = readback.read_scalars(store, "/gateway/power/battery_power_w")
    np.testing.assert_array_equal(battery, [r["pack_voltage_v"] * r["pack_current_a"] for r in ems])
    docs = readback.read_documents(store, "/config/gateway")
    assert [json.loads(d) for d in docs] == [CONFIG]
    ref_times, ref = readback.read_scalars(store, "/gateway/soc/cs_boundary_frac")
    assert set(ref) == {0.40} and ref_times[0] == sim_ns[0] and ref_times[-1] == sim_ns[-1]


def feed(sink, ems: list[dict], plant: list[dict], events: int = 5) -> None:
    """Publish in the order a run does: config, then ticks interleaved, events now and then."""
    sink("gateway/config", {"sim_time_s": 0.0, "t_ns": T0_NS, "step": 0, "config": json.dumps(CONFIG)})
    for k, (e, p) in enumerate(zip(ems, plant, strict=True)):
        sink("gateway/ems", e)
        sink("emulator/plant", p)
        if k % max(1, len(ems) // events) == 0:
            sink("gateway/event", {"sim_time_s": e["sim_time_s"], "t_ns": e["t_ns"], "step": k,
                                   "text": f"tick {k}", "level": "INFO"})


# -- naming ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("out, rig, part, per_rig, expected", [
    ("run.rrd", "r1", None, False, "run.rrd"),
    ("run.rrd", "r1", None, True, "run.r1.rrd"),
    ("out/{rig}/run.rrd", "r1", None, True, "out/r1/run.rrd"),
    ("run.rrd", "r1", 0, False, "run.000.rrd"),
    ("run.rrd", "r1", 12, True, "run.r1.012.rrd"),
    ("run", "r1", None, False, "run.rrd"),
])
def test_output_path(out, rig, part, per_rig, expected):
    assert output_path(out, rig, part, per_rig) == Path(expected)


def test_subscription():
    assert subscription("rig1") == ("hil/rig1/**", False)
    assert subscription("hil/**") == ("hil/**", True)
    with pytest.raises(ValueError):
        subscription("bad rig")


# -- writer alone ---------------------------------------------------------------------------------

def test_writer_round_trip_is_exact_and_the_file_verifies(tmp_path):
    path = tmp_path / "direct.rrd"
    writer = RigRecording("r", lambda part: path, clock=lambda: 0.0)
    ems = [ems_record(i) for i in range(400)]
    plant = [plant_record(i) for i in range(400)]
    feed(writer.add, ems, plant)
    writer.close()
    writer.close()  # idempotent
    assert writer.records == 806 and writer.bad_values == 0
    assert rrd_verify(path).returncode == 0
    check_recording(path, ems, plant)
    store = readback.load_store(path)
    events = readback.read_text_log(store, "/gateway/events")
    assert [e[1] for e in events] == [f"tick {k}" for k in range(0, 400, 80)]
    changes = [text for _, text, _ in readback.read_text_log(store, "/gateway/status/changes")]
    assert "mode: CD -> CS" in changes and "protections:  -> cell_voltage_low" in changes


def test_writer_keeps_unknown_fields_and_streams_and_counts_bad_values(tmp_path):
    path = tmp_path / "odd.rrd"
    writer = RigRecording("r", lambda part: path, clock=lambda: 0.0)
    writer.add("gateway/ems", {**ems_record(0), "new_field_w": 5.0, "pack_voltage_v": "n/a"})
    writer.add("lab/probe", {"sim_time_s": 40.0, "t_ns": T0_NS, "temp_c": 21.5, "tag": "x"})
    writer.add("gateway/ems", {"p_dem_w": 1.0})  # no times: the rig's last ones
    writer.close()
    store = readback.load_store(path)
    _, extra = readback.read_scalars(store, "/gateway/other/new_field_w")
    assert list(extra) == [5.0]
    _, volts = readback.read_scalars(store, "/gateway/inputs/pack_voltage_v")
    assert math.isnan(volts[0]) and writer.bad_values == 1
    _, probe = readback.read_scalars(store, "/other/lab/probe/temp_c")
    assert list(probe) == [21.5]
    assert readback.read_states(store, "/other/lab/probe/tag") == [(40_000_000_000, "x")]
    times, p_dem = readback.read_scalars(store, "/gateway/power/p_dem_w")
    assert list(times) == [0, 40_000_000_000] and p_dem[1] == 1.0


def test_rrd_publisher_writes_the_same_recording_without_zenoh(tmp_path):
    from dashboards.rrd_publisher import RrdPublisher
    from runtime.telemetry.publisher import Publisher

    path = tmp_path / "demo.rrd"
    pub = RrdPublisher("demo", path)
    assert isinstance(pub, Publisher)
    ems = [ems_record(i) for i in range(300)]
    plant = [plant_record(i) for i in range(300)]
    feed(pub.publish, ems, plant)
    pub.close()
    assert pub.stats["published"] == 606 and pub.stats["dropped"] == 0 and pub.stats["errors"] == 0
    assert rrd_verify(path).returncode == 0
    check_recording(path, ems, plant)


def test_rotation_by_time_gives_standalone_parts(tmp_path):
    now = [0.0]
    writer = RigRecording("r", lambda part: output_path(tmp_path / "soak.rrd", "r", part, False),
                          clock=lambda: now[0], rotate_s=10.0)
    writer.add("gateway/config", {"sim_time_s": 0.0, "t_ns": T0_NS, "config": json.dumps(CONFIG)})
    for i in range(250):
        writer.add("gateway/ems", ems_record(i))
        if i % 50 == 49:
            now[0] += 5.0  # the injected clock: 5 s per 50 records
            writer.flush()
    writer.close()
    names = [p.name for p in writer.files]
    assert names == ["soak.000.rrd", "soak.001.rrd", "soak.002.rrd"]
    counts = []
    for part in writer.files:
        assert rrd_verify(part).returncode == 0
        store = readback.load_store(part)
        assert [json.loads(d) for d in readback.read_documents(store, "/config/gateway")] == [CONFIG]
        assert readback.read_states(store, "/gateway/status/mode")  # the current mode is repeated
        times, _ = readback.read_scalars(store, "/gateway/power/p_dem_w")
        counts.append(len(times))
    assert counts == [100, 100, 50]


# -- over zenoh --------------------------------------------------------------------------------------

def start_recorder(target: str, out: Path, settings: ZenohSettings, **kw) -> tuple[Recorder, threading.Event, threading.Thread]:
    recorder = Recorder(target, out, settings, flush_interval_s=0.2, **kw)
    stop = threading.Event()
    thread = threading.Thread(target=recorder.run, args=(stop,), daemon=True)
    thread.start()
    assert recorder.ready.wait(90)
    return recorder, stop, thread


def test_zenoh_end_to_end_nothing_lost(tmp_path):
    port = free_port()
    out = tmp_path / "e2e.rrd"
    recorder, stop, thread = start_recorder("rigA", out, ZenohSettings.loopback(listen_port=port))
    # a burst far above 10 Hz: "block" lets zenoh wait on the publisher thread, never drop
    pub = ZenohPublisher("rigA", ZenohSettings.loopback(connect_ports=[port]), queue_size=20000,
                         congestion="block")
    ems = [ems_record(i) for i in range(1000)]
    plant = [plant_record(i) for i in range(1000)]
    try:
        assert wait_for(lambda: "rigA/gateway" in recorder.stats.alive)
        feed(pub.publish, ems, plant)
        assert pub.flush(30.0)
        sent = pub.stats["published"]
        assert sent == 2006 and pub.stats["dropped"] == 0
        assert wait_for(lambda: recorder.stats.records == sent), (recorder.stats.records, sent)
    finally:
        pub.close()
    assert wait_for(lambda: "rigA/gateway" in recorder.stats.lost)
    stop.set()
    thread.join(30)
    stats = recorder.stats
    assert stats.files == (str(out),) and stats.decode_errors == 0 and stats.records == 2006
    assert rrd_verify(out).returncode == 0
    check_recording(out, ems, plant)
    log = readback.read_text_log(out, "/recorder/events")
    assert [(text, level) for _, text, level in log] == [
        ("gateway alive", "INFO"), ("gateway lost: liveliness token gone", "WARN")]


def test_two_rigs_through_a_router_and_a_late_recorder(tmp_path):
    from runtime.telemetry.router import run_router

    port = free_port()
    router_stop = threading.Event()
    router = threading.Thread(target=run_router, daemon=True,
                              args=(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)), router_stop))
    router.start()
    assert wait_for(lambda: _listening(port))
    client = ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",))
    pubs = {rig: ZenohPublisher(rig, client, process="gateway", congestion="block")
            for rig in ("rigA", "rigB")}
    try:
        for i in range(50):  # published before anyone records
            for pub in pubs.values():
                pub.publish("gateway/ems", {"sim_time_s": i * 0.1, "t_ns": i, "step": -1})
        assert all(p.flush(10.0) for p in pubs.values())
        recorder, stop, thread = start_recorder("hil/**", tmp_path / "multi.rrd", client)
        # the late joiner learns who is alive at once (liveliness history) ...
        assert wait_for(lambda: set(recorder.stats.alive) == {"rigA/gateway", "rigB/gateway"})

        # ... and its subscription reaches the publishers through the router shortly after
        def probe() -> bool:
            for pub in pubs.values():
                pub.publish("gateway/ems", {"sim_time_s": 0.0, "t_ns": 0, "step": -2})
            time.sleep(0.02)
            return len(recorder.stats.rigs) == 2 and recorder.stats.records >= 2

        assert wait_for(probe)
        before = recorder.stats.records
        for i in range(200):
            for rig, pub in pubs.items():
                pub.publish("gateway/ems", {"sim_time_s": 10.0 + i * 0.1, "t_ns": T0_NS + i,
                                            "step": i, "p_dem_w": float(i if rig == "rigA" else -i)})
        assert all(p.flush(10.0) for p in pubs.values())
        assert wait_for(lambda: recorder.stats.records == before + 400)
        stop.set()
        thread.join(30)
    finally:
        for pub in pubs.values():
            pub.close()
        router_stop.set()
        router.join(10)
    for rig, sign in (("rigA", 1.0), ("rigB", -1.0)):
        path = tmp_path / f"multi.{rig}.rrd"
        assert rrd_verify(path).returncode == 0
        _, steps = readback.read_scalars(path, "/gateway/status/step")
        real = steps >= 0  # -1/-2: before or while the recorder joined (zenoh keeps no history)
        assert list(steps[real]) == [float(i) for i in range(200)]
        _, p_dem = readback.read_scalars(path, "/gateway/power/p_dem_w")
        assert list(p_dem) == [sign * i for i in range(200)]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _run_cli_recorder(out: Path, port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dashboards.recorder", str(out), "--rig", "rigS",
         "--listen", f"tcp/127.0.0.1:{port}", "--connect", f"tcp/127.0.0.1:{port}",
         "--progress-s", "0.1", "--flush-s", "0.1", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_line(stream, needle: str, timeout_s: float = 30.0) -> bool:
    found = threading.Event()

    def scan() -> None:
        for line in stream:
            if needle in line:
                found.set()
                return

    threading.Thread(target=scan, daemon=True).start()
    return found.wait(timeout_s)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
@pytest.mark.parametrize("how", ["sigterm", "sigkill"])
def test_recorder_process_stopped_or_killed_keeps_the_data(tmp_path, how):
    port = free_port()
    out = tmp_path / "proc.rrd"
    proc = _run_cli_recorder(out, port)
    pub = ZenohPublisher("rigS", ZenohSettings.loopback(connect_ports=[port]), congestion="block")
    try:
        assert _wait_line(proc.stderr, "alive: rigS/gateway"), "recorder never saw the publisher"
        for i in range(200):
            pub.publish("gateway/ems", {"sim_time_s": i * 0.1, "t_ns": T0_NS + i, "step": i,
                                        "p_dem_w": 0.5 * i})
        assert pub.flush(10.0)
        assert _wait_line(proc.stderr, "recorded 200 records")
        assert _wait_line(proc.stderr, "recorded 200 records")  # one more flush period
        proc.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
        proc.wait(30)
    finally:
        pub.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    _, p_dem = readback.read_scalars(out, "/gateway/power/p_dem_w")
    assert list(p_dem) == [0.5 * i for i in range(200)]  # readable in both cases
    if how == "sigterm":
        assert proc.returncode == 0
        assert f"wrote {out}" in proc.stdout.read()
        assert rrd_verify(out).returncode == 0
    else:
        repaired = tmp_path / "repaired.rrd"
        env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / ".xdg"))
        subprocess.run([str(RERUN), "rrd", "optimize", str(out), "-o", str(repaired)], check=True,
                       capture_output=True, env=env, timeout=60)
        assert rrd_verify(repaired).returncode == 0
        _, again = readback.read_scalars(repaired, "/gateway/power/p_dem_w")
        assert list(again) == list(p_dem)


def test_killed_publisher_is_noticed_as_lost(tmp_path):
    port = free_port()
    recorder, stop, thread = start_recorder("rigK", tmp_path / "k.rrd", ZenohSettings.loopback(listen_port=port))
    code = ("import sys, time\n"
            "from runtime.telemetry import ZenohPublisher, ZenohSettings\n"
            f"p = ZenohPublisher('rigK', ZenohSettings.loopback(connect_ports=[{port}]), process='emulator')\n"
            "p.publish('emulator/plant', {'sim_time_s': 1.0, 't_ns': 1, 'step': 1, 'soc_frac': 0.5})\n"
            "p.flush(); print('ready', flush=True); time.sleep(60)\n")
    child = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert _wait_line(child.stdout, "ready")
        assert wait_for(lambda: "rigK/emulator" in recorder.stats.alive)
        child.kill()  # no goodbye: the token must vanish anyway
        child.wait(10)
        assert wait_for(lambda: "rigK/emulator" in recorder.stats.lost)
    finally:
        if child.poll() is None:
            child.kill()
        stop.set()
        thread.join(30)
    log = readback.read_text_log(tmp_path / "k.rrd", "/recorder/events")
    assert ("emulator lost: liveliness token gone", "WARN") in [(t, lv) for _, t, lv in log]

