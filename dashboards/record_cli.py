"""``hil record``: the command line of the recorder (dashboards/recorder.py) and ``--repair``.

``hil record FILE.rrd [--rig RIG | --key KEYEXPR] [--flush-s S] [--live-port P] ...`` runs a
:class:`~dashboards.recorder.Recorder` in the foreground until SIGTERM/SIGINT, with a
progress line every ``--progress-s`` seconds (records, how many are flushed to the file,
who is alive, rejected samples by reason); ``hil record --repair FILE.rrd...`` gives files
that a killed recorder left their footer, in place (``dashboards.rrd_files.repair``).
Every option is a setting of the ``[recorder]`` section (dashboards/recorder_settings.py; where
to connect: ``[telemetry]``): through ``hil``, ``--config FILE``, ``--set recorder.flush_s=2``
and ``HIL_RECORDER__FLUSH_S`` set them too, in the one precedence (gateway/app/config.py
resolves them and hands the result in as ``resolve``); ``python -m dashboards.recorder`` takes
the flags alone.
Exit codes: 0 done; 2 bad option, an output path that cannot be written (checked before
zenoh opens), or a file that cannot be repaired; 3 the disk filled up during the run: a
file was closed early (it is complete and verifies up to that point; the summary says how
many records were not written).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from dashboards import rrd_files
from dashboards.disk import DEFAULT_MARGIN_MB
from dashboards.recorder import Recorder, RecorderStats
from dashboards.recorder_settings import DEFAULT_KEY, RecorderConfigError, RecorderSettings
from runtime.config import build
from runtime.telemetry import validate
from runtime.telemetry.settings import TelemetrySectionError, TelemetrySettings, add_zenoh_arguments

Flag = tuple[str, str, Any, str]  # (section, key, value, the flag that set it)
# config files, --set assignments, flags -> the two sections (gateway/app/config.record_settings)
Resolve = Callable[[Sequence[str], Sequence[str], Sequence[Flag]], tuple[TelemetrySettings, RecorderSettings]]
# hil record's options, each one setting: (argparse dest, flag, section, key); None: not given
RECORD_FLAGS: tuple[tuple[str, str, str, str], ...] = (
    ("out", "FILE.rrd", "recorder", "output"),
    ("rig", "--rig", "recorder", "rig"),
    ("key", "--key", "recorder", "key"),
    ("rotate_mb", "--rotate-mb", "recorder", "rotate_mb"),
    ("rotate_s", "--rotate-s", "recorder", "rotate_s"),
    ("flush_s", "--flush-s", "recorder", "flush_s"),
    ("disk_reserve_mb", "--disk-reserve-mb", "recorder", "disk_reserve_mb"),
    ("progress_s", "--progress-s", "recorder", "progress_s"),
    ("quiet", "--quiet", "recorder", "quiet"),
    ("compact", "--no-compact", "recorder", "compact"),
    ("live_port", "--live-port", "recorder", "live_port"),
    ("zenoh_config", "--zenoh-config", "telemetry", "zenoh_config"),
    ("zenoh_mode", "--zenoh-mode", "telemetry", "zenoh_mode"),
    ("connect", "--connect", "telemetry", "connect"),
    ("listen", "--listen", "telemetry", "listen"),
)

EXIT_DISK_FULL = 3


def _print_progress(stats: RecorderStats) -> None:
    rejected = f"; rejected {stats.decode_errors} ({validate.reject_counts(dict(stats.rejected))})" \
        if stats.decode_errors else ""
    full = f"; DISK FULL: {stats.dropped} records not written" if stats.disk_full else ""
    print(f"recorded {stats.records} records ({stats.scalars} values) from {len(stats.rigs)} rig(s),"
          f" {stats.flushed} flushed to file; alive: {', '.join(stats.alive) or '-'}{rejected}{full}",
          file=sys.stderr, flush=True)


def main_repair(paths: list[str]) -> int:
    """``hil record --repair FILE...``: give each unfinished file its footer, in place."""
    if not paths:
        print("error: --repair needs at least one FILE.rrd", file=sys.stderr)
        return 2
    status = 0
    for path in paths:
        try:
            repaired = rrd_files.repair(path)
        except (OSError, rrd_files.RrdFileError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 2
            continue
        print(f"{path}: {'repaired (footer written, chunks compacted)' if repaired else 'already complete'}")
    return status


def main_record(argv: list[str] | None = None) -> int:
    """``python -m dashboards.recorder``: :func:`record_cli` with a bad input as one error line."""
    try:
        return record_cli(argv)
    except (ValueError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


def flags_only(config_files: Sequence[str], sets: Sequence[str],
               flags: Sequence[Flag]) -> tuple[TelemetrySettings, RecorderSettings]:
    """The two sections from the flags and the records' defaults (``python -m dashboards.recorder``,
    which has no ``--config``/``--set``); errors name the flag."""
    values: dict[str, dict[str, Any]] = {"telemetry": {}, "recorder": {}}
    origins: dict[str, dict[str, str]] = {"telemetry": {}, "recorder": {}}
    for section, key, value, flag in flags:
        values[section][key] = value
        origins[section][key] = flag
    return (build(TelemetrySettings, "telemetry", values["telemetry"], origins["telemetry"], TelemetrySectionError),
            build(RecorderSettings, "recorder", values["recorder"], origins["recorder"], RecorderConfigError))


def record_parser(with_config: bool) -> argparse.ArgumentParser:
    """``hil record``'s options; every default is None (not given: the settings decide)."""
    d = RecorderSettings()
    parser = argparse.ArgumentParser(
        prog="hil record", description="Record hil/** telemetry to .rrd (or: hil record --repair FILE.rrd...,"
        " which gives files a killed recorder left their footer). Each option is the same as --set "
        "recorder.<key>=... (zenoh ones: telemetry.<key>); hil config show lists them.")
    parser.add_argument("out", metavar="FILE.rrd", nargs="?", default=None,
                        help="output file ({rig} is replaced per rig); default recorder.output")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--rig", default=None, help="record only this rig, into exactly FILE.rrd")
    which.add_argument("--key", default=None,
                       help=f"zenoh key expression (default {DEFAULT_KEY}: every rig reachable on the default"
                       " port of your default rig, telemetry.rig, $HIL_RIG or rig-<user>)")
    parser.add_argument("--rotate-mb", type=float, default=None, help="start a new part past N MB (0: never)")
    parser.add_argument("--rotate-s", type=float, default=None, help="start a new part every S s (0: never)")
    parser.add_argument("--flush-s", type=float, default=None,
                        help=f"write buffered data to the file every S s (what a kill -9 can lose; default {d.flush_s:g})")
    parser.add_argument("--live-port", type=int, default=None, metavar="PORT",
                        help="also serve the recording live on rerun+http://127.0.0.1:PORT/proxy"
                        " (watch with: hil dashboard rerun+http://127.0.0.1:PORT/proxy)")
    parser.add_argument("--no-compact", dest="compact", action="store_const", const=False, default=None,
                        help="do not compact a file when it is closed (rerun rrd optimize)")
    parser.add_argument("--disk-reserve-mb", type=float, default=None, metavar="MB",
                        help="free space to leave on the disk beside each flush and the footer; when the"
                        f" disk has less, the file is closed cleanly and hil record exits {EXIT_DISK_FULL}"
                        f" (default {DEFAULT_MARGIN_MB:g})")
    parser.add_argument("--progress-s", type=float, default=None, help=f"progress line every S s (default {d.progress_s:g})")
    parser.add_argument("--quiet", action="store_const", const=True, default=None, help="no progress lines")
    if with_config:
        parser.add_argument("--config", action="append", default=[], metavar="FILE",
                            help="settings file (TOML; [recorder] and [telemetry] are read here; repeatable, "
                            "later wins); see hil config default")
        parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                            help="override one setting, e.g. recorder.flush_s=2 (beats HIL_<SECTION>__<KEY> "
                            "and --config)")
    add_zenoh_arguments(parser)
    return parser


