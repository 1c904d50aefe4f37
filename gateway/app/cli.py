"""The ``hil`` console script: one entry point, one subcommand per job.

Each subcommand lives in its own module exposing ``register(subparsers)``; this file wires
them together, owns logging, and turns every failure into one ``error: ...`` line (cantools'
CLI style), with a traceback only under ``--debug``. ``--debug``, ``--log-level``,
``--quiet`` and ``--log-format`` work before or after the subcommand.

Exit codes: 0 success; 1 internal error (a bug: the line says so, ``--debug`` shows where);
2 bad input (a file, flag, setting, DBC, log or interface the user can fix; also argparse's
usage errors); 3 ``hil emulator --sync`` when no gateway answered any step, or ``hil record``
stopped writing because the disk filled up (its files are complete up to that point); 130
interrupted by Ctrl-C.

Signals: the first instruction of :func:`main` latches SIGTERM/SIGINT (runtime/signals.py),
so a long-running command (``long_running=True`` in its parser defaults: gateway, emulator,
demo, record, router) stops in order however early the signal comes, and exits 0. Other
commands get the default behaviour back once the arguments are parsed (Ctrl-C: exit 130).

Native libraries: python-can and zenoh-python log through Python logging (zenoh's Rust core
stays silent unless a program initialises its logger, which ours do not); the Rerun SDK's
Rust core writes to stderr itself, so ``RUST_LOG`` (unless set) follows our level (warn, error
with ``--quiet``, info with ``--debug``) and ``NO_COLOR=1`` keeps its lines free of ANSI codes;
the viewer's log goes through logging (dashboards/screenshot.py).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import json
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Sequence

from runtime.signals import PROCESS_STOP, StopRequested

# (module, one-line help) -- imported when the parser is built, so keep them light.
SUBCOMMANDS: tuple[str, ...] = (
    "gateway.app.simulate_cli",  # simulate
    "gateway.app.table1_cli",  # table1
    "gateway.app.fig9_cli",  # fig9
    "gateway.app.gateway_cli",  # gateway, replay, demo
    "gateway.app.emulator_cli",  # emulator
    "gateway.app.dashboards_cli",  # record, dashboard, router
    "gateway.app.config_cli",  # config show, config default
    "gateway.app.sweep_cli",  # sweep
    "gateway.app.busmap_cli",  # bus-map check, template, show
    "gateway.app.weights_cli",  # weights
)

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_DISK_FULL = 3  # hil record (dashboards/record_cli.py owns it: floors point down)
LOG_LEVELS = ("debug", "info", "warning", "error")
SERVICES = frozenset({"gateway", "emulator", "record", "router"})  # log at info by default


class CliError(Exception):
    """An expected failure the user can fix (bad file, flag, value): printed as one line."""


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("series-hybrid-hil")
    except PackageNotFoundError:  # running from a checkout that was never installed
        return "unknown"


def _add_global_options(p: argparse.ArgumentParser, *, top: bool, skip: Sequence[str] = ()) -> None:
    # On subparsers the defaults are SUPPRESS, so an option given before the subcommand is
    # not reset by the subparser's own default.
    def default(value: object) -> object:
        return value if top else argparse.SUPPRESS

    g = p.add_argument_group("output and diagnostics (before or after the command)")
    g.add_argument("--debug", action="store_true", default=default(False),
                   help="show tracebacks on errors and log at debug level")
    g.add_argument("--log-level", choices=LOG_LEVELS, default=default(None),
                   help="log level on stderr (default: info for services, warning otherwise)")
    if "--quiet" not in skip:
        g.add_argument("--quiet", "-q", action="store_true", default=default(False),
                       help="log errors only")
    g.add_argument("--log-format", choices=("text", "json"), default=default("text"),
                   help="json: one JSON object per line, for journald and log shippers")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="CAN HIL gateway, plant emulator and offline simulator for the Lotus 414E "
        "adaptive semi-global energy manager.",
        epilog="Exit codes: 0 ok, 1 internal error, 2 bad input, 3 hil record stopped: disk full,"
        " 130 interrupted.",
        allow_abbrev=False,  # --log of a command must not read as an abbreviation of --log-level
    )
    parser.add_argument("--version", action="version", version=f"hil (series-hybrid-hil) {package_version()}")
    _add_global_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module_name in SUBCOMMANDS:
        importlib.import_module(module_name).register(sub)
    for command in _leaf_parsers(parser):
        if command.prefix_chars == "-":  # not the delegating wrappers of dashboards_cli
            _add_global_options(command, top=False)
    return parser


def _lift_global_options(args: argparse.Namespace) -> None:
    """``hil record|dashboard|router`` hand their words to their own parsers (dashboards_cli):
    take the global options out of those words first, so they work after these commands too.
    A command's own option of the same name (record's --quiet: no progress lines) stays its own."""
    rest = getattr(args, "rest", None)
    if rest is None:
        return
    lifter = argparse.ArgumentParser(prog=f"hil {args.command}", add_help=False, allow_abbrev=False)
    _add_global_options(lifter, top=False, skip=getattr(args, "own_options", ()))
    known, remaining = lifter.parse_known_args(rest)
    for name, value in vars(known).items():
        setattr(args, name, value)
    args.rest = remaining


def _leaf_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = []
    for action in parser._actions:  # argparse has no public way to walk its subparsers
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                nested = _leaf_parsers(child)
                out.extend(nested or [child])
    return out


class JsonFormatter(logging.Formatter):
    """One JSON object per record: time (epoch s and ISO 8601 UTC), level, logger, message."""

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": round(record.created, 6),
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out)


class StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever ``sys.stderr`` is at the time of the record (tests swap it)."""

    def __init__(self) -> None:
        super().__init__()

    @property  # type: ignore[override]
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:
        pass


