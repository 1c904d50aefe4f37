"""Judge a real-time run of gateway, emulator and recorder as separate processes, from files.

    rt_checks.py OUT_DIR     one line per check, OUT_DIR/rt_checks.json; exit 1 on a fail

Used by the udp_multicast lane (``rt_lane.py``, ``test_realtime_lane.py``) and by the vcan
lane's real-time phase (``check_lane.py``). Inputs: each process's own CAN log
(``gateway.log``, ``emulator.log``: candump format with Tx/Rx, timestamps = the process's
bus time), the recording (``run.rrd``) and ``lane.json`` (cycle, start SoC, exit codes).
Everything asserted is an invariant that machine load cannot break; timing figures are
reported, and asserted only as loosely as :data:`CADENCE_MEDIAN_TOLERANCE_MS` says.

- ``processes``: every process exited 0 (gateway and recorder after SIGTERM).
- ``logs``: each log holds its own frames once, marked Tx, at the multicast group's name;
  what one sent is exactly what the other received (no frame lost, doubled or echoed);
  timestamps never go back.
- ``timeline``: in the recording the gateway's and the plant's series share ``sim_time``
  (the gateway covers the plant's span; their ``bus_time - sim_time`` agree within
  :data:`SHARED_ORIGIN_TOLERANCE_S`), and ``bus_time`` of every gateway tick / plant step is
  the CAN log's time of its frames (within 2 us: the log keeps 6 decimals).
- ``cadence``: tick intervals of both processes from their logs, jitter p50/p99/max and tick
  lag reported; the median interval must be 100 ms within the tolerance.
- ``no_fault_after_start``: from the gateway's first charge-depleting/-sustaining tick until
  the plant's last frame reached it, every EMS_Status has no fault bit and CD/CS mode, except
  inside a measured stall (inputs or ticks late by more than the freshness timeout: a loaded
  machine) and the recovery after it, which must end within :data:`RECOVERY_ALLOWANCE_NS`.
- ``hil_vs_sil``: the plant truth at every whole second (up to the first stall, if any) against ``run_simulation`` on the
  same cycle within :data:`RT_SOC_TOLERANCE_FRAC` / :data:`RT_FUEL_TOLERANCE_KG`; the
  deviation from the pure lock-step is reported.
- ``replay``: ``hil replay`` of the gateway's own log repeats the live run frame for frame.
- ``screenshot``: a headless dashboard of ``run.rrd`` shows the traces across each plot,
  not in a sliver (``dashboards.screenshot``; needs Mesa lavapipe).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from rt_data import (  # noqa: F401  (re-exported for the tests and check_lane.py)
    CODEC,
    EMULATOR_IDS,
    GATEWAY_IDS,
    IDS,
    MIN_TRACE_EXTENT,
    MODE_CD,
    MODE_CS,
    PERIOD_MS,
    REPO,
    SHUTDOWN_BIT,
    Check,
    Run,
    cadence_figures,
    is_contiguous,
    load_run,
    lockstep_deviation,
    overview_extents,
    own,
    pct,
    received,
    series,
    unmatched,
)

# The gateway learns the run's origin from the first real-time SIM_Step it receives: frame
# latency on loopback plus the emulator's lag at that step, a few ms; generous for load.
SHARED_ORIGIN_TOLERANCE_S = 0.05
# Median tick interval of each process: 100 ms on absolute deadlines; a loaded machine delays
# single ticks, the median hardly moves.
CADENCE_MEDIAN_TOLERANCE_MS = 5.0
# HIL vs SIL in real time (docs/HIL.md): the lock-step tolerance (|dSoC| 1e-4 = 2 LSB of
# BMS_SoC, fuel 0.5 g = about two ticks of full-power APU fuel) doubled for what real time
# adds: the gateway ticks 0..100 ms after the plant's frames (the two clocks' phase is free),
# so when a tick races the plant's frames it sees the previous step's, or its demand reaches
# the plant one step late. Measured over 65-70 s of WLTC from 40 % SoC: max |dSoC| 1.5e-6,
# max |dfuel| 0.006 g, quiet or with two busy loops on both cores.
# The gateway's freshness timeout (gateway.timeout_periods 3 x the 100 ms period) and the
# time it may take to come back after fresh frames return: the mode machine's recovery
# (mode.recovery_ticks, 10 ticks) plus three ticks of phase between the frames and the
# ticks, and 0.5 s on top for the loaded machine's scheduling.
ESSENTIAL_INPUTS = ("BMS_PackStatus", "APU_Status")
FRESHNESS_TIMEOUT_NS = 3 * PERIOD_MS * 1_000_000
RECOVERY_ALLOWANCE_NS = (10 + 3) * PERIOD_MS * 1_000_000 + 500_000_000
# hil_vs_sil after a stall compares the run before it; at least 20 s of it.
MIN_COMPARED_STEPS = 200
RT_SOC_TOLERANCE_FRAC = 2e-4
RT_FUEL_TOLERANCE_KG = 1.0e-3


# --- checks -------------------------------------------------------------------------------

def check_processes(run: Run) -> Check:
    rc = run.info.get("rc", {})
    bad = {k: v for k, v in rc.items() if v != 0}
    where = run.info.get("where", "?")
    if run.info.get("failure"):
        return Check("processes", "fail", f"{where}: {run.info['failure']}")
    missing = [n for n in ("recorder", "gateway", "emulator") if n not in rc]
    if bad or missing:
        return Check("processes", "fail", f"{where}: exit codes {rc}" + (f", never ran: {missing}" if missing else ""))
    if where == "netns":
        ns = "private network namespace"
    elif where == "host":
        why = f"; no namespace: {run.info['netns_error']}" if run.info.get("netns_error") else ""
        ns = f"host loopback multicast (TTL 0){why}"
    else:
        ns = str(where)
    return Check("processes", "pass", f"{ns}; bus {run.info.get('interface', 'udp_multicast')} "
                 f"{run.info.get('group', run.info.get('channel', '?'))}, exit codes {rc}")


def check_logs(run: Run) -> Check:
    gw, em = run.gateway_log, run.emulator_log
    problems: list[str] = []
    if not gw or not em:
        return Check("logs", "fail", f"gateway.log {len(gw)} frames, emulator.log {len(em)} frames")
    for name, frames, mine in (("gateway", gw, GATEWAY_IDS), ("emulator", em, EMULATOR_IDS)):
        wrong_rx = [f for f in frames if f.is_rx and f.arbitration_id in mine]
        wrong_tx = [f for f in frames if not f.is_rx and f.arbitration_id not in mine]
        if wrong_rx:
            problems.append(f"{name}.log: {len(wrong_rx)} of its own frames logged Rx (echoes?)")
        if wrong_tx:
            problems.append(f"{name}.log: {len(wrong_tx)} foreign frames logged Tx")
        back = sum(1 for a, b in zip(frames, frames[1:], strict=False) if b.t_ns < a.t_ns)
        if back:
            problems.append(f"{name}.log: timestamps go back {back}x")
    sent_by_emu = [(f.arbitration_id, f.data) for f in own(em, EMULATOR_IDS)]
    got_by_gw = [(f.arbitration_id, f.data) for f in received(gw) if f.arbitration_id in EMULATOR_IDS]
    if got_by_gw != sent_by_emu:
        problems.append(f"gateway received {len(got_by_gw)} emulator frames, the emulator sent "
                        f"{len(sent_by_emu)}" + ("" if len(got_by_gw) != len(sent_by_emu) else " (different)"))
    sent_by_gw = [(f.arbitration_id, f.data) for f in own(gw, GATEWAY_IDS)]
    got_by_emu = [(f.arbitration_id, f.data) for f in received(em) if f.arbitration_id in GATEWAY_IDS]
    heard = {i for i, _ in got_by_emu}  # SocketCAN: the emulator's kernel filter passes EMS_ApuDemand only
    if not is_contiguous(got_by_emu, [x for x in sent_by_gw if x[0] in heard]):
        problems.append(f"emulator received {len(got_by_emu)} gateway frames that are not one unbroken "
                        f"stretch of the {len(sent_by_gw)} the gateway sent")
    channel = run.info.get("group") or run.info.get("channel")
    path = run.gateway_log_path
    if channel and path is not None and path.is_file() and f") {channel} " not in path.read_text()[:4000]:
        problems.append(f"gateway.log does not name the channel {channel}")
    detail = (f"gateway.log {len(gw)} frames ({len(sent_by_gw)} Tx, {len(gw) - len(sent_by_gw)} Rx), "
              f"emulator.log {len(em)} ({len(sent_by_emu)} Tx, {len(em) - len(sent_by_emu)} Rx); "
              f"every frame sent arrived once, own frames logged once as Tx")
    return Check("logs", "fail", "; ".join(problems) + f" [{detail}]") if problems else Check("logs", "pass", detail)


def check_timeline(run: Run, store: Any) -> Check:
    g_sim, g_bus, _ = series(store, "/gateway/status/step")
    p_sim, p_bus, _ = series(store, "/plant/status/step")
    if not len(g_sim) or not len(p_sim):
        return Check("timeline", "fail", f"rrd: gateway {len(g_sim)} rows, plant {len(p_sim)} rows")
    problems = []
    span = (p_sim[0] * 1e-9, p_sim[-1] * 1e-9)
    g_span = (g_sim[0] * 1e-9, g_sim[-1] * 1e-9)
    if g_span[0] > span[0] + 0.2 or g_span[1] < span[1] - 0.2:
        problems.append(f"gateway {g_span[0]:.1f}..{g_span[1]:.1f} s does not cover the plant "
                        f"{span[0]:.1f}..{span[1]:.1f} s")
    # the origin each series implies: bus_time - sim_time; the gateway's after it followed the plant
    p_origin = (p_bus - p_sim).astype(np.float64) * 1e-9
    inside = (g_sim >= p_sim[0]) & (g_sim <= p_sim[-1])
    g_origin = (g_bus[inside] - g_sim[inside]).astype(np.float64) * 1e-9
    gap_s = abs(float(np.median(g_origin)) - float(np.median(p_origin))) if len(g_origin) else math.inf
    if not gap_s <= SHARED_ORIGIN_TOLERANCE_S:
        problems.append(f"gateway and plant origins differ by {gap_s * 1e3:.1f} ms")
    # bus_time is the CAN log's time of the tick's / step's frames (rt_data.LOG_TIME_TOLERANCE_NS)
    tx_demand = sorted(f.t_ns for f in own(run.gateway_log, frozenset({IDS["EMS_ApuDemand"]})))
    tx_pack = sorted(f.t_ns for f in own(run.emulator_log, frozenset({IDS["BMS_PackStatus"]})))
    g_miss = unmatched(g_bus, tx_demand)
    p_miss = unmatched(p_bus, tx_pack)
    if g_miss:
        problems.append(f"{g_miss} of {len(g_bus)} gateway ticks have no EMS_ApuDemand at their bus_time in gateway.log")
    if p_miss:
        problems.append(f"{p_miss} of {len(p_bus)} plant steps have no BMS_PackStatus at their bus_time in emulator.log")
    detail = (f"sim_time: plant {span[0]:.2f}..{span[1]:.2f} s ({len(p_sim)} steps), gateway "
              f"{g_span[0]:.2f}..{g_span[1]:.2f} s ({len(g_sim)} ticks); origins (bus - sim) agree within "
              f"{gap_s * 1e3:.1f} ms (plant spread {1e3 * (p_origin.max() - p_origin.min()):.1f} ms); "
              f"bus_time = CAN log time for {len(g_bus) - g_miss}/{len(g_bus)} ticks and "
              f"{len(p_bus) - p_miss}/{len(p_bus)} steps")
    return Check("timeline", "fail", "; ".join(problems) + f" [{detail}]") if problems else Check("timeline", "pass", detail)


def check_cadence(run: Run, store: Any) -> Check:
    from dashboards.readback import read_scalars

    gw_ticks = [f.t_ns for f in own(run.gateway_log, frozenset({IDS["EMS_ApuDemand"]}))][:-1]  # not the final safe one
    emu_steps = [f.t_ns for f in own(run.emulator_log, frozenset({IDS["SIM_Step"]}))]
    g, e = cadence_figures(gw_ticks), cadence_figures(emu_steps)
    _, lags = read_scalars(store, "/gateway/status/tick_lag_s")
    problems = [f"{who} median interval {f['median_ms']:.2f} ms" for who, f in (("gateway", g), ("emulator", e))
                if not abs(f["median_ms"] - PERIOD_MS) <= CADENCE_MEDIAN_TOLERANCE_MS]
    late = re.findall(r"late steps (\d+)", run.emulator_out)  # caught up after missed deadlines

    def fmt(who: str, f: dict[str, float]) -> str:
        return (f"{who} {int(f['n'])} ticks, interval median {f['median_ms']:.2f} ms, |jitter| p50 "
                f"{f['jitter_p50_ms']:.2f} / p99 {f['jitter_p99_ms']:.2f} / max {f['jitter_max_ms']:.1f} ms")

    detail = (f"{fmt('gateway', g)}; {fmt('emulator', e)}; gateway tick lag p50 {1e3 * pct(lags, 0.5):.2f} "
              f"p99 {1e3 * pct(lags, 0.99):.2f} max {1e3 * float(np.max(lags)) if len(lags) else math.nan:.1f} ms"
              + (f"; emulator caught up {late[-1]} late steps" if late else ""))
    return Check("cadence", "fail", "; ".join(problems) + f" [{detail}]") if problems else Check("cadence", "pass", detail)


def stalls(times_ns: Sequence[int], limit_ns: int) -> list[tuple[int, int]]:
    """The gaps (start, end) between consecutive timestamps longer than ``limit_ns``."""
    return [(a, b) for a, b in zip(times_ns, times_ns[1:], strict=False) if b - a > limit_ns]


def explained(t_ns: int, gaps: Sequence[tuple[int, int]], after_ns: int) -> bool:
    """``t_ns`` lies in a gap or within ``after_ns`` of its end (the recovery that follows)."""
    return any(a <= t_ns <= b + after_ns for a, b in gaps)


def run_stalls(run: Run) -> list[tuple[int, int]]:
    """Gaps longer than the freshness timeout in the gateway's received essential inputs or in
    its own EMS_Status ticks (bus time ns, sorted): where a loaded machine stalled a process."""
    gaps = [g for m in ESSENTIAL_INPUTS for g in stalls(
        [f.t_ns for f in received(run.gateway_log) if f.arbitration_id == IDS[m]], FRESHNESS_TIMEOUT_NS)]
    gaps += stalls([f.t_ns for f in own(run.gateway_log, frozenset({IDS["EMS_Status"]}))], FRESHNESS_TIMEOUT_NS)
    return sorted(gaps)


def steps_before(run: Run, t_ns: int) -> int | None:
    """The last SIM_Step number the gateway received before ``t_ns`` (None: none)."""
    last = None
    for f in received(run.gateway_log):
        if f.arbitration_id == IDS["SIM_Step"] and f.t_ns < t_ns:
            d = CODEC.decode(f.arbitration_id, f.data)
            if d.ok:
                last = int(d.fields["step_number"])
    return last


def check_no_fault_after_start(run: Run) -> Check:
    """No fault after start-up, except the reaction to inputs that really were late.

    On a loaded machine a process may not run for longer than the freshness timeout; the
    gateway must then fault (that is its job) and recover within the mode machine's
    recovery time once fresh frames come back. So a fault tick passes only inside such a
    measured stall (a gap in the gateway's received essential inputs, or in its own ticks,
    longer than the freshness timeout) or within :data:`RECOVERY_ALLOWANCE_NS` after it;
    any other fault tick fails, and the stalls are reported.
    """
    status = [(f.t_ns, CODEC.decode(f.arbitration_id, f.data)) for f in own(run.gateway_log, frozenset({IDS["EMS_Status"]}))]
    status = [(t, d) for t, d in status if d.ok]
    inputs = [f.t_ns for f in received(run.gateway_log) if f.arbitration_id == IDS["BMS_PackStatus"]]
    if not status or not inputs:
        return Check("no_fault_after_start", "fail", f"{len(status)} EMS_Status frames, {len(inputs)} BMS frames received")
    start = next((t for t, d in status if int(d.fields["ems_mode"]) in (MODE_CD, MODE_CS)), None)
    if start is None:
        return Check("no_fault_after_start", "fail", "the gateway never left start-up")
    end = inputs[-1]  # the plant's last frame reached the gateway: after it the inputs go stale
    window = [(t, d) for t, d in status if start <= t <= end and not int(d.fields["fault_bits"]) & SHUTDOWN_BIT]
    latched0 = int(window[0][1].fields["fault_bits"]) >> 8 if window else 0
    bad = [(t, d) for t, d in window if int(d.fields["fault_bits"]) & 0xFF
           or int(d.fields["ems_mode"]) not in (MODE_CD, MODE_CS)]
    gaps = [g for g in run_stalls(run) if g[1] >= start]
    unexplained = [(t, d) for t, d in bad if not explained(t, gaps, RECOVERY_ALLOWANCE_NS)]
    # the latched (sticky) byte may only grow at a tick inside a stall or its recovery
    latched = [int(d.fields["fault_bits"]) >> 8 for _, d in window]
    unexplained += [window[i] for i in range(len(window))
                    if latched[i] != (latched[i - 1] if i else latched0)
                    and not explained(window[i][0], gaps, RECOVERY_ALLOWANCE_NS) and window[i] not in unexplained]
    first_input = inputs[0]
    longest = max((b - a for a, b in gaps), default=0)
    detail = (f"start-up {1e-9 * (start - first_input):.2f} s after the plant's first frame (grace: start-up "
              f"mode only); {len(window)} ticks over {1e-9 * (end - start):.1f} s to the plant's last frame; "
              f"{len(gaps)} stalls > {FRESHNESS_TIMEOUT_NS / 1e6:.0f} ms (longest {longest / 1e6:.0f} ms), "
              f"{len(bad) - len([b for b in bad if b in unexplained])} fault ticks inside them or their recovery")
    if unexplained:
        t, d = min(unexplained, key=lambda x: x[0])
        return Check("no_fault_after_start", "fail", f"{len(unexplained)} ticks with a fault outside any stall, first "
                     f"{1e-9 * (t - start):.1f} s after start: mode {int(d.fields['ems_mode'])} bits "
                     f"{int(d.fields['fault_bits']):#06x} [{detail}]")
    return Check("no_fault_after_start", "pass", detail)


def check_hil_vs_sil(run: Run, store: Any) -> Check:
    from gateway.ems.config import make_ems_config
    from gateway.simulator.simulate import run_simulation
    from plant_emulator.cycles import load_cycle
    from vehicle.params import load_plant_params

    _, _, steps = series(store, "/plant/status/step")
    _, _, soc = series(store, "/plant/soc/soc_frac")
    _, _, fuel = series(store, "/plant/fuel/fuel_used_kg")
    n = min(len(steps), len(soc), len(fuel))
    if n < 20:
        return Check("hil_vs_sil", "fail", f"only {n} plant rows in the recording")
    by_step = {int(k): (float(s), float(f)) for k, s, f in zip(steps[:n], soc[:n], fuel[:n], strict=True)}
    last = max(by_step)
    # After a stall (a loaded machine; the gateway faults, as it must) the closed loop has
    # legitimately left the simulation's path: compare up to the step before the first one.
    cut = ""
    gaps = run_stalls(run)
    if gaps:
        before = steps_before(run, gaps[0][0])
        if before is None or before < MIN_COMPARED_STEPS:
            return Check("hil_vs_sil", "fail", f"a stall of {(gaps[0][1] - gaps[0][0]) / 1e6:.0f} ms at plant "
                         f"step {before}: fewer than {MIN_COMPARED_STEPS} steps before it to compare")
        cut = f"; compared up to step {before}, before the first stall ({len(gaps)} stalls)"
        last = min(last, before)
        by_step = {k: v for k, v in by_step.items() if k <= last}
    cycle, soc0 = run.info["cycle"], float(run.info["soc_start"])
    sil = run_simulation(load_cycle(cycle), load_plant_params(), make_ems_config(), "cs", soc_start_frac=soc0,
                         max_steps=last).trace
    d_soc: list[float] = []
    d_fuel: list[float] = []
    for j, (s_soc, s_fuel) in enumerate(zip(sil["soc_frac"], sil["fuel_used_kg"], strict=True), start=1):
        got = by_step.get(10 * j)  # trace row j: the state after 10 j steps
        if got is not None:
            d_soc.append(abs(got[0] - float(s_soc)))
            d_fuel.append(abs(got[1] - float(s_fuel)))
    if len(d_soc) < 0.9 * (last // 10):
        return Check("hil_vs_sil", "fail", f"only {len(d_soc)} of {last // 10} whole seconds in the recording")
    lockstep = lockstep_deviation(cycle, soc0, by_step)
    ms, mf = max(d_soc), max(d_fuel)
    end_soc, end_fuel = by_step[last]
    detail = (f"{cycle} from SoC {soc0}, {last} steps ({last / 10:.0f} s), {len(d_soc)} whole seconds: max |dSoC| "
              f"{ms:.2e} (<= {RT_SOC_TOLERANCE_FRAC:.0e}), max |dfuel| {1e3 * mf:.3f} g (<= "
              f"{1e3 * RT_FUEL_TOLERANCE_KG:.1f} g); end SoC {end_soc:.5f}, fuel {1e3 * end_fuel:.2f} g; {lockstep}{cut}")
    ok = ms <= RT_SOC_TOLERANCE_FRAC and mf <= RT_FUEL_TOLERANCE_KG
    return Check("hil_vs_sil", "pass" if ok else "fail", detail)


def check_replay(run: Run) -> Check:
    from gateway.core import GatewayCore
    from gateway.ems.config import make_ems_config
    from gateway.replay import replay
    from vehicle.params import load_plant_params

    core = GatewayCore(CODEC, make_ems_config(), load_plant_params())
    result = replay(iter(run.gateway_log), core)
    m = re.search(r"gateway: (\d+) ticks", run.gateway_out)
    ticks = int(m.group(1)) if m else -1
    problems = []
    if not result.own_ticks:
        problems.append("the log holds no Tx frames of the gateway")
    if result.frames_differing or result.frames_compared != 2 * ticks:
        problems.append(f"{result.frames_differing} of {result.frames_compared} frames differ "
                        f"(live run: {ticks} ticks)")
    if result.max_demand_difference_w != 0.0 or len(result.rows) != ticks:
        problems.append(f"{len(result.rows)} ticks replayed, max |demand difference| "
                        f"{result.max_demand_difference_w:.1f} W")
    detail = (f"{result.frames} frames, {len(result.rows)} ticks ({result.timing}, at the gateway's own ticks): "
              f"{result.frames_compared - result.frames_differing}/{result.frames_compared} frames identical, "
              f"max |replayed - recorded demand| {result.max_demand_difference_w:.1f} W")
    return Check("replay", "fail", "; ".join(problems) + f" [{detail}]") if problems else Check("replay", "pass", detail)


def check_screenshot(run: Run) -> Check:
    import glob

    if not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"):
        status = "fail" if run.info.get("require_screenshot") else "skip"
        return Check("screenshot", status, "no Mesa lavapipe (apt-get install mesa-vulkan-drivers)")
    from PIL import Image

    from dashboards.screenshot import screenshot

    png = run.rrd.with_suffix(".png")
    screenshot(run.rrd, png)
    extents = overview_extents(np.asarray(Image.open(png).convert("RGB")))
    thin = {k: round(v, 2) for k, v in extents.items() if v < MIN_TRACE_EXTENT}
    detail = f"{png.name}: traces span " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in extents.items()) + \
        f" of the plot width (>= {100 * MIN_TRACE_EXTENT:.0f} %)"
    return Check("screenshot", "fail" if thin else "pass", detail)


CHECKS: tuple[tuple[str, Callable[..., Check], bool], ...] = (
    ("processes", check_processes, False), ("logs", check_logs, False), ("timeline", check_timeline, True),
    ("cadence", check_cadence, True), ("no_fault_after_start", check_no_fault_after_start, False),
    ("hil_vs_sil", check_hil_vs_sil, True), ("replay", check_replay, False), ("screenshot", check_screenshot, False),
)


def run_checks(out: Path, prefix: str = "") -> list[Check]:
    import warnings

    warnings.filterwarnings("ignore", module="rerun")
    try:
        run = load_run(out, prefix)
    except Exception as exc:
        return [Check("load", "fail", f"{type(exc).__name__}: {exc}")]
    store = None
    if run.rrd.is_file():
        proc = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(run.rrd)],
                              capture_output=True, text=True, timeout=120)
        if proc.returncode == 0:
            from dashboards.readback import load_store

            store = load_store(run.rrd)
    checks: list[Check] = []
    for name, fn, needs_store in CHECKS:
        if needs_store and store is None:
            checks.append(Check(name, "fail", f"{run.rrd.name} missing or fails rerun rrd verify"))
            continue
        try:
            checks.append(fn(run, store) if needs_store else fn(run))
        except Exception as exc:  # a check that crashes is a failed check, not a crashed judge
            checks.append(Check(name, "fail", f"{type(exc).__name__}: {exc}"))
    return checks


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: rt_checks.py OUT_DIR", file=sys.stderr)
        return 2
    out = Path(args[0])
    checks = run_checks(out)
    (out / "rt_checks.json").write_text(json.dumps([asdict(c) for c in checks], indent=1) + "\n")
    for c in checks:
        print(f"{c.status.upper():4} {c.name}: {c.detail}")
    counts = {s: sum(1 for c in checks if c.status == s) for s in ("pass", "fail", "skip")}
    print(f"rt-lane: {counts['pass']} passed, {counts['fail']} failed" + (f", {counts['skip']} skipped" if counts["skip"] else ""))
    return 1 if counts["fail"] else 0


if __name__ == "__main__":
    sys.exit(main())
