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
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from chaos_time import ClockMap
from rt_data import CODEC, IDS, MODE_CD, MODE_CS, SHUTDOWN_BIT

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
# a process that loses the CPU this long can make an input stale at the next tick: the frame
# is up to one period old when the stall begins, stale beyond timeout_periods
STALL_S = (_GW.timeout_periods - 1) * PERIOD_S
# ticks go on through faults outside the control path (disk, recorder, zenoh, flood)
TICK_GAP_BOUND_S = PERIOD_S + LOAD_ALLOWANCE_S
# a restarted recorder is found again by the zenoh peers' connect retry: zenoh's defaults
# (DEFAULT_CONFIG.json5: connect/retry period_init_ms 1000, doubling, period_max_ms 4000)
RECONNECT_BOUND_S = 4.0 + LOAD_ALLOWANCE_S
SETTLE_S = max(RECOVERY_BOUND_S, APU_OFF_BOUND_S)  # quiet time after each fault before the next
# a recorded row vs the expected frame, both on the monotonic timeline (chaos_time.py): half a
# period is unambiguous (ticks are 100 ms apart)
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
    tick_ns: np.ndarray  # EMS_Status times (the listener's)
    apu_ns: np.ndarray  # APU_Status frames on the bus
    apu_w: np.ndarray
    demand_problems: list[str]
    demands: int
    by_data: dict[int, dict[bytes, np.ndarray]] = field(default_factory=dict)  # id -> data -> times
    pack_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # BMS_PackStatus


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


def lapses(bus: Bus, t0_ns: int, t1_ns: int) -> tuple[int, float, int]:
    """Ticks of [t0, t1) not in CD/CS: (how many, the longest stall before them, how many are
    unexplained). A lapse is explained when a stall of the gateway's ticks or of the plant's
    frames longer than :data:`STALL_S` ended at most 0.5 s before it began (an input then
    turns stale: the defined reaction to a process that lost the CPU) and control was back
    within :data:`RECOVERY_BOUND_S` of its start: a full disk, a dead recorder or poisoned
    samples must not cause a lapse themselves, but load on a 2-core machine may."""
    window = np.flatnonzero((bus.status_ns >= t0_ns) & (bus.status_ns < t1_ns))
    bad = [int(i) for i in window if not in_control(int(bus.mode[i]))]
    worst, unexplained = 0.0, 0
    runs: list[list[int]] = []
    for i in bad:
        if runs and i == runs[-1][-1] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    for run in runs:
        first, last = int(bus.status_ns[run[0]]), int(bus.status_ns[run[-1]])
        before = first - S // 2
        stall = max(max_gap_s(bus.tick_ns[bus.tick_ns < first], before, first - 1),
                    max_gap_s(bus.pack_ns, before, first), 0.0)
        worst = max(worst, stall)
        if not (stall > STALL_S and (last - first) / S <= RECOVERY_BOUND_S):
            unexplained += len(run)
    return len(bad), worst, unexplained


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


def load_bus(out: Path, max_w: float, clock: ClockMap) -> Bus:
    """The listener's frames, times on the monotonic timeline (chaos_time.py)."""
    raw = list(read_log(out / "bus.log"))
    mono = clock.to_mono(np.asarray([f.t_ns for f in raw], dtype=np.int64)) if raw else np.zeros(0, np.int64)
    frames = [(int(t), f.arbitration_id, bytes(f.data)) for t, f in zip(mono, raw, strict=True)]
    demand = [(t, d) for t, i, d in frames if i == IDS["EMS_ApuDemand"]]
    status_raw = [(t, CODEC.decode(i, d)) for t, i, d in frames if i == IDS["EMS_Status"]]
    status = [(t, d) for t, d in status_raw if d.ok]
    problems = [f"{len(status_raw) - len(status)} EMS_Status frames do not decode"] if len(status) < len(status_raw) else []
    problems += check_demands(demand, [(t, int(d.fields["ems_mode"])) for t, d in status], max_w)
    apu: list[tuple[int, float]] = []
    for t, i, data in frames:
        if i == IDS["APU_Status"]:
            d = CODEC.decode(i, data)
            if d.ok:
                apu.append((t, float(d.fields["gen_current_a"]) * float(d.fields["dc_bus_voltage_v"])))
    by_data: dict[int, dict[bytes, list[int]]] = {IDS["EMS_Status"]: {}, IDS["BMS_PackStatus"]: {}}
    for t, i, data in frames:
        if i in by_data:
            by_data[i].setdefault(data, []).append(t)
    status_ns = np.asarray([t for t, _ in status], dtype=np.int64)
    return Bus(status_ns=status_ns,
               mode=np.asarray([int(d.fields["ems_mode"]) for _, d in status], dtype=np.int64),
               fault_bits=np.asarray([int(d.fields["fault_bits"]) for _, d in status], dtype=np.int64),
               log_fault=np.asarray([int(d.fields["log_fault"]) for _, d in status], dtype=np.int64),
               tick_ns=status_ns, apu_ns=np.asarray([t for t, _ in apu], dtype=np.int64),
               apu_w=np.asarray([w for _, w in apu], dtype=np.float64), demand_problems=problems,
               demands=len(demand), pack_ns=np.asarray(sorted(t for t, i, _ in frames if i == IDS["BMS_PackStatus"]),
                                                       dtype=np.int64), by_data={i: {k: np.asarray(sorted(v), dtype=np.int64) for k, v in m.items()}
                                             for i, m in by_data.items()})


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
        lost, stall, unexplained = lapses(bus, t0, until_ns)
        note = f", {lost} ticks not CD/CS" + (f" after a {stall:.2f} s stall (load)" if lost and not unexplained
                                              else f", {unexplained} unexplained" if lost else "")
        rows.append(Row(kind, target, t_s, "control unaffected", f"max tick gap {gap:.2f} s{note}",
                        f"<= {TICK_GAP_BOUND_S:.2f} s, 0 unexplained", gap <= TICK_GAP_BOUND_S and not unexplained))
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


def judge(out: Path) -> list[Row]:
    info = json.loads((out / "chaos.json").read_text())
    clock = ClockMap(info.get("clock", []))
    for item in [*info.get("faults", []), *info.get("incarnations", {}).values()]:
        for key in ("t0_ns", "t1_ns", "ready_ns", "started_ns", "stopped_ns"):
            if key in item:
                item[key] = clock.scalar(int(item[key]))
    if "end_ns" in info:
        info["end_ns"] = clock.scalar(int(info["end_ns"]))
    max_w = float(_APU.max_power_w)
    bus = load_bus(out, max_w, clock)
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
    from chaos_recording import poison_row, recording_rows  # it builds on this module's rows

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
