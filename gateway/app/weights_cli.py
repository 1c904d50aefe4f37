"""``hil weights``: set a running gateway's section 6 weights over zenoh (the rig path).

Puts one JSON command on ``hil/<rig>/cmd/ems_weights`` (runtime/telemetry/commands.py) after
the gateway of the rig answered its status query, then reads its status again to confirm it
took the command. Units: kg of fuel per % capacity fade (``--wear``), dimensionless
(``--zone``). The values are checked here against EmsConfig's ranges, and again by the
gateway. Light at import (argparse only).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any


def register(sub: Any) -> None:
    from gateway.app.gateway_cli import add_rig
    from runtime.telemetry.settings import add_zenoh_arguments

    p = sub.add_parser("weights", help="set a running gateway's section 6 weights over zenoh",
                       description="Send the emissions-zone and/or battery-wear weight to the gateway of "
                       "--rig (zenoh key hil/<rig>/cmd/ems_weights). They replace its configured weights "
                       "until the next command or its restart; a fresh EMS_WeightCmd frame on the bus "
                       "overrides both (docs/FAULTS.md rows 30-37).")
    p.add_argument("--wear", type=float, default=None, metavar="KG_PER_PCT",
                   help="battery-wear weight, kg of fuel per %% of capacity fade (0..1000)")
    p.add_argument("--zone", type=float, default=None, metavar="W",
                   help="emissions-zone weight: APU fuel costs (1 + W) times its mass (0..100)")
    p.add_argument("--timeout-s", type=float, default=5.0,
                   help="how long to wait for the gateway to answer (default 5 s)")
    add_rig(p)
    add_zenoh_arguments(p)
    p.set_defaults(func=run_weights)


def run_weights(args: argparse.Namespace) -> int:
    from gateway.app.gateway_cli import StartupError, weight_inbox
    from runtime.telemetry.commands import CommandRejected, command_key, parse_command
    from runtime.telemetry.liveliness import query_status
    from runtime.telemetry.registry import check_rig
    from runtime.telemetry.settings import (
        default_rig,
        open_session,
        settings_from_args,
        zenoh_config,
    )

    if args.rig is None:  # the same default as hil gateway's: $HIL_RIG or rig-<user>
        args.rig = default_rig()
    check_rig(args.rig)
    if not 0.0 < args.timeout_s <= 600.0:
        raise StartupError(f"--timeout-s {args.timeout_s}: must be in (0, 600]")
    command = {k: v for k, v in (("wear_weight_kg_per_pct", args.wear), ("zone_weight", args.zone))
               if v is not None}
    if not command:
        raise StartupError("give --wear and/or --zone")
    payload = json.dumps(command).encode()
    try:  # the gateway's own check, before anything is opened
        parse_command(payload, weight_inbox().limits)
    except CommandRejected as exc:
        flag = "--wear" if "wear" in str(exc) else "--zone"
        raise StartupError(f"{flag}: {exc}") from None
    session = open_session(zenoh_config(settings_from_args(args), rig=args.rig))
    try:
        before = _gateway_status(query_status, args.rig, session, args.timeout_s)
        if before is None:
            raise StartupError(f"no gateway of rig {args.rig!r} answered on hil/{args.rig}/gateway/status "
                               f"within {args.timeout_s:g} s: nothing sent")
        taken = _accepted(before)
        publisher = session.declare_publisher(command_key(args.rig))
        deadline = time.monotonic() + args.timeout_s
        after = before
        next_put = 0.0
        while _accepted(after) <= taken and time.monotonic() < deadline:
            # zenoh drops a put no subscriber is known for yet, and the gateway's may be declared
            # after its status answered: wait for a match, then repeat until it confirms (the
            # command sets values, so a repeat is harmless)
            matching = getattr(publisher.matching_status, "matching", False)  # 1.10's stub says bool
            if matching and time.monotonic() >= next_put:
                publisher.put(payload)
                next_put = time.monotonic() + 1.0
            time.sleep(0.05)
            after = _gateway_status(query_status, args.rig, session, 0.5) or after
        publisher.undeclare()
    finally:
        session.close()
    if _accepted(after) <= taken:
        raise StartupError(f"sent {payload.decode()} to {command_key(args.rig)}, but the gateway did not "
                           f"confirm it within {args.timeout_s:g} s")
    weights = after.get("counts", {}).get("weights", {})
    print(f"hil weights: gateway of rig {args.rig} took {payload.decode()}; in effect from its next tick "
          f"unless a fresh EMS_WeightCmd frame overrides it (now: source {weights.get('source', '?')})")
    return 0


def _gateway_status(query: Any, rig: str, session: Any, timeout_s: float) -> dict[str, Any] | None:
    deadline = time.monotonic() + timeout_s
    while True:
        for reply in query(rig, "gateway", timeout_s=min(0.5, timeout_s), session=session):
            if "error" not in reply and "rig_commands" in reply:
                return reply
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.05)


def _accepted(status: dict[str, Any]) -> int:
    value = status.get("rig_commands", {}).get("accepted", 0)
    return value if isinstance(value, int) else 0
