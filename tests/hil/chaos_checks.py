"""Judge a chaos run (``chaos_run.py``) from its files: a table of every fault injected, the
reaction measured against its bound, and the invariants that hold across the whole run.

    chaos_checks.py OUT_DIR     the table, OUT_DIR/chaos_table.json; exit 1 on any violation

Sources: ``bus.log`` (an independent listener: what really was on the bus; the gateway's
EMS_ApuDemand / EMS_Status are read from here, the flooder never sends on their ids), each
gateway's and emulator's own CAN log (their Tx frames: tick and step times), the recordings
``run.<n>.rrd`` and ``chaos.json`` (fault times, ns since the Unix epoch, the kernel's receive
time base of the listener too).

Bounds (s), each derived from the default settings plus one stated allowance for load:
:data:`LOAD_ALLOWANCE_S` = 2 s, time a process on a loaded 2-core machine may lose to the
scheduler at one point of a reaction (the real-time lane measures tick jitter max ~tens of
ms when quiet; 2 s is two orders above it and still far below anything a user would call
"lost control"). The gateway's ticks and the DBC cycle are :data:`PERIOD_S` = 0.1 s.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rt_data import CODEC, IDS, MODE_CD, MODE_CS, REPO, SHUTDOWN_BIT

from gateway.config import GatewayConfig
from gateway.mode import ModeConfig
from runtime.bus import read_log
from vehicle.params import load_plant_params

PERIOD_S = 0.1
S = 1_000_000_000
MODE_STARTUP, MODE_FAULT = 0, 4  # EMS_Mode value table
LOAD_ALLOWANCE_S = 2.0
_GW, _MODE = GatewayConfig(), ModeConfig()
_APU = load_plant_params().apu
# an input is stale timeout_periods after its last frame; the next tick sends the safe frame
SAFE_BOUND_S = (_GW.timeout_periods + 1) * PERIOD_S + LOAD_ALLOWANCE_S
# back in control: the counter resync frames, then recovery_ticks healthy ticks, then one tick
RECOVERY_BOUND_S = (_GW.resync_frames + 1 + _MODE.recovery_ticks + 1) * PERIOD_S + LOAD_ALLOWANCE_S
# SIGTERM: the final safe pair goes out at once (docs/FAULTS.md row 21); one tick of slack
SHUTDOWN_BOUND_S = PERIOD_S + LOAD_ALLOWANCE_S
# the emulator obeys a demand through 3 more steps (row 22), then ramps the APU down from at
# most max power at the slew limit to off
APU_OFF_BOUND_S = (4 + 1) * PERIOD_S + _APU.max_power_w / _APU.slew_limit_w_per_s + LOAD_ALLOWANCE_S
# ticks go on through faults outside the control path (disk, recorder, zenoh, flood)
TICK_GAP_BOUND_S = PERIOD_S + LOAD_ALLOWANCE_S
# a restarted recorder is found again by the zenoh peers' connect retry: zenoh's defaults
# (DEFAULT_CONFIG.json5: connect/retry period_init_ms 1000, doubling, period_max_ms 4000)
RECONNECT_BOUND_S = 4.0 + LOAD_ALLOWANCE_S
SETTLE_S = max(RECOVERY_BOUND_S, APU_OFF_BOUND_S)  # quiet time after each fault (recorder: RECONNECT)
# a recorded tick vs the listener's kernel time of its frame: half a period is unambiguous (ticks
# are 100 ms apart) and covers the delay from the gateway's stamp to the send under load
# (23-36 ms measured during a 17k frames/s flood)
MATCH_TOLERANCE_NS = int(PERIOD_S * S / 2)
MANDATORY_KINDS = {("kill", "gateway"), ("kill", "emulator"), ("kill", "recorder"), ("term", None),
                   ("flap", "emulator"), ("flap", "gateway"), ("flood", None), ("disk_full", None), ("poison", None)}


@dataclass(frozen=True)
class Row:
    kind: str
    target: str
    t_s: float  # injection time, s after the run's first ready process
    check: str
    measured: str
    bound: str
    ok: bool


@dataclass
class Bus:
    """The gateway's frames as the listener saw them, and the plant's, as sorted arrays."""

    status_ns: np.ndarray
    mode: np.ndarray
    fault_bits: np.ndarray
    log_fault: np.ndarray
    tick_ns: np.ndarray  # EMS_Status times from the listener and the gateways' own logs
    apu_ns: np.ndarray  # the emulators' own APU_Status frames
    apu_w: np.ndarray
    demand_problems: list[str]
    demands: int


def in_control(mode: int) -> bool:
    return mode in (MODE_CD, MODE_CS)


def first_at(times: np.ndarray, t_ns: int, ok: np.ndarray | None = None) -> int | None:
    """The first time >= t_ns (where ``ok``), or None."""
    idx = np.flatnonzero((times >= t_ns) & (ok if ok is not None else True))
    return int(times[idx[0]]) if len(idx) else None


def back_in_control(bus: Bus, ready_ns: int, until_ns: int) -> int | None:
    """From when on every tick in [ready, until) is CD/CS (None if never); the first such tick."""
    window = (bus.status_ns >= ready_ns) & (bus.status_ns < until_ns)
    times, modes = bus.status_ns[window], bus.mode[window]
    if not len(times):
        return None
    bad = np.flatnonzero(~np.isin(modes, (MODE_CD, MODE_CS)))
    if not len(bad):
        return int(times[0])
    return int(times[bad[-1] + 1]) if bad[-1] + 1 < len(times) else None


def max_gap_s(times: np.ndarray, t0_ns: int, t1_ns: int) -> float:
    """Longest stretch of [t0, t1] without a tick."""
    inside = times[(times >= t0_ns) & (times <= t1_ns)]
    edges = np.concatenate(([t0_ns], inside, [t1_ns])).astype(np.int64)
    return float(np.max(np.diff(edges))) / S


def check_demands(demand: Sequence[tuple[int, bytes]], status: Sequence[tuple[int, int]],
                  max_w: float) -> list[str]:
    """Every EMS_ApuDemand decodes, is finite, in [0, max_w], enabled only above 0 W, and 0 W
    disabled at every Startup/Fault tick (the demand frame just before its EMS_Status)."""
    problems: list[str] = []
    decoded: list[tuple[int, float, int]] = []
    for t, data in demand:
        d = CODEC.decode(IDS["EMS_ApuDemand"], data)
        w, en = float(d.fields.get("apu_power_demand_w", math.nan)), int(d.fields.get("apu_enable", -1))
        if not d.ok or not math.isfinite(w) or not 0.0 <= w <= max_w or en not in (0, 1) or (en == 1) != (w > 0):
            problems.append(f"t={t / S:.3f}: demand {w} W enable {en} ok={d.ok}")
        decoded.append((t, w, en))
    times = np.asarray([t for t, _, _ in decoded], dtype=np.int64)
    for t, mode in status:
        if mode in (MODE_STARTUP, MODE_FAULT):
            i = int(np.searchsorted(times, t, side="right")) - 1
            if i < 0 or t - times[i] > PERIOD_S * S / 2:
                continue  # the listener missed that tick's demand frame
            if decoded[i][1] != 0.0 or decoded[i][2] != 0:
                problems.append(f"t={t / S:.3f}: mode {mode} with demand {decoded[i][1]} W enable {decoded[i][2]}")
    return problems


def load_bus(out: Path, max_w: float) -> Bus:
    frames = list(read_log(out / "bus.log"))
    demand = [(f.t_ns, f.data) for f in frames if f.arbitration_id == IDS["EMS_ApuDemand"]]
    status_raw = [(f.t_ns, CODEC.decode(IDS["EMS_Status"], f.data)) for f in frames
                  if f.arbitration_id == IDS["EMS_Status"]]
    status = [(t, d) for t, d in status_raw if d.ok]
    problems = [f"{len(status_raw) - len(status)} EMS_Status frames do not decode"] if len(status) < len(status_raw) else []
    problems += check_demands(demand, [(t, int(d.fields["ems_mode"])) for t, d in status], max_w)
    own_ticks: list[int] = []
    apu: list[tuple[int, float]] = []
    for path in sorted(out.glob("gateway.*.log")) + sorted(out.glob("emulator.*.log")):
        try:
            for f in read_log(path):
                if f.is_rx:
                    continue
                if f.arbitration_id == IDS["EMS_Status"]:
                    own_ticks.append(f.t_ns)
                elif f.arbitration_id == IDS["APU_Status"]:
                    d = CODEC.decode(f.arbitration_id, f.data)
                    apu.append((f.t_ns, float(d.fields["gen_current_a"]) * float(d.fields["dc_bus_voltage_v"])))
        except Exception:  # noqa: BLE001 -- a log cut by kill -9 or a full disk: what was read counts
            continue
    apu.sort()
    return Bus(status_ns=np.asarray([t for t, _ in status], dtype=np.int64),
               mode=np.asarray([int(d.fields["ems_mode"]) for _, d in status], dtype=np.int64),
               fault_bits=np.asarray([int(d.fields["fault_bits"]) for _, d in status], dtype=np.int64),
               log_fault=np.asarray([int(d.fields["log_fault"]) for _, d in status], dtype=np.int64),
               tick_ns=np.sort(np.asarray([t for t, _ in status] + own_ticks, dtype=np.int64)),
               apu_ns=np.asarray([t for t, _ in apu], dtype=np.int64),
               apu_w=np.asarray([w for _, w in apu], dtype=np.float64),
               demand_problems=problems, demands=len(demand))


def latency_row(f: dict[str, Any], t_s: float, check: str, at: int | None, since: int, bound_s: float,
                note: str = "") -> Row:
    got = (at - since) / S if at is not None else math.inf
    measured = f"{got:.2f} s{note}" if at is not None else "never"
    return Row(f["kind"], f["target"], t_s, check, measured, f"<= {bound_s:.2f} s", got <= bound_s)


def fault_rows(f: dict[str, Any], bus: Bus, t_run: int, until_ns: int) -> list[Row]:
    """The reactions to one fault; ``until_ns``: when the next fault began (or the run ended)."""
    kind, target = f["kind"], f["target"]
    t0, t1, ready = int(f["t0_ns"]), int(f["t1_ns"]), int(f["ready_ns"])
    t_s = (t0 - t_run) / S
    rows: list[Row] = []
    if f.get("skipped") or f.get("injector_error"):
        return [Row(kind, target, t_s, "injected", str(f.get("skipped") or f.get("injector_error")), "-", False)]
    inputs_lost = target == "emulator" or kind == "flood"
    if target == "emulator":
        fault_at = first_at(bus.status_ns, t0, bus.mode == MODE_FAULT)
        rows.append(latency_row(f, t_s, "safe frame (Fault, APU off)", fault_at, t0, SAFE_BOUND_S))
    if target == "gateway" and kind == "term":
        final = first_at(bus.status_ns, t0, (bus.mode == MODE_FAULT) & ((bus.fault_bits & SHUTDOWN_BIT) > 0))
        rows.append(latency_row(f, t_s, "final safe pair (0x80)", final, t0, SHUTDOWN_BOUND_S))
    if target == "gateway" and kind in ("kill", "term"):
        off = first_at(bus.apu_ns, t0, bus.apu_w <= 0.0)
        if off is not None and off > ready:
            rows.append(Row(kind, target, t_s, "emulator APU off", f"gateway back after {(ready - t0) / S:.2f} s "
                            "first", f"<= {APU_OFF_BOUND_S:.2f} s", True))
        else:
            rows.append(latency_row(f, t_s, "emulator APU off", off, t0, APU_OFF_BOUND_S))
    if inputs_lost or target == "gateway":
        back = back_in_control(bus, ready, until_ns)
        rows.append(latency_row(f, t_s, "back in control", back, ready, RECOVERY_BOUND_S,
                                f" after {'restart' if kind in ('kill', 'term') else 'the fault ended'}"))
    if not inputs_lost and target != "gateway":  # outside the control path: control must not notice
        gap = max_gap_s(bus.tick_ns, t0, min(until_ns, t1 + int(SETTLE_S * S)))
        window = (bus.status_ns >= t0) & (bus.status_ns < until_ns)
        lost = int(np.count_nonzero(~np.isin(bus.mode[window], (MODE_CD, MODE_CS))))
        rows.append(Row(kind, target, t_s, "control unaffected", f"max tick gap {gap:.2f} s, {lost} ticks not CD/CS",
                        f"<= {TICK_GAP_BOUND_S:.2f} s, 0", gap <= TICK_GAP_BOUND_S and lost == 0))
    if kind == "flood":
        gap = max_gap_s(bus.tick_ns, t0, t1)
        rows.append(Row(kind, target, t_s, "ticks during flood", f"{f.get('rate_hz', 0):.0f} frames/s for "
                        f"{(t1 - t0) / S:.1f} s; max tick gap {gap:.2f} s", f"<= {TICK_GAP_BOUND_S:.2f} s",
                        gap <= TICK_GAP_BOUND_S))
    if kind == "disk_full":
        latched = first_at(bus.status_ns, t0 - int(PERIOD_S * S), bus.log_fault == 1)
        rows.append(Row(kind, target, t_s, "EMS_LogFault latched",
                        f"{(latched - t0) / S:.2f} s after the disk filled" if latched is not None else "never",
                        f"before the next fault ({(until_ns - t0) / S:.1f} s)",
                        latched is not None and latched < until_ns))
    return rows


def poison_row(out: Path, info: dict[str, Any], f: dict[str, Any], t_run: int) -> Row:
    """The recorder that was listening lived through the poison and counted every sample as
    rejected (its summary line; a recorder killed later wrote none)."""
    import re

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
            lose = int((info["flush_s"] + PERIOD_S) * S) if f["kind"] == "kill" else 0
            w = (int(f["t0_ns"]) - lose, int(f["ready_ns"]) + int(RECONNECT_BOUND_S * S))
            windows.append(w)
            windows_plant.append(w)
        elif f["kind"] in ("kill", "term") and f["target"] in ("gateway", "emulator"):
            w = (int(f["t0_ns"]), int(f["ready_ns"]) + int(LOAD_ALLOWANCE_S * S))
            (windows if f["target"] == "gateway" else windows_plant).append(w)
    end = int(info.get("end_ns", 0)) or int(bus.status_ns[-1])
    start = min(int(v["ready_ns"]) for v in info["incarnations"].values())
    for what, expected, recorded, excluded, holes in (
            ("gateway ticks", bus.status_ns, gw, windows, True),
            ("plant steps", plant_step_times(out), plant, windows_plant, False)):
        rec_ns = np.concatenate([r[0] for r in recorded]) if recorded else np.zeros(0, dtype=np.int64)
        rec_step = np.concatenate([r[1] for r in recorded]) if recorded else np.zeros(0)
        checked, missing = unrecorded(expected, rec_ns, rec_step if holes else None, excluded, start, end)
        first = f", first at {(int(missing[0]) - t_run) / S:.1f} s" if len(missing) else ""
        rows.append(Row("recording", "recorder", 0.0, f"{what} recorded outside fault windows",
                        f"{checked - len(missing)} of {checked} ({len(excluded)} windows excluded){first}",
                        "all", checked > 0 and not len(missing)))
    return rows


def unrecorded(expected: np.ndarray, rec_ns: np.ndarray, rec_step: np.ndarray | None,
               windows: Sequence[tuple[int, int]], start: int, end: int) -> tuple[int, np.ndarray]:
    """(how many expected times outside the windows were checked, those no recording holds).

    Missing is a time with no recorded row within :data:`MATCH_TOLERANCE_NS` (the gateway's own
    stamp and the listener's kernel time of its frame differ by up to ~50 ms in a flood, so for
    the gateway the nearest-time match is coarse: 1.5 ticks) and, with ``rec_step``, each hole
    in a recorded step sequence (k, then k + n with n > 1: the n - 1 ticks between, placed
    evenly in time) outside the windows; a restart starts a new, lower sequence.
    """
    def outside(t: np.ndarray) -> np.ndarray:
        keep = (t > start) & (t < end)
        for a, b in windows:
            keep &= ~((t >= a) & (t <= b))
        return keep

    want = expected[outside(expected)]
    order = np.argsort(rec_ns, kind="stable")
    have = rec_ns[order].astype(np.int64)
    tol = MATCH_TOLERANCE_NS if rec_step is None else int(1.5 * PERIOD_S * S)
    missing = want
    if len(have) and len(want):
        idx = np.clip(np.searchsorted(have, want), 1, max(1, len(have) - 1))
        near = np.minimum(np.abs(have[idx] - want), np.abs(have[idx - 1] - want))
        missing = want[near > tol]
    if rec_step is not None and len(have) > 1:
        steps = np.asarray(rec_step, dtype=np.float64)[order]
        jumps = np.diff(steps)
        lost = []
        for i in np.flatnonzero(jumps > 1):
            n = int(jumps[i])
            lost += [int(have[i] + (have[i + 1] - have[i]) * j / n) for j in range(1, n)]
        lost_ns = np.asarray(lost, dtype=np.int64)
        missing = np.union1d(missing, lost_ns[outside(lost_ns)])
    return len(want), np.sort(missing)


def plant_step_times(out: Path) -> np.ndarray:
    times: list[int] = []
    for path in sorted(out.glob("emulator.*.log")):
        try:
            times += [f.t_ns for f in read_log(path) if not f.is_rx and f.arbitration_id == IDS["BMS_PackStatus"]]
        except Exception:  # noqa: BLE001 -- a log cut by kill -9: what was read counts
            continue
    return np.sort(np.asarray(times, dtype=np.int64))


def judge(out: Path) -> list[Row]:
    info = json.loads((out / "chaos.json").read_text())
    max_w = float(_APU.max_power_w)
    bus = load_bus(out, max_w)
    t_run = min(int(v["ready_ns"]) for v in info["incarnations"].values()) if info.get("incarnations") else 0
    rows = [Row("run", "all", 0.0, "ran to the end", info.get("failure", "yes"), "no failure", "failure" not in info)]
    bad_rc = {n: (info["rc"].get(n), v["expected_rc"]) for n, v in info.get("incarnations", {}).items()
              if info["rc"].get(n) != v["expected_rc"]}
    rows.append(Row("run", "all", 0.0, "exit codes as expected", f"{len(info.get('incarnations', {}))} incarnations"
                    + (f", wrong: {bad_rc}" if bad_rc else ""), "-9 killed, 0 else", not bad_rc))
    rows.append(Row("run", "gateway", 0.0, "demand frames in limits", f"{bus.demands} frames, {len(bus.demand_problems)} "
                    "bad" + (f": {bus.demand_problems[:3]}" if bus.demand_problems else ""),
                    f"[0, {max_w:.0f}] W, finite; 0 W off in Startup/Fault", bus.demands > 0 and not bus.demand_problems))
    faults = info.get("faults", [])
    ends = [int(f["t0_ns"]) for f in faults[1:]] + [int(info.get("end_ns", 2**62))]
    for f, until in zip(faults, ends, strict=True):
        rows += fault_rows(f, bus, t_run, until)
        if f["kind"] == "poison" and "sent" in f:
            rows.append(poison_row(out, info, f, t_run))
    seen = {(f["kind"], f["target"]) for f in faults if not f.get("skipped")} | \
           {(f["kind"], None) for f in faults if not f.get("skipped")}
    missing = sorted(f"{k}:{t or '*'}" for k, t in MANDATORY_KINDS - seen)
    rows.append(Row("run", "all", 0.0, "every fault kind injected", f"{len(faults)} faults" +
                    (f", missing {missing}" if missing else ""), "all kinds", not missing))
    if info.get("incarnations"):
        try:
            rows += recording_rows(out, info, bus, t_run)
        except Exception as exc:  # noqa: BLE001 -- a judge that crashes is a failed check
            rows.append(Row("recording", "recorder", 0.0, "readback", f"{type(exc).__name__}: {exc}", "-", False))
    return rows


def format_table(rows: Sequence[Row]) -> list[str]:
    lines = [f"{'kind':<10} {'target':<9} {'t s':>6}  {'check':<38} {'measured':<52} {'bound':<30} ok"]
    for r in rows:
        lines.append(f"{r.kind:<10} {r.target:<9} {r.t_s:>6.1f}  {r.check:<38} {r.measured:<52} {r.bound:<30} "
                     f"{'ok' if r.ok else 'VIOLATED'}")
    return lines


def main(argv: Sequence[str] | None = None, echo: Callable[[str], None] = print) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: chaos_checks.py OUT_DIR", file=sys.stderr)
        return 2
    out = Path(args[0])
    rows = judge(out)
    (out / "chaos_table.json").write_text(json.dumps([asdict(r) for r in rows], indent=1) + "\n")
    for line in format_table(rows):
        echo(f"chaos: {line}")
    seed = json.loads((out / "chaos.json").read_text()).get("seed")
    bad = [r for r in rows if not r.ok]
    n_faults = len({(r.kind, r.target, r.t_s) for r in rows if r.kind not in ("run", "recording")})
    if bad:
        echo(f"chaos: {len(bad)} VIOLATIONS of {len(rows)} checks ({n_faults} faults); replay: "
             f"make chaos CHAOS_SEED={seed}")
        return 1
    echo(f"chaos: all {len(rows)} checks held: {n_faults} faults injected and survived (seed {seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
