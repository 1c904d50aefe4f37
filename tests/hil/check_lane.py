"""Judge a vcan-lane run on the host: read what ``guest_lane.sh`` left in OUT_DIR, check it.

    check_lane.py OUT_DIR          prints one line per check, writes OUT_DIR/checks.json,
                                   ends with "N passed, N failed[, N skipped]"; exit 1 on a fail

Checks (issue 6), each from files, never from the guest's word alone:

- ``harness``: the guest wrote ``status: done``; vcan came up; can-utils round trip; with
  ``--probe`` also python-can socketcan (``bus_probe.json``: every frame, in order).
- ``candump_decodes``: every line of ``candump.log`` (``candump -L``) parses, no drop
  reports, every frame decodes with cantools against ``dbc/lotus_414e.dbc`` and passes our
  codec's CRC and length checks.
- ``demand_10hz``: lock-step means one EMS_ApuDemand per SIM_Step of SIM_StepPeriodMs =
  100 ms (10 Hz of simulated time); every demand's CRC is good and its alive counter steps
  +1 mod 16 within each phase (the link flap may break the sequence once).
- ``counters``: the same counter rule for every other message on the bus.
- ``bus_equals_lockstep``: every frame before the flap, per sender, byte for byte the frame
  the in-process lock-step (``gateway.app.lockstep``: same cores, no bus) produces.
- ``hil_vs_sil``: SoC and fuel after ``LANE_STEPS_A`` steps match ``run_simulation`` on the
  same cycle and start SoC within :data:`SOC_TOLERANCE_FRAC` and :data:`FUEL_TOLERANCE_KG`.
  The HIL state is the emulator's exact state when the bus run is bit-identical to the
  lock-step (the .rrd's plant truth, if any, must equal it), else the .rrd's plant truth,
  else the quantised BMS/APU frames.
- ``rrd``: ``rerun rrd verify`` passes and the recording holds the plant and gateway
  streams over the driven steps.
- ``sigterm_safe_frame``: after SIGTERM the gateway exits 0 and its last EMS_ApuDemand
  (sent after the signal) has EMS_ApuEnable = 0 and EMS_ApuPowerDemand = 0.
- ``reconnect``: the gateway survives vcan0 going down and up (it exits only after the
  SIGTERM); after the link is up again at least ``LANE_STEPS_B`` valid demand frames answer
  SIM_Step frames whose numbers keep increasing, and the emulator steps at lock-step pace
  again (it took the demand) with few sync timeouts in its exit summary.

- ``rt_*``: the real-time phase (``LANE_RT_DURATION_S`` s without ``--sync``): ``rt_start``
  (``rt_startup.py``: the plant's step 0 follows the gateway's first demand within 10 s;
  each process's start-up in the guest reported), then the udp_multicast lane's
  ``rt_checks.py``: shared timeline, cadence, logs, no fault after start-up, HIL vs SIL in
  real time, replay of the gateway's own log, dashboard screenshot.

Parsing and references live in ``lane_data.py``, the bus checks in ``bus_checks.py``; all
pure (files in, :class:`Check` out) and unit-tested in ``test_check_lane.py`` without CAN.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bus_checks import (  # noqa: F401  (re-exported for the tests)
    MAX_SYNC_TIMEOUTS,
    check_bus_equals_lockstep,
    check_counters,
    check_decodes,
    check_demand_rate,
    check_reconnect,
    check_sigterm,
)
from lane_data import (  # noqa: F401  (re-exported for the tests)
    COUNTER_MODULO,
    DBC_PATH,
    DEMAND_ID,
    EMULATOR_IDS,
    GATEWAY_IDS,
    REPO,
    SIM_STEP_ID,
    STATUS_ID,
    STEP_PERIOD_MS,
    Check,
    Frame,
    Reference,
    counter_breaks,
    demands_per_step,
    emulator_summary,
    event_time,
    first_difference,
    hil_values_from_frames,
    hil_values_from_rrd,
    parse_candump,
    parse_events,
    pure_lockstep,
    read_env,
    read_rc,
    run_sil,
    split_phases,
    sync_timeout_s,
)

# HIL-vs-SIL tolerance: the project's stated one (docs/HIL.md, tests/test_hil_bus.py): the
# bus quantises what the gateway's EMS sees (dbc/README.md), which moves the SoC by at most
# 2 LSB and the fuel by at most ~two ticks of full-power APU fuel.
SOC_TOLERANCE_FRAC = 1e-4
FUEL_TOLERANCE_KG = 0.5e-3


# --- checks -----------------------------------------------------------------------------

def check_harness(out: Path, env: Mapping[str, str], events: Sequence[tuple[float, str]]) -> Check:
    status_file = out / "status"
    status = status_file.read_text().strip() if status_file.is_file() else "(no status file)"
    texts = [text for _, text in events]
    problems = []
    if status != "done":
        problems.append(f"guest status {status!r}")
    if not any(t.startswith("setup:") for t in texts):
        problems.append("vcan setup never finished")
    if not any(t.startswith("preflight:") for t in texts):
        problems.append("can-utils preflight did not pass")
    probe = ""
    if env.get("LANE_PROBE") == "1":
        path = out / "bus_probe.json"
        if not path.is_file():
            problems.append("bus_probe.json missing")
        else:
            result = json.loads(path.read_text())
            probe = (f"; python-can socketcan {result['received']}/{result['frames']} frames in order="
                     f"{result['in_order']}, rcvbuf {result['rcvbuf_bytes']} B, {result['elapsed_s']} s")
            if result["received"] != result["frames"] or not result["in_order"]:
                problems.append("python-can probe lost or reordered frames")
    if problems:
        return Check("harness", "fail", "; ".join(problems))
    setup = next((t for t in texts if t.startswith("setup:")), "")
    pre = next((t for t in texts if t.startswith("preflight:")), "")
    return Check("harness", "pass", f"{env.get('LANE_MODE', '?')}: {setup}; {pre}{probe}")


def compare_hil_sil(hil: Mapping[str, float], sil: Mapping[str, float],
                    quantised: bool) -> tuple[bool, str]:
    """Pure comparison; ``quantised`` widens by the DBC's half-LSB (0.005 %, 0.025 L)."""
    soc_tol = SOC_TOLERANCE_FRAC + (0.5e-4 if quantised else 0.0)
    d_soc = abs(hil["soc_frac"] - sil["soc_frac"])
    fuel_tol = FUEL_TOLERANCE_KG
    if quantised:
        fuel_tol += 0.025 * sil["fuel_density_kg_per_l"]
    d_fuel = abs(hil["fuel_kg"] - sil["fuel_kg"])
    ok = d_soc <= soc_tol and d_fuel <= fuel_tol
    detail = (f"SoC HIL {hil['soc_frac']:.5f} vs SIL {sil['soc_frac']:.5f} (|d| {d_soc:.2e} <= {soc_tol:.1e}?); "
              f"fuel HIL {1000 * hil['fuel_kg']:.2f} g vs SIL {1000 * sil['fuel_kg']:.2f} g "
              f"(|d| {1000 * d_fuel:.2f} g <= {1000 * fuel_tol:.2f} g?)")
    return ok, detail


