"""``hil gateway``, ``hil replay`` and ``hil demo``: the gateway service from the command line.

Light at import (argparse only); the handlers import the rest. Expected failures (bad DBC,
config, bus, log file) are ValueError/OSError subclasses whose message names the file,
frame or value; ``gateway/app/cli.py`` prints them as one ``error: ...`` line.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from gateway.app.telemetry_wiring import StatusBox, add_telemetry_arguments
from gateway.ems.strategies import DEFAULT_STRATEGY, ONLINE_STRATEGY_NAMES, strategy_help


class StartupError(ValueError):
    """Configuration or DBC problem found at start-up (one line)."""


def make_publisher(telemetry: Any, role: str, status: Any = None, commands: Any = None) -> Any:
    """Telemetry publisher for ``role`` ('gateway' or 'emulator') by the resolved ``[telemetry]``."""
    from gateway.app.telemetry_wiring import make_publisher as wired

    return wired(telemetry, role, status, commands)


def weight_inbox() -> Any:
    """The inbox of the rig's zenoh weight commands, checked against EmsConfig's ranges."""
    from gateway.ems.config import WEAR_WEIGHT_MAX_KG_PER_PCT, ZONE_WEIGHT_MAX
    from runtime.telemetry.commands import CommandInbox

    return CommandInbox({"wear_weight_kg_per_pct": (0.0, WEAR_WEIGHT_MAX_KG_PER_PCT),
                         "zone_weight": (0.0, ZONE_WEIGHT_MAX)})


def add_common(p: argparse.ArgumentParser, *, strategy: bool = True) -> None:
    from gateway.app.simulate_cli import add_vehicle_arguments

    p.add_argument("--dbc", action="append", default=None, metavar="FILE",
                   help="DBC file (repeatable: several files form one bus; default: the files the bus map "
                   "names, else dbc/lotus_414e.dbc)")
    p.add_argument("--bus-map", default=None, metavar="FILE",
                   help="bus map TOML: which message and signal of the DBC carries each field (docs/RIG.md; "
                   "default: our own DBC's map, or a [bus_map] table of a --config file)")
    add_vehicle_arguments(p)
    if strategy:
        p.add_argument("--strategy", default=None, choices=ONLINE_STRATEGY_NAMES,
                       help=strategy_help(online_only=True))


def add_rig(p: argparse.ArgumentParser) -> None:
    from runtime.telemetry.settings import default_rig

    # per user by default, so two people on one host do not see each other (docs/TELEMETRY.md);
    # None: not given, telemetry.rig from the settings (gateway/app/config.py) decides
    p.add_argument("--rig", default=None,
                   help="rig name, the telemetry key prefix hil/<rig>/; it also picks the default zenoh"
                   " port; the same as --set telemetry.rig=RIG (default $HIL_RIG or rig-<user>: "
                   + default_rig().replace("%", "%%") + ")")


def load_common(args: argparse.Namespace) -> tuple[Any, Any]:
    """(codec, settings) from --dbc, --bus-map and the settings flags (gateway/app/config.py);
    one-line errors."""
    from dbc.codec import DbcError, load_codec
    from gateway.app.config import from_args

    settings = from_args(args, strategy=getattr(args, "strategy", None))
    try:
        codec = load_codec(args.dbc or None, settings.bus_map)
    except DbcError as exc:
        raise StartupError(str(exc)) from None
    return codec, settings


def bus_ports_ids(codec: Any, role: str) -> dict[str, Any]:
    """BusPort id arguments of ``role``: what it receives and, for the gateway, its TX
    allow-list -- the mapped output messages and nothing else."""
    if role == "gateway":
        return {"receive_ids": [codec.frame_key(m) for m in codec.monitored],
                "send_ids": [codec.frame_key(m) for m in codec.output_messages]}
    return {"receive_ids": [codec.frame_key(m) for m in codec.demand_messages]}


def freeze_heap() -> None:
    """Move everything built at start-up out of the collector's reach: a full collection of
    the numba/numpy/cantools heap would otherwise cost milliseconds inside some tick."""
    import gc

    gc.collect()
    gc.freeze()


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus arguments (``runtime.bus_settings``); unset values come from can.rc,
    CAN_* or CAN_CONFIG."""
    from runtime.bus_settings import add_bus_arguments as add

    add(parser)


