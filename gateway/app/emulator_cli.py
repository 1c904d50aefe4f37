"""``hil emulator``: play the 414E plant on a CAN bus, real time or lock-step, with fault injection.

Light at import (argparse only); the handler imports the rest.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from gateway.app.gateway_cli import add_bus_arguments, add_common, add_rig
from gateway.app.telemetry_wiring import add_telemetry_arguments

EXIT_NO_GATEWAY = 3  # --sync and not one step answered

FAULT_HELP = (
    "inject a fault; SPEC = KIND[:TARGET][@START_S[-END_S]] in simulated seconds, KIND one of "
    "drop:MSG, freeze-counter:MSG, corrupt-crc:MSG, stick:MSG.FIELD=VALUE, "
    "out-of-range:MSG.FIELD=VALUE, error-burst:N, bus-off; e.g. drop:BMS_PackStatus@60-61, "
    "stick:BMS_PackStatus.pack_voltage_v=300@60-70 (repeatable; docs/FAULTS.md)"
)


MAX_DURATION_S = 1.0e8  # about 3 years of simulated driving: finite, and no overflow in steps


def register(sub: Any) -> None:
    p = sub.add_parser("emulator", help="play the plant model on a CAN bus",
                       description="Send BMS, APU and VCU frames at their DBC periods from the plant "
                       "model driven along a cycle; obey EMS_ApuDemand (stale or invalid demand: the APU "
                       "ramps down). SIGTERM/SIGINT stop it (exit 0). With --sync, exit 3 when no step "
                       "was answered by a gateway.")
    add_bus_arguments(p)
    add_common(p, strategy=False)
    add_rig(p)
    add_telemetry_arguments(p)
    p.add_argument("--cycle", default="nedc", help="nedc, artemis, wltc or a CSV file (time_s,speed_kmh)")
    p.add_argument("--soc-start", type=float, default=0.41, help="initial SoC fraction (default 0.41)")
    p.add_argument("--sync", action="store_true", help="lock-step: send SIM_Step, wait for the demand")
    p.add_argument("--sync-timeout-s", type=float, default=1.0,
                   help="lock-step: wall seconds to wait for the demand (default 1); a step whose "
                   "demand does not come in time is a sync timeout (the plant keeps its last valid demand)")
    p.add_argument("--await-gateway-s", type=float, default=0.0, metavar="S",
                   help="real time: start the cycle only once a gateway is heard (its first "
                   "EMS_ApuDemand), waiting at most S wall seconds; none by then: exit 3 "
                   "(default 0: start at once)")
    p.add_argument("--duration-s", type=float, default=None, help="simulated seconds (default: until stopped)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC", help=FAULT_HELP)
    p.add_argument("--log", default=None, metavar="FILE", help="record the bus to FILE (.blf, .asc, .log, .trc, .csv or .mf4)")
    p.set_defaults(func=run, long_running=True)


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from gateway.app.gateway_cli import (
        StartupError,
        bus_ports_ids,
        freeze_heap,
        load_common,
        make_publisher,
    )
    from gateway.app.telemetry_wiring import StatusBox
    from gateway.service import stop_on_signals
    from plant_emulator.core import EmulatorCore
    from plant_emulator.cycles import load_cycle, resample_speed_mps
    from plant_emulator.faults import parse_faults
    from plant_emulator.runner import EmulatorRunner
    from runtime.bus import BusPort, settings_from_args
    from runtime.clock import MonotonicClock

    if not 0.0 < args.soc_start <= 1.0:
        raise StartupError(f"--soc-start {args.soc_start}: must be in (0, 1]")
    if args.duration_s is not None and not 0 < args.duration_s <= MAX_DURATION_S:
        raise StartupError(f"--duration-s {args.duration_s}: must be in (0, {MAX_DURATION_S:g}] s")
    if not args.sync_timeout_s > 0:
        raise StartupError(f"--sync-timeout-s {args.sync_timeout_s}: must be > 0")
    if not 0 <= args.await_gateway_s <= 86_400:
        raise StartupError(f"--await-gateway-s {args.await_gateway_s}: must be in [0, 86400] s")
    codec, config = load_common(args)
    plant, ems = config.plant, config.ems
    faults = parse_faults(args.fault, codec, ems.dt_s)
    profile = resample_speed_mps(load_cycle(args.cycle), ems.dt_s)
    clock = MonotonicClock()
    status = StatusBox("emulator")
    publisher = make_publisher(config.telemetry, "emulator", status)
    try:
        core = EmulatorCore(codec, plant, profile, soc_start_frac=args.soc_start, dt_s=ems.dt_s,
                            send_step_frame=True, faults=faults, publisher=publisher,
                            epoch_offset_ns=clock.epoch_offset_ns)
        settings = settings_from_args(args, fd=codec.is_fd)
        port = BusPort(settings, clock, **bus_ports_ids(codec, "emulator"), log_path=args.log, name="emulator")
        runner = EmulatorRunner(core, port, clock, sync=args.sync, sync_timeout_s=args.sync_timeout_s,
                                await_gateway_s=0.0 if args.sync else args.await_gateway_s)
        status.source = lambda: {"step": core.step, "sim_time_s": core.sim_time_s, "sync": args.sync}
        max_steps = round(args.duration_s / ems.dt_s) if args.duration_s is not None else None
        with port, stop_on_signals(runner.request_stop):
            core.publish_config(clock.now_ns(), rig=config.telemetry.rig, cycle=args.cycle, bus=port.describe(),
                                telemetry=asdict(config.telemetry),
                                sync=args.sync, bus_map=codec.bus_map.source)
            freeze_heap()
            s = runner.run(max_steps)
    finally:
        publisher.close()
    line = (f"emulator: {s['steps']} steps ({s['sim_time_s']:.1f} s), fuel {s['fuel_used_kg']:.3f} kg, "
            f"SoC {s['soc_end_frac']:.4f} (band {s['soc_min_frac']:.4f}..{s['soc_max_frac']:.4f}), "
            f"frames sent {s['frames_sent']}, demand frames {s['demand_frames']}")
    if args.sync:  # the vcan lane reads "demand frames N, sync timeouts N" (tests/hil/lane_data.py)
        line += (f", sync timeouts {s['sync_timeouts']} (steps whose EMS_ApuDemand did not come within "
                 f"{args.sync_timeout_s:g} s; the plant kept its last valid demand, 0 W once stale)")
    line += f", late steps {s['late_steps']}"
    print(line)
    if s["gateway_wait_timed_out"]:
        print(f"error: real time: no gateway heard within --await-gateway-s {args.await_gateway_s:g} s "
              "(no EMS_ApuDemand on the bus); the plant did not start", file=sys.stderr)
        return EXIT_NO_GATEWAY
    if args.sync and s["steps"] and not s["answered_steps"]:
        print(f"error: lock-step: none of the {s['steps']} steps was answered by a gateway; start "
              "`hil gateway --sync` on the same bus first", file=sys.stderr)
        return EXIT_NO_GATEWAY
    return 0
