"""``hil record``, ``hil dashboard`` and ``hil router``: thin wrappers over their mains.

Each subcommand hands its arguments to the module's own parser, so ``hil record --help``
shows the real options. Heavy imports (zenoh, rerun) happen only in the handler. The targets
raise on bad input (ValueError/OSError), so ``hil``'s one error path prints them (one line,
exit 2, a traceback with ``--debug``); their ``main_*`` twins do the same for ``python -m``.

Signals: ``hil record`` and ``hil router`` are long-running; ``hil`` latches SIGTERM/SIGINT
first thing, and from the hand-over until the module's main installs its own handlers
(``record_cli`` does so before it opens zenoh or a file) a signal aborts cleanly (exit 0,
nothing opened) instead of killing the process half-way through its imports.
"""

from __future__ import annotations

import argparse
from typing import Any


def _delegate(target: str, long_running: bool) -> Any:
    def run(args: argparse.Namespace) -> int:
        module_name, func_name = target.split(":")
        import importlib

        from runtime.signals import PROCESS_STOP

        if not long_running:
            return int(getattr(importlib.import_module(module_name), func_name)(list(args.rest)) or 0)
        with PROCESS_STOP.aborting():  # until the module's own handlers replace ours
            func = getattr(importlib.import_module(module_name), func_name)
            return int(func(list(args.rest)) or 0)

    return run


def record(argv: list[str]) -> int:
    """``hil record``: dashboards.record_cli with the app's config layering (``--config``, ``--set``,
    ``HIL_RECORDER__*``/``HIL_TELEMETRY__*`` under its flags)."""
    from dashboards.record_cli import record_cli
    from gateway.app.config import record_settings

    return record_cli(argv, record_settings)


def register(sub: Any) -> None:
    for name, target, help_text, long_running in (
        ("record", "gateway.app.dashboards_cli:record",
         "record hil/** telemetry from zenoh into a Rerun .rrd (headless)", True),
        ("dashboard", "dashboards.screenshot:dashboard_cli",
         "open a recording in the Rerun viewer with our dashboard, or --screenshot it headless", False),
        ("router", "runtime.telemetry.router:router_cli",
         "run a zenoh router (loopback by default) for multi-process and multi-rig set-ups", True),
    ):
        p = sub.add_parser(name, help=help_text, add_help=False, prefix_chars="\0")
        p.add_argument("rest", nargs=argparse.REMAINDER)
        # hil record has its own --quiet (no progress lines); the other global options are lifted
        # out of ``rest`` by cli.main, so they work after these commands too
        p.set_defaults(func=_delegate(target, long_running), long_running=long_running,
                       own_options=("--quiet",) if name == "record" else ())