def register(sub: Any) -> None:
    p = sub.add_parser("gateway", help="run the EMS gateway on a CAN bus",
                       description="Read BMS/APU/VCU frames, run the EMS at 10 Hz, send APU demand "
                       "and EMS status. SIGTERM/SIGINT send a final safe demand and exit 0.")
    add_bus_arguments(p)
    add_common(p)
    add_rig(p)
    add_telemetry_arguments(p)
    p.add_argument("--sync", action="store_true", help="lock-step: tick on the emulator's SIM_Step frame")
    p.add_argument("--log", default=None, metavar="FILE", help="record the bus to FILE (.blf, .asc, .log, .trc, .csv or .mf4)")
    p.add_argument("--max-ticks", type=int, default=None, help="stop after this many ticks")
    rt = p.add_argument_group("real time (Linux; needs root, CAP_SYS_NICE + CAP_IPC_LOCK, or "
                              "LimitRTPRIO/LimitMEMLOCK in the systemd unit)")
    rt.add_argument("--realtime", action="store_true",
                    help="SCHED_FIFO scheduling and memory locked (mlockall) before the loop starts")
    rt.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="SCHED_FIFO priority 1..99 (default 40: below threaded IRQ handlers)")
    rt.add_argument("--cpu", type=int, default=None, metavar="N", help="pin the gateway to CPU N")
    p.set_defaults(func=run_gateway, long_running=True)

    r = sub.add_parser("replay", help="run the gateway logic over a recorded CAN log",
                       description="Feed a .blf/.asc/.log recording to the gateway core and print one "
                       "CSV line per tick (lock-step if the log holds SIM_Step frames).")
    r.add_argument("file", help="recorded log (.blf, .asc, .log, .trc, .csv or .mf4)")
    add_common(r)
    r.add_argument("--timing", default="auto", choices=("auto", "lock-step", "real time"))
    r.add_argument("--every", type=int, default=1, help="print every Nth tick (default 1)")
    r.add_argument("--output", default=None, metavar="FILE", help="write the CSV to FILE instead of stdout")
    r.set_defaults(func=run_replay)

    d = sub.add_parser("demo", help="gateway + emulator in one process on a virtual CAN bus",
                       description="Lock-step run of the gateway and the plant emulator on a python-can "
                       "virtual channel over a stretch of drive cycle showing charge-sustaining operation.")
    from gateway.app.simulate_cli import add_progress_argument, add_vehicle_arguments

    d.add_argument("--out", default="out/demo", metavar="DIR", help="output directory (default out/demo)")
    d.add_argument("--duration-s", type=float, default=1500.0, help="simulated seconds (default 1500)")
    d.add_argument("--cycle", default="nedc", help="nedc, artemis, wltc or a CSV file")
    d.add_argument("--soc-start", type=float, default=0.41, help="initial SoC fraction (default 0.41)")
    d.add_argument("--strategy", default=DEFAULT_STRATEGY, choices=ONLINE_STRATEGY_NAMES,
                   help=strategy_help(online_only=True))
    d.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, e.g. drop:BMS_PackStatus@300-302 (see hil emulator -h)")
    d.add_argument("--bus-map", default=None, metavar="FILE",
                   help="run both sides through a rig's DBC: a bus map TOML (docs/RIG.md)")
    d.add_argument("--can-log-format", default="blf", choices=("blf", "asc", "log", "trc", "csv", "mf4"),
                   help="format of the CAN log out/demo/demo.FORMAT (default blf)")
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.add_argument("--no-record", action="store_true",
                   help="skip the zenoh -> .rrd recording (the CAN log is still written)")
    d.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="also publish to this zenoh endpoint, e.g. a router or another `hil record` "
                   "(repeatable; the demo's own recorder listens on the loopback endpoint it prints)")
    add_vehicle_arguments(d)
    add_progress_argument(d)
    add_rig(d)
    d.set_defaults(func=run_demo, long_running=True)


def _demo_stopped_early(recording: dict[str, Any] | None = None) -> int:
    where = f"; recording closed: {recording['rrd_path']}" if recording else ""
    print(f"hil demo: stopped by a signal before the run started{where}")
    return 0


