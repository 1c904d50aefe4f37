"""Telemetry benchmarks (``python -m benchmarks.bench_telemetry``, called by ``make bench``).

Measures, on loopback only:
  1. publish() cost on the caller thread (p50/p99/max, microseconds) of a ZenohPublisher
     while a recorder consumes, one gateway/ems + one emulator/plant record per "tick"
     (the recorder runs in the same process: its threads compete for the GIL, a worst case);
  2. recorder ingest: scalar samples/s into the .rrd writer alone, and end to end through
     zenoh (publisher -> recorder -> file);
  3. .rrd bytes per simulated hour at 10 Hz (gateway/ems + emulator/plant + events),
     extrapolated from ``--sim-minutes`` of records flushed every 10 s of simulated time and
     compacted at close, as the recorder does by default.
Targets from issue 5: ingest >= 50,000 scalars/s, publish p99 < 0.2 ms. Timing lives here,
never in test asserts.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

T0_NS = 1_760_000_000_000_000_000


def ems(i: int) -> dict[str, Any]:
    t = i * 0.1
    return {
        "sim_time_s": t, "t_ns": T0_NS + i * 100_000_000, "step": i,
        "pack_voltage_v": 380.0 - 0.001 * i, "pack_current_a": 80.0 * math.sin(t / 7),
        "dc_bus_voltage_v": 379.0, "apu_current_a": 30.0, "soc_frac": 0.9 - 1e-6 * i,
        "vehicle_speed_mps": 12.0 + math.sin(t), "p_dem_w": 20000.0 * math.sin(t / 5),
        "p_dem_perceived_w": 21000.0 * math.sin(t / 5), "apu_demand_raw_w": 15000.0 + i % 100,
        "apu_demand_w": 15000.0 + i % 90,
        "trial_power_w": [1000.0 * w + math.sin(t + w) for w in range(21)],
        "trial_cost_kg_s": [math.inf if w == 0 else 1e-3 + 1e-5 * w + 1e-7 * (i % 13) for w in range(21)],
        "chosen_window_s": i % 21, "delta": 1.0 + 0.01 * math.sin(t), "mean_apu_specific_cost_kg_j": 7e-8,
        "mean_eta_dis": 0.93, "mean_eta_chg": 0.91, "mean_chg_specific_cost_kg_j": 8e-8,
        "socl_frac": 0.45, "mode": "CD" if i < 10_000 else "CS", "protections": "",
        "fault_count": 0, "frames_ok": 4 * i, "frames_bad": 0, "tick_lag_s": 1e-4,
    }


def plant(i: int) -> dict[str, Any]:
    t = i * 0.1
    return {"sim_time_s": t, "t_ns": T0_NS + i * 100_000_000, "step": i, "soc_frac": 0.9 - 1e-6 * i,
            "min_cell_voltage_v": 3.2, "max_cell_voltage_v": 3.3, "pack_voltage_v": 380.0,
            "pack_current_a": 80.0 * math.sin(t / 7), "apu_power_w": 15000.0, "fuel_used_kg": 1e-5 * i,
            "fuel_level_l": 30.0 - 1e-5 * i, "speed_mps": 12.0, "traction_power_w": 2e4 * math.sin(t / 5),
            "distance_m": 1.2 * i}


def scalars_in(record: dict[str, Any]) -> int:
    return sum(len(v) if isinstance(v, list) else 1 for k, v in record.items()
               if k not in ("sim_time_s", "t_ns") and not isinstance(v, str))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_writer(n: int, tmp: Path) -> dict[str, float]:
    """Ingest into RigRecording alone (decode excluded): scalars/s."""
    from dashboards.rrd_writer import RigRecording
    from runtime.telemetry import codec

    payloads = [codec.encode(ems(i)) for i in range(n)]
    per_record = scalars_in(ems(0))
    writer = RigRecording("bench", lambda part: tmp / "writer.rrd", clock=time.monotonic)
    start = time.perf_counter()
    for k, payload in enumerate(payloads):
        writer.add("gateway/ems", codec.decode(payload))
        if k % 200 == 199:
            writer.flush()
    writer.close()
    elapsed = time.perf_counter() - start
    return {"records": n, "seconds": elapsed, "scalars_per_s": n * per_record / elapsed}


def bench_zenoh(ticks: int, tmp: Path, pace_s: float, congestion: str = "drop") -> dict[str, float]:
    """publish() cost while a recorder runs, then end-to-end ingest rate."""
    from dashboards.recorder import Recorder
    from runtime.telemetry import ZenohPublisher, ZenohSettings

    port = _free_port()
    tmp.mkdir(parents=True, exist_ok=True)  # the recorder checks its output folder first (issue 12)
    recorder = Recorder("bench", tmp / "zenoh.rrd", ZenohSettings.loopback(listen_port=port))
    stop = threading.Event()
    thread = threading.Thread(target=recorder.run, args=(stop,), daemon=True)
    thread.start()
    recorder.ready.wait(30)
    pub = ZenohPublisher("bench", ZenohSettings.loopback(connect_ports=[port]), queue_size=100_000,
                         congestion=congestion)
    deadline = time.monotonic() + 10
    while "bench/gateway" not in recorder.stats.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    records = [(ems(i), plant(i)) for i in range(ticks)]
    costs = np.empty(2 * ticks, dtype=np.int64)
    start = time.perf_counter()
    for i, (e, p) in enumerate(records):
        t0 = time.perf_counter_ns()
        pub.publish("gateway/ems", e)
        t1 = time.perf_counter_ns()
        pub.publish("emulator/plant", p)
        t2 = time.perf_counter_ns()
        costs[2 * i], costs[2 * i + 1] = t1 - t0, t2 - t1
        if pace_s:
            time.sleep(pace_s)
    pub.flush(120)
    deadline = time.monotonic() + 120
    while recorder.stats.records < pub.stats["published"] and time.monotonic() < deadline:
        time.sleep(0.005)
    elapsed = time.perf_counter() - start
    stats = recorder.stats
    pub.close()
    stop.set()
    thread.join(60)
    us = costs / 1000.0
    return {"publish_p50_us": float(np.percentile(us, 50)), "publish_p99_us": float(np.percentile(us, 99)),
            "publish_max_us": float(us.max()), "published": pub.stats["published"],
            "dropped": pub.stats["dropped"], "recorded": stats.records,
            "e2e_scalars_per_s": stats.scalars / elapsed if not pace_s else float("nan")}


def bench_size(sim_minutes: float, tmp: Path) -> dict[str, float]:
    """Bytes per simulated hour at 10 Hz with the recorder's default 10 s flush and compaction."""
    from dashboards.rrd_writer import RigRecording

    ticks = int(sim_minutes * 60 * 10)
    path = tmp / "size.rrd"
    writer = RigRecording("bench", lambda part: path, clock=time.monotonic, compact=True)
    writer.add("gateway/config", {"sim_time_s": 0.0, "t_ns": T0_NS, "config": json.dumps({"bench": True})})
    for i in range(ticks):
        writer.add("gateway/ems", ems(i))
        writer.add("emulator/plant", plant(i))
        if i % 600 == 0:
            writer.add("gateway/event", {"sim_time_s": i * 0.1, "t_ns": T0_NS, "text": "tick", "level": "INFO"})
        if i % 100 == 99:  # 10 s of simulated time at 10 Hz, the recorder's default flush
            writer.flush()
    writer.close()
    size = path.stat().st_size
    return {"sim_minutes": sim_minutes, "bytes": size, "bytes_per_sim_hour": size * 60.0 / sim_minutes}