def check_hil_vs_sil(out: Path, env: Mapping[str, str], phase_a: Sequence[Frame], codec: Any,
                     reference: Reference | None, exact: bool) -> Check:
    """Plant state after ``LANE_STEPS_A`` steps against ``run_simulation`` for as many steps.

    The HIL state is the pure lock-step's when the bus run matched it frame for frame
    (``exact``: the processes' deterministic cores saw the same inputs, so they hold the
    same state); the .rrd's plant truth when telemetry reached it (cross-checked against
    that); else the quantised BMS_SoC / APU_FuelLevel frames (0.01 %, 0.05 L LSB).
    """
    steps = int(env.get("LANE_STEPS_A", "0"))
    sil = run_sil(env, steps)
    notes = []
    rrd_values = None
    rrd = out / "run.rrd"
    if rrd.is_file():
        try:
            rrd_values = hil_values_from_rrd(rrd, steps)
        except Exception as exc:  # noted; the other sources still decide
            notes.append(f"rrd unreadable: {type(exc).__name__}")
    if rrd_values is not None and any(math.isnan(v) for v in rrd_values.values()):
        rrd_values = None
    if exact and reference is not None:
        hil = {"soc_frac": reference.soc_frac[steps - 1], "fuel_kg": reference.fuel_kg[steps - 1]}
        source, quantised = "emulator state (bus run identical to the pure lock-step)", False
        if rrd_values is not None:
            # the plant truth stamped N * dt is the state after N steps, or one step either
            # side depending on the publisher's convention; it must be one of them exactly
            offsets = [d for d in (0, -1, 1) if 0 <= steps - 1 + d < len(reference.soc_frac)
                       and abs(rrd_values["soc_frac"] - reference.soc_frac[steps - 1 + d]) <= 1e-12
                       and abs(rrd_values["fuel_kg"] - reference.fuel_kg[steps - 1 + d]) <= 1e-12]
            if not offsets:
                return Check("hil_vs_sil", "fail", f"rrd plant truth {rrd_values} is not the emulator's state "
                             f"{hil} at step {steps} (nor one step either side)")
            notes.append("rrd plant truth agrees" + (f" (stamped {offsets[0]:+d} step)" if offsets[0] else ""))
        else:
            notes.append("no plant truth in the rrd")
    elif rrd_values is not None:
        hil, source, quantised = rrd_values, "rrd plant truth", False
    else:
        frames = hil_values_from_frames(phase_a, codec, steps)
        if frames is None:
            return Check("hil_vs_sil", "fail", f"no plant state at step {steps} in rrd or candump")
        hil = {"soc_frac": frames["soc_frac"],
               "fuel_kg": (sil["tank_l"] - frames["fuel_level_l"]) * sil["fuel_density_kg_per_l"]}
        source, quantised = "bus frames (quantised)", True
    ok, detail = compare_hil_sil(hil, sil, quantised=quantised)
    extra = f" ({'; '.join(notes)})" if notes else ""
    detail = (f"{env.get('LANE_CYCLE')} from SoC {env.get('LANE_SOC_START')}, {steps} steps, "
              f"{source}: {detail}{extra}")
    return Check("hil_vs_sil", "pass" if ok else "fail", detail)