def run_gateway(args: argparse.Namespace) -> int:
    from dataclasses import asdict, replace

    from gateway.core import GatewayCore
    from gateway.ems.strategy import make_strategy
    from gateway.service import GatewayService, stop_on_signals, warm_up
    from runtime.bus import BusPort, settings_from_args
    from runtime.clock import MonotonicClock

    realtime = realtime_settings(args)
    codec, config = load_common(args)  # telemetry.rig checked here
    plant, ems = config.plant, config.ems
    settings = settings_from_args(args, fd=codec.is_fd)  # FD frames in the bus map: open for CAN FD
    warm_up(make_strategy(ems, plant))  # compile the EMS now, not in the first tick
    rt_note = apply_realtime_settings(realtime)  # before any thread: they inherit the policy
    clock = MonotonicClock()
    status = StatusBox("gateway")
    commands = weight_inbox()
    publisher = make_publisher(config.telemetry, "gateway", status, commands)
    try:
        core = GatewayCore(codec, ems, plant, replace(config.gateway, epoch_offset_ns=clock.epoch_offset_ns),
                           publisher)
        port = BusPort(settings, clock, **bus_ports_ids(codec, "gateway"), log_path=args.log, name="gateway")
        service = GatewayService(core, port, clock, sync=args.sync, commands=commands)
        status.source = lambda: {"counts": core.counts(), "config": core.resolved_config,
                                 "bus": port.stats(), "service": _service_status(service),
                                 "rig_commands": commands.counts()}
        with port, stop_on_signals(service.request_stop):
            core.publish_config(clock.now_ns(), rig=config.telemetry.rig, bus=port.describe(), sync=args.sync,
                                telemetry=asdict(config.telemetry),
                                log=args.log, realtime=rt_note, bus_map=codec.bus_map.source)
            freeze_heap()
            summary = service.run(args.max_ticks)
    finally:
        publisher.close()
    print(format_gateway_summary(summary, port.stats(), rt_note))
    return 0


def _service_status(service: Any) -> dict[str, Any]:
    return {"ticks": service.ticks, "missed_deadlines": service.missed_deadlines,
            "shed": dict(service.shed), "shell_errors": service.shell_errors,
            "sync": service.sequencer.counts() if service.sequencer is not None else None}


def format_gateway_summary(summary: dict[str, Any], bus: dict[str, Any], realtime: str | None) -> str:
    c = summary["core"]
    text = (f"gateway: {summary['ticks']} ticks, frames received {c['received']} (accepted {c['accepted']}, "
            f"rejected {c['rejected']}), sent {summary['frames_sent']}, faults {c['fault_count']}")
    if summary["sync"] is None:
        text += (f"; tick lag p50 {1e3 * summary['lag_p50_s']:.2f} ms, p99 {1e3 * summary['lag_p99_s']:.2f} ms, "
                 f"max {1e3 * summary['lag_max_s']:.2f} ms, missed deadlines {summary['missed_deadlines']}")
    else:
        sync = summary["sync"]
        text += f"; lock-step steps rejected {sync['steps_rejected']}, resyncs {sync['resyncs']}"
    weights = c.get("weights", {})
    if weights.get("changes") or weights.get("source", "config") != "config":
        text += (f"; weights wear {weights['wear_weight_kg_per_pct']:g} kg/%, zone {weights['zone_weight']:g} "
                 f"from {weights['source']} ({weights['changes']} changes)")
    shed = sum(summary["shed"].values())
    if shed:
        text += f"; flood: {shed} frames shed {summary['shed']} (max {summary['max_frames_in_tick']} in a tick)"
    if bus.get("log_errors"):
        text += (f"; CAN LOG FAILED {bus['log_errors']} time(s), {bus['log_dropped']} frames not logged "
                 f"(last: {bus['log_last_error']})")
    if realtime:
        text += f"; real time: {realtime}"
    return text


def realtime_settings(args: argparse.Namespace) -> Any:
    """The --realtime/--rt-priority/--cpu settings (None without --realtime), checked."""
    from runtime.realtime import RealtimeSettings

    if not args.realtime:
        if args.cpu is not None or args.rt_priority is not None:
            raise StartupError("--cpu and --rt-priority need --realtime")
        return None
    kwargs: dict[str, Any] = {"cpu": args.cpu}
    if args.rt_priority is not None:
        kwargs["priority"] = args.rt_priority
    return RealtimeSettings(**kwargs)