def run(records: int = 5000, ticks: int = 3000, burst: int = 5000, sim_minutes: float = 10.0) -> dict[str, Any]:
    """All telemetry benchmarks; the dict ``make bench`` records in docs/BENCHMARKS.md."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as tmp:
        tmpdir = Path(tmp)
        return {
            "writer": bench_writer(records, tmpdir),
            "publish_paced": bench_zenoh(ticks, tmpdir / "paced", pace_s=0.002),
            "end_to_end": bench_zenoh(burst, tmpdir / "burst", pace_s=0.0, congestion="block"),
            "size": bench_size(sim_minutes, tmpdir),
        }


def markdown(results: dict[str, Any]) -> str:
    w, p, e, s = results["writer"], results["publish_paced"], results["end_to_end"], results["size"]
    return "\n".join([
        "| telemetry | value | target |",
        "|---|---|---|",
        f"| recorder ingest, .rrd writer alone | {w['scalars_per_s']:,.0f} scalars/s | >= 50,000 |",
        f"| recorder ingest through zenoh (loopback, {e['recorded']}/{e['published']} records, "
        f"{e['dropped']} dropped) | {e['e2e_scalars_per_s']:,.0f} scalars/s | >= 50,000 |",
        f"| `publish()` on the caller thread, p50 / p99 / max | {p['publish_p50_us']:.1f} / "
        f"{p['publish_p99_us']:.1f} / {p['publish_max_us']:.0f} us | p99 < 200 us |",
        f"| .rrd bytes per simulated hour (10 Hz ems + plant) | {s['bytes_per_sim_hour'] / 1e6:.1f} MB | |",
    ])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_telemetry", description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=5000, help="writer ingest records")
    parser.add_argument("--ticks", type=int, default=3000, help="paced ticks for publish() cost")
    parser.add_argument("--burst", type=int, default=5000, help="unpaced ticks for end-to-end ingest")
    parser.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes for size")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    results = run(args.records, args.ticks, args.burst, args.sim_minutes)
    print(markdown(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
