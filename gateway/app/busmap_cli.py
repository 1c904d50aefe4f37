"""``hil bus-map check|template|show``: a rig's DBC mapped onto the gateway, without a bus.

``check MAP [DBC ...]`` binds the map to its DBC(s) exactly as ``hil gateway --bus-map``
does at start (one ``error:`` line naming the map line and the DBC on failure) and prints
what each message carries, its protection and the TX allow-list. ``template DBC ...``
writes a starting map with every field to fill in and every message of the DBC listed.
``show [MAP]`` prints a map as TOML, our own DBC's when none is given. Light at import.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    p = sub.add_parser("bus-map", help="check a bus map against its DBC, or write a starting map",
                       description="A bus map says which message and signal of a rig's DBC carries each "
                       "field the gateway reads or writes (docs/RIG.md).")
    verbs = p.add_subparsers(dest="verb", metavar="VERB")
    verbs.required = True
    check = verbs.add_parser("check", help="bind MAP to its DBC(s) as the gateway does at start")
    check.add_argument("map", metavar="MAP", help="bus map TOML (a [bus_map] table; other sections ignored)")
    check.add_argument("dbc", metavar="DBC", nargs="*", help="DBC file(s); default: those the map names")
    check.set_defaults(func=run_check)
    template = verbs.add_parser("template", help="a starting map for DBC(s): every field to fill in")
    template.add_argument("dbc", metavar="DBC", nargs="+", help="the rig's DBC file(s)")
    template.add_argument("--output", "-o", default=None, metavar="FILE", help="write FILE instead of stdout")
    template.set_defaults(func=run_template)
    show = verbs.add_parser("show", help="print a bus map as TOML (default: our own DBC's)")
    show.add_argument("map", metavar="MAP", nargs="?", default=None, help="bus map TOML")
    show.set_defaults(func=run_show)


def run_check(args: argparse.Namespace) -> int:
    from runtime.busmap_file import codec_from_files, read_bus_map

    bus_map = read_bus_map(args.map, other_sections=True)
    codec = codec_from_files(args.dbc, bus_map)
    print(f"ok: {args.map} against {', '.join(str(p) for p in codec.paths)}")
    print(f"  fields: {len(codec.field_message)} mapped, {len(codec.absent)} absent"
          + (f" ({', '.join(sorted(codec.absent))})" if codec.absent else ""))
    for name in codec.messages:
        b = codec.bound(name)
        kind = ("29-bit" if b.is_extended_id else "11-bit") + (" FD" + (" BRS" if b.bitrate_switch else "")
                                                             if b.is_fd else "")
        role = {"in": "to gateway", "out": "from gateway", "step": "lock-step", "cmd": "weight command"}[b.direction]
        print(f"  {name} {b.frame_id:#x} {kind}, {b.length} bytes, {b.cycle_ms} ms, {role}, "
              f"{b.protection.describe()}")
        for s in b.signals:
            sig = s.dbc_signal
            conv = "value table" if s.to_raw is not None else f"x {s.factor:g}"
            print(f"      {s.field} [{s.unit or '-'}] <- {s.name} [{sig.unit or '-'}] {conv}, "
                  f"range {s.minimum:g}..{s.maximum:g}, resolution {s.scale:g}")
    allow = ", ".join(f"{codec.frame_ids[m]:#x}" + (" (29-bit)" if codec.frame_key(m)[1] else "")
                      for m in codec.output_messages)
    print(f"  TX allow-list: {allow} (nothing else is ever sent)")
    return 0


def run_template(args: argparse.Namespace) -> int:
    from dbc.codec import load_dbc
    from runtime.busmap_file import template_text

    messages = load_dbc(args.dbc)
    base = Path(args.output).resolve().parent if args.output else Path.cwd()
    names = [os.path.relpath(Path(p).resolve(), base) for p in args.dbc]
    text = template_text(messages, names)
    if args.output:
        try:
            Path(args.output).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise OSError(f"{args.output}: cannot write: {exc.strerror}") from None
        print(f"wrote {args.output}: {text.count('[bus_map.fields.')} fields to fill in", file=sys.stderr)
    else:
        print(text, end="")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from dbc.busmap import DEFAULT_BUS_MAP
    from runtime.busmap_file import bus_map_text, read_bus_map

    if args.map is None:
        print(bus_map_text(DEFAULT_BUS_MAP, "our own DBC (dbc/lotus_414e.dbc) as a bus map: the default"), end="")
    else:
        print(bus_map_text(read_bus_map(args.map, other_sections=True), f"bus map {args.map}"), end="")
    return 0