def record_cli(argv: list[str] | None = None, resolve: Resolve | None = None) -> int:
    """``hil record [FILE.rrd] [--rig RIG | --key KEYEXPR] [--rotate-mb N] [--rotate-s S] [--live-port P]``
    or ``hil record --repair FILE.rrd...``. A bad option, setting, output path or zenoh setting
    raises (ValueError naming it and its source) before anything is recorded; the exit code
    otherwise. ``resolve`` layers the flags over the other sources (None: flags alone)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--repair" in argv:
        argv.remove("--repair")
        return main_repair(argv)
    args = record_parser(resolve is not None).parse_args(argv)
    flags: list[Flag] = []
    for dest, flag, section, key in RECORD_FLAGS:
        value = getattr(args, dest, None)
        if value is not None and value != []:
            flags.append((section, key, tuple(value) if isinstance(value, list) else value, flag))
    telemetry, settings = (resolve or flags_only)(getattr(args, "config", []), getattr(args, "set", []), flags)
    if not settings.output:
        raise RecorderConfigError("no output file: give FILE.rrd or set recorder.output (hil record -h)")
    # TelemetryConfigError, a bad rig name, an option out of range, an output path that
    # cannot be written: ValueErrors naming it, raised here before zenoh opens
    recorder = Recorder(settings.subscription(), settings.output, telemetry.zenoh(), settings.rotate_mb or None,
                        settings.rotate_s or None, None if settings.quiet else _print_progress,
                        progress_s=settings.progress_s, flush_interval_s=settings.flush_s,
                        compact=settings.compact, live_port=settings.live_port or None,
                        disk_reserve_mb=settings.disk_reserve_mb,
                        # the default port is telemetry.rig's when it is set, else $HIL_RIG's or rig-<user>'s
                        environ={**os.environ, "HIL_RIG": telemetry.rig} if telemetry.rig else None)
    stop = threading.Event()
    finished = threading.Event()  # run() returned or raised: nothing left to announce

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    def announce() -> None:
        while not recorder.ready.wait(0.1):
            if finished.is_set():
                return
        stats = recorder.stats
        for path in stats.recovered:
            print(f"recovered {path} (left unfinished by an earlier run; repaired)", file=sys.stderr, flush=True)
        for entry in stats.live:
            rig, url = entry.split(" ", 1)
            print(f"live view of {rig}: hil dashboard {url}", file=sys.stderr, flush=True)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    announcer = threading.Thread(target=announce, daemon=True, name="recorder-announce")
    announcer.start()
    try:
        stats = recorder.run(stop)  # a zenoh session that cannot open raises TelemetryConfigError
    finally:
        finished.set()
        announcer.join(5)
        for s, handler in previous.items():
            signal.signal(s, handler)
    for path in stats.files:
        print(f"wrote {path}  (open with: hil dashboard {path})")
    print(f"{stats.records} records, {stats.scalars} values, {stats.decode_errors} undecodable,"
          f" {stats.bad_values} non-numeric")
    if stats.decode_errors:
        print(f"rejected samples: {validate.reject_counts(dict(stats.rejected))}")
    for error in stats.file_errors:
        print(f"warning: {error}", file=sys.stderr)
    if stats.disk_full:
        for why in stats.disk_full:
            print(f"disk full: {why}", file=sys.stderr)
        print(f"{stats.dropped} records not written (disk full); exit {EXIT_DISK_FULL}", file=sys.stderr)
        return EXIT_DISK_FULL
    return 0