def setup_logging(args: argparse.Namespace) -> None:
    """Root logging on stderr, once per process; python-can's and other warnings go through it."""
    if args.debug:
        level = logging.DEBUG
    elif args.quiet:
        level = logging.ERROR
    else:
        name = args.log_level or ("info" if args.command in SERVICES else "warning")
        level = getattr(logging, name.upper())
    handler = StderrHandler()
    handler.set_name("hil-cli")
    if args.log_format == "json":
        handler.setFormatter(JsonFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == "hil-cli"]:  # ours from an earlier main()
        root.removeHandler(old)
    root.addHandler(handler)
    # our loggers (hil.*) at the chosen level; libraries' info chatter (numexpr, python-can's
    # driver set-up) only from warning up, unless --debug asks for everything
    root.setLevel(level if args.debug else max(level, logging.WARNING))
    logging.getLogger("hil").setLevel(level)
    logging.captureWarnings(True)  # warnings.warn (python-can, numba) as one formatted line
    # Rerun's Rust core reads these when rerun is first imported (after this): our level, no ANSI
    os.environ.setdefault("RUST_LOG", "info" if args.debug else "error" if args.quiet else "warn")
    os.environ.setdefault("NO_COLOR", "1")


def main(argv: Sequence[str] | None = None) -> int:
    with PROCESS_STOP.installed():  # before anything else: no signal kills a start-up half way
        args = build_parser().parse_args(argv)
        if not getattr(args, "long_running", False):
            PROCESS_STOP.release()
        _lift_global_options(args)
        setup_logging(args)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except StopRequested:  # a signal before anything was opened: nothing to close
        print(f"hil {args.command}: stopped by a signal during start-up; nothing was opened",
              file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except Exception as exc:  # every failure is one line; --debug shows the rest
        if args.debug:
            raise
        if _is_user_error(exc):
            print(f"error: {_one_line(exc)}", file=sys.stderr)
            return EXIT_USAGE
        print(f"error: internal error {type(exc).__name__}: {_one_line(exc)} "
              "(a bug: please report it with the output of the same command and --debug)", file=sys.stderr)
        return EXIT_INTERNAL


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _is_user_error(exc: Exception) -> bool:
    # Config, cycle, DBC and CLI errors are ValueError subclasses with a message that names
    # the file/key/value; OSError covers missing files and busy interfaces.
    return isinstance(exc, CliError | ValueError | OSError)


def entry() -> None:
    """The ``hil`` console script: :func:`main`, then exit without interpreter finalisation.

    Native threads (zenoh's runtime, Rerun's) may call into Python while the interpreter
    finalises; CPython 3.11 then ends such a thread with ``pthread_exit`` through Rust frames
    and the process aborts ("FATAL: exception not rethrown", rc -6) although everything was
    closed and the summary printed (the chaos run saw it on 1 gateway exit in 10 after
    SIGTERM; the real-time lane once after --max-ticks). So do what finalisation does that
    matters -- wait for non-daemon threads, run the atexit handlers (logging's, Rerun's and
    zenoh's flushes), flush stdio -- and leave with main's exit code.
    """
    code = EXIT_INTERNAL
    try:
        code = main()
    except SystemExit as exc:  # argparse's --help and usage errors, sys.exit anywhere
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else EXIT_OK if exc.code is None else EXIT_INTERNAL
    except BaseException:  # --debug re-raises: the traceback, as Python would print it
        traceback.print_exc()
        code = EXIT_INTERNAL
    finally:
        try:
            current = threading.current_thread()
            for thread in threading.enumerate():
                if thread is not current and not thread.daemon:
                    thread.join()
            atexit._run_exitfuncs()  # the stdlib's own hook for exactly this (os._exit skips atexit)
        finally:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except Exception:
                    pass
            os._exit(code)


if __name__ == "__main__":
    entry()