def check_rrd(out: Path, env: Mapping[str, str], rerun_cli: Path) -> Check:
    rrd = out / "run.rrd"
    if not rrd.is_file():
        log = out / "recorder.log"
        last = log.read_text(errors="replace").strip().splitlines()[-1:] if log.is_file() else []
        wired = [w for w in ("GATEWAY", "EMULATOR") if "--connect" in env.get(f"LANE_{w}_ARGS", "")]
        why = "" if len(wired) == 2 else (
            "; hil gateway/emulator have no --connect option, so they publish no telemetry"
            if not wired else f"; only {wired[0].lower()} has zenoh options")
        return Check("rrd", "fail", f"run.rrd not written (recorder: {last[0] if last else 'no log'}){why}")
    proc = subprocess.run([str(rerun_cli), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                          timeout=120)
    (out / "rrd_verify.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        return Check("rrd", "fail", f"rerun rrd verify exit {proc.returncode}: {proc.stderr.strip()[-200:]}")
    from dashboards.readback import load_store, read_scalars

    store = load_store(rrd)
    steps = int(env.get("LANE_STEPS_A", "0"))
    problems = []
    spans = []
    for path in ("/plant/soc/soc_frac", "/gateway/power/apu_demand_w"):
        times, values = read_scalars(store, path)
        if not len(values):
            problems.append(f"{path} empty")
            continue
        spans.append(f"{path} {len(values)} rows to {times.max() / 1e9:.1f} s")
        if times.max() < (steps - 1) * 0.1e9 or len(values) < 0.95 * steps:
            problems.append(f"{path}: {len(values)} rows up to {times.max() / 1e9:.1f} s, run had {steps} steps")
    from dashboards.readback import read_documents

    configs = [p for p in ("/config/gateway", "/config/emulator") if read_documents(store, p)]
    spans.append(f"config documents: {', '.join(configs) or 'none'}")
    size = f"{rrd.stat().st_size / 1e6:.1f} MB"
    if problems:
        return Check("rrd", "fail", f"verify ok, {size}; " + "; ".join(problems))
    return Check("rrd", "pass", f"rerun rrd verify ok, {size}; " + "; ".join(spans))


def not_run(names: Sequence[str], reason: str, status: str) -> list[Check]:
    return [Check(n, status, f"not run: {reason}") for n in names]


LANE_CHECKS = ("candump_decodes", "demand_10hz", "counters", "bus_equals_lockstep", "hil_vs_sil", "rrd", "sigterm_safe_frame",
               "reconnect")


def run_checks(out: Path) -> list[Check]:
    env = read_env(out / "lane.env")
    events_path = out / "events.log"
    events = parse_events(events_path.read_text().splitlines()) if events_path.is_file() else []
    checks = [check_harness(out, env, events)]
    if env.get("LANE_RUN") != "1":
        probe_only = env.get("LANE_PROBE") == "1" and "--probe" in env.get("LANE_NOT_RUN_REASON", "")
        checks += not_run(LANE_CHECKS, env.get("LANE_NOT_RUN_REASON", "lane not run"),
                          "skip" if probe_only else "fail")
        return checks
    import cantools

    from dbc.codec import load_codec

    db = cantools.database.load_file(DBC_PATH, strict=True)
    codec = load_codec(DBC_PATH)
    dump = out / "candump.log"
    frames, bad = parse_candump(dump.read_text().splitlines()) if dump.is_file() else ([], [])
    t_down, t_up = event_time(events, "link_down"), event_time(events, "link_up")
    phase_a, phase_b = split_phases(frames, t_down, t_up)
    rerun_cli = Path(env.get("LANE_PY", sys.executable)).parent / "rerun"
    n_a = int(env.get("LANE_STEPS_A", "0"))
    n_steps_seen = sum(1 for f in phase_a if f.can_id == SIM_STEP_ID)
    reference = pure_lockstep(env, max(n_steps_seen, n_a) + 1) if n_a else None
    exact = reference is not None and check_bus_equals_lockstep(phase_a, reference, n_a).status == "pass"
    steps: tuple[tuple[str, Any], ...] = (
        ("candump_decodes", lambda: check_decodes(frames, bad, db, codec)),
        ("demand_10hz", lambda: check_demand_rate(phase_a, phase_b, codec)),
        ("counters", lambda: check_counters([phase_a, phase_b], codec)),
        ("bus_equals_lockstep", lambda: check_bus_equals_lockstep(phase_a, reference, n_a)  # type: ignore[arg-type]
         if reference is not None else Check("bus_equals_lockstep", "fail", "LANE_STEPS_A unset")),
        ("hil_vs_sil", lambda: check_hil_vs_sil(out, env, phase_a, codec, reference, exact)),
        ("rrd", lambda: check_rrd(out, env, rerun_cli)),
        ("sigterm_safe_frame", lambda: check_sigterm(out, frames, events, codec)),
        ("reconnect", lambda: check_reconnect(phase_b, events, env, codec, emulator_summary(out))),
    )
    for name, fn in steps:
        try:
            checks.append(fn())
        except Exception as exc:  # a check that crashes is a failed check, not a crashed judge
            checks.append(Check(name, "fail", f"{type(exc).__name__}: {exc}"))
    return checks + realtime_checks(out, env)


def realtime_checks(out: Path, env: Mapping[str, str]) -> list[Check]:
    """The real-time phase (LANE_RT_DURATION_S > 0): the udp_multicast lane's checks
    (rt_checks.py) on rt_gateway.log, rt_emulator.log and rt_run.rrd, each named rt_<check>."""
    if env.get("LANE_RT_DURATION_S", "0") in ("", "0"):
        return []
    if not (out / "rt_lane.json").is_file():
        return [Check("rt_lane", "fail", "the real-time phase left no rt_lane.json (see events.log)")]
    import rt_checks
    from rt_startup import check_rt_start

    try:
        start = check_rt_start(out)
    except Exception as exc:  # a check that crashes is a failed check, not a crashed judge
        start = Check("rt_start", "fail", f"{type(exc).__name__}: {exc}")
    return [Check(start.name, start.status, start.detail)] + \
        [Check(f"rt_{c.name}", c.status, c.detail) for c in rt_checks.run_checks(out, prefix="rt_")]


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: check_lane.py OUT_DIR", file=sys.stderr)
        return 2
    out = Path(args[0])
    warnings.filterwarnings("ignore", module="rerun")  # e.g. "no footer": the rrd check says it
    checks = run_checks(out)
    (out / "checks.json").write_text(json.dumps([asdict(c) for c in checks], indent=1) + "\n")
    for c in checks:
        print(f"{c.status.upper():4} {c.name}: {c.detail}")
    counts = {s: sum(1 for c in checks if c.status == s) for s in ("pass", "fail", "skip")}
    tail = f", {counts['skip']} skipped" if counts["skip"] else ""
    print(f"vcan-lane: {counts['pass']} passed, {counts['fail']} failed{tail}")
    return 1 if counts["fail"] else 0


if __name__ == "__main__":
    sys.exit(main())