def apply_realtime_settings(settings: Any) -> str | None:
    if settings is None:
        return None
    from runtime.realtime import apply_realtime

    note = apply_realtime(settings)
    logging.getLogger("hil.gateway").info("real time: %s", note)
    return note


def run_replay(args: argparse.Namespace) -> int:
    from gateway.core import GatewayCore
    from gateway.replay import format_rows, replay
    from runtime.bus import read_log

    if args.every < 1:
        raise StartupError(f"--every {args.every}: must be >= 1")
    codec, settings = load_common(args)
    core = GatewayCore(codec, settings.ems, settings.plant, settings.gateway)
    result = replay(read_log(args.file), core, args.timing)
    lines = list(format_rows(result.rows, args.every))
    if args.output:
        with open(args.output, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
    else:
        print("\n".join(lines))
    compared = result.compared
    own = (f"; ticks at the gateway's own logged ticks, its frames identical "
           f"{result.frames_compared - result.frames_differing} of {result.frames_compared}"
           if result.own_ticks else "")
    for gap in result.gaps:
        print(f"# {gap.describe()}", file=sys.stderr)
    print(f"# replay {args.file}: {result.frames} frames, {len(result.rows)} ticks ({result.timing}"
          + (f", {len(result.gaps)} idle gaps skipped" if result.gaps else "") + "); "
          f"recorded demand frames {len(result.recorded_demands_w)}, compared {compared}, "
          f"max |replayed - recorded| {result.max_demand_difference_w:.1f} W{own}", file=sys.stderr)
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from pathlib import Path

    from gateway.app.config import from_args
    from gateway.app.demo import check_demo_inputs, format_demo
    from gateway.app.demo import run_demo as demo
    from gateway.app.lockstep import RunSpec
    from gateway.app.telemetry_wiring import start_demo_recording
    from gateway.simulator.progress import make_progress
    from runtime.signals import PROCESS_STOP
    from runtime.telemetry.publisher import NullPublisher
    from runtime.telemetry.settings import ZenohSettings, zenoh_config

    telemetry = from_args(args).telemetry  # --rig, --connect, [telemetry] and HIL_TELEMETRY__*, checked
    rig, connect = telemetry.rig, telemetry.connect
    if not 0.0 < args.soc_start <= 1.0:
        raise StartupError(f"--soc-start {args.soc_start}: must be in (0, 1]")
    spec = RunSpec(cycle=args.cycle, soc_start_frac=args.soc_start, strategy=args.strategy,
                   faults=tuple(args.fault), vehicle=args.vehicle, config_files=tuple(args.config),
                   sets=tuple(args.set), bus_map=args.bus_map)
    settings = check_demo_inputs(args.duration_s, spec, args.can_log_format)  # before any file is written
    if connect:
        zenoh_config(ZenohSettings(connect=connect))  # an endpoint zenoh refuses fails here
    # a signal so far (latched since main's first instruction) means: open nothing
    if PROCESS_STOP.requested:
        return _demo_stopped_early()
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{out}: cannot create output directory: {exc.strerror}") from None
    recording = None if args.no_record else start_demo_recording(out, rig, connect)
    if recording is not None:  # before the run, so someone can watch it
        print(f"hil demo: telemetry hil/{rig}/** over zenoh, endpoint {recording.endpoint}"
              + (f" (also to {', '.join(connect)})" if connect else "")
              + f"; watch or record it too: hil record other.rrd --rig {rig} --connect {recording.endpoint}",
              file=sys.stderr, flush=True)
    gw_pub = recording.gateway if recording else NullPublisher()
    em_pub = recording.emulator if recording else NullPublisher()
    progress = make_progress(args.progress, f"demo {args.cycle} {settings.ems.strategy}")
    summary = None
    try:
        if not PROCESS_STOP.requested:  # else: close the recording (a valid, empty .rrd) and go
            summary = demo(out, args.duration_s, spec, log_format=args.can_log_format,
                           gateway_publisher=gw_pub, emulator_publisher=em_pub, progress=progress)
    finally:
        progress.close()
        rec_summary = recording.finish() if recording else None
    if summary is None:
        return _demo_stopped_early(rec_summary)
    summary["recording"] = rec_summary
    print(json.dumps(summary) if args.json else format_demo(summary))
    return 0
