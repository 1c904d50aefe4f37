"""The chaos judge's recording rows (``chaos_checks.py`` builds the rest): every part of the
recording readable, every gateway tick and plant step outside the fault windows recorded,
and the recorder alive through poisoned samples. Times on the monotonic timeline
(``chaos_time.py``).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from chaos_checks import (
    LOAD_ALLOWANCE_S,
    MATCH_TOLERANCE_NS,
    PERIOD_S,
    RECONNECT_BOUND_S,
    Bus,
    Row,
    S,
)
from chaos_time import own_tx, process_offset, rows_to_mono, unrecorded
from rt_data import IDS, REPO


def poison_row(out: Path, info: dict[str, Any], f: dict[str, Any], t_run: int) -> Row:
    """The recorder that was listening lived through the poison and counted every sample as
    rejected (its summary line; a recorder killed later wrote none)."""
    t0, t1 = int(f["t0_ns"]), int(f["t1_ns"])
    alive = [(name, v) for name, v in info["incarnations"].items() if v["role"] == "recorder"
             and v["started_ns"] < t0 and v.get("stopped_ns", 2**62) > t1]
    t_s = (t0 - t_run) / S
    if not alive:
        return Row(f["kind"], f["target"], t_s, "recorder lived, rejected all", "no recorder alive through it",
                   f"{f['sent']} rejected", False)
    name, inc = alive[0]
    text = (out / f"{name}.out").read_text(errors="replace") if (out / f"{name}.out").is_file() else ""
    m = re.search(r"(\d+) undecodable", text)
    if m is None:
        return Row(f["kind"], f["target"], t_s, "recorder lived, rejected all", f"{name} lived; no summary "
                   f"({inc.get('signal', 'no signal')})", f"{f['sent']} rejected", inc.get("signal") == "SIGKILL")
    rejected = int(m.group(1))
    return Row(f["kind"], f["target"], t_s, "recorder lived, rejected all", f"{name}: {rejected} samples rejected "
               f"of {f['sent']} poisoned", f">= {f['sent']} rejected", rejected >= int(f["sent"]))


def rrd_verify(path: Path) -> bool:
    rerun = str(Path(sys.executable).parent / "rerun")
    return subprocess.run([rerun, "rrd", "verify", str(path)], capture_output=True, timeout=300).returncode == 0


def recording_rows(out: Path, info: dict[str, Any], bus: Bus, t_run: int) -> list[Row]:
    """Every part readable (a killed recorder's repaired by ``hil record --repair``), and every
    gateway tick and plant step outside the recording's fault windows recorded."""
    from dashboards.readback import load_store, read_scalars

    rows: list[Row] = []
    gw: list[tuple[np.ndarray, np.ndarray]] = []  # (bus_time ns, step) per part
    plant: list[tuple[np.ndarray, np.ndarray]] = []
    notes: list[str] = []
    ok = True
    for inc in sorted(info["incarnations"].values(), key=lambda v: (v["role"], v["n"])):
        if inc["role"] != "recorder":
            continue
        path = out / f"run.{inc['n']}.rrd"
        verified = path.is_file() and rrd_verify(path)
        if not verified and inc.get("signal") == "SIGKILL" and path.is_file():
            hil = str(Path(sys.executable).parent / "hil")
            subprocess.run([hil, "record", "--repair", str(path)], capture_output=True, timeout=300, cwd=REPO)
            verified = rrd_verify(path)
            notes.append(f"{path.name} repaired: {'verifies' if verified else 'still fails'}")
        else:
            notes.append(f"{path.name} {'verifies' if verified else 'FAILS verify'}")
        ok &= verified
        if verified:
            store = load_store(path)
            gw.append(read_scalars(store, "/gateway/status/step", index="bus_time"))
            plant.append(read_scalars(store, "/plant/status/step", index="bus_time"))
    rows.append(Row("recording", "recorder", 0.0, "every part readable", "; ".join(notes), "rrd verify", ok))
    windows: list[tuple[int, int]] = []  # (from, to) of each recording gap that is a fault's
    windows_plant: list[tuple[int, int]] = []
    for f in info["faults"]:
        if f["kind"] in ("kill", "term") and f["target"] == "recorder":
            # a kill -9 loses what came after the last flush: the flush interval, plus the tick in
            # flight, plus the allowance for a flush timer that runs late under load
            lose = int((info["flush_s"] + PERIOD_S + LOAD_ALLOWANCE_S) * S) if f["kind"] == "kill" else 0
            w = (int(f["t0_ns"]) - lose, int(f["ready_ns"]) + int(RECONNECT_BOUND_S * S))
            windows.append(w)
            windows_plant.append(w)
        elif f["kind"] in ("kill", "term") and f["target"] in ("gateway", "emulator"):
            w = (int(f["t0_ns"]), int(f["ready_ns"]) + int(LOAD_ALLOWANCE_S * S))
            (windows if f["target"] == "gateway" else windows_plant).append(w)
    end = int(info.get("end_ns", 0)) or int(bus.status_ns[-1])
    start = min(int(v["ready_ns"]) for v in info["incarnations"].values())
    lives: dict[str, list[tuple[int, int, int]]] = {"gateway": [], "emulator": []}
    plant_tx: list[np.ndarray] = []
    for role, tx_id in (("gateway", IDS["EMS_Status"]), ("emulator", IDS["BMS_PackStatus"])):
        for inc in sorted((v for v in info["incarnations"].values() if v["role"] == role), key=lambda v: v["n"]):
            own = own_tx(out / f"{role}.{inc['n']}.log", tx_id)
            offset = process_offset(own, bus.by_data[tx_id], int(inc.get("launch_offset_ns", 0)))
            lives[role].append((offset, int(inc["started_ns"]), int(inc.get("stopped_ns", end))))
            if role == "emulator":
                plant_tx.append(np.asarray([t for t, _ in own], dtype=np.int64) - offset)
    plant_ns = np.sort(np.concatenate(plant_tx)) if plant_tx else np.zeros(0, dtype=np.int64)
    for what, expected, recorded, role, excluded, holes in (
            ("gateway ticks", bus.status_ns, gw, "gateway", windows, True),
            ("plant steps", plant_ns, plant, "emulator", windows_plant, False)):
        rec_ns = np.concatenate([r[0] for r in recorded]) if recorded else np.zeros(0, dtype=np.int64)
        rec_step = np.concatenate([r[1] for r in recorded]) if recorded else np.zeros(0)
        rec_mono = rows_to_mono(rec_ns, lives[role])
        placed = rec_mono >= 0
        tol = int(1.5 * PERIOD_S * S) if holes else MATCH_TOLERANCE_NS
        checked, missing = unrecorded(expected, rec_mono[placed], rec_step[placed] if holes else None, excluded,
                                      start, end, tol)
        first = f", first at {(int(missing[0]) - t_run) / S:.1f} s" if len(missing) else ""
        rows.append(Row("recording", "recorder", 0.0, f"{what} recorded outside fault windows",
                        f"{checked - len(missing)} of {checked} ({len(excluded)} windows excluded, "
                        f"{int(np.count_nonzero(~placed))} rows outside every life){first}",
                        "all", checked > 0 and not len(missing)))
    return rows
