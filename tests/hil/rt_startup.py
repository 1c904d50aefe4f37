"""The vcan lane's real-time start: how long each process took to start in the guest and how
long the gateway ran before the plant's step 0 (the lead), from files (pure apart from
reading them).

``rt_start`` passes when the emulator's first SIM_Step came after the gateway's first
EMS_ApuDemand (it waited for the gateway: ``hil emulator --await-gateway-s``) and at most
:data:`RT_LEAD_TOLERANCE_S` later. Before the start gate the lead was the emulator's whole
start-up, 150 s in the TCG guest, and the recording showed the plant over 28 % of the plot.
The start-up figures (``rt_<name>_startup.json`` of ``startup_probe.py``) are reported, not
asserted. Units: s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rt_data import IDS, Check, own

from runtime.bus import read_log

# The emulator takes its step 0 at the first deadline after the gateway's first demand
# reached it: 0.1-0.2 s on a quiet machine. 10 s allows for a TCG guest on a loaded host
# stalling whole seconds, and is still 1/6 of the 60 s run (the screenshot check wants the
# traces over >= 60 % of the plot).
RT_LEAD_TOLERANCE_S = 10.0
NAMES = ("recorder", "emulator", "gateway")


def startup_summary(out: Path, name: str) -> str:
    """``name: timed steps done at 123 s (import can 40 s, ...)`` (the three longest; the
    recorder's own set-up after its imports is not timed)."""
    path = out / f"rt_{name}_startup.json"
    if not path.is_file():
        return f"{name}: no start-up figures"
    phases: list[list[Any]] = json.loads(path.read_text())["phases"]
    steps = [p for p in phases if p[0] != "exit"]
    ready_s = max(float(p[1]) + float(p[2]) for p in steps)
    top = sorted(steps, key=lambda p: -float(p[2]))[:3]
    return f"{name}: timed steps done at {ready_s:.0f} s (" + ", ".join(f"{p[0]} {float(p[2]):.0f} s" for p in top) + ")"


def check_rt_start(out: Path) -> Check:
    gw_path, emu_path = out / "rt_gateway.log", out / "rt_emulator.log"
    if not gw_path.is_file() or not emu_path.is_file():
        return Check("rt_start", "fail", "rt_gateway.log or rt_emulator.log missing")
    demands = [f.t_ns for f in own(list(read_log(gw_path)), frozenset({IDS["EMS_ApuDemand"]}))]
    steps = [f.t_ns for f in own(list(read_log(emu_path)), frozenset({IDS["SIM_Step"]}))]
    if not demands or not steps:
        return Check("rt_start", "fail", f"{len(demands)} gateway demands, {len(steps)} emulator steps logged")
    lead_s = (steps[0] - demands[0]) * 1e-9
    figures = "; ".join(startup_summary(out, n) for n in NAMES)
    detail = (f"the plant's step 0 came {lead_s:.2f} s after the gateway's first demand "
              f"(0 .. {RT_LEAD_TOLERANCE_S:.0f} s); start-up in the guest: {figures}")
    ok = 0.0 <= lead_s <= RT_LEAD_TOLERANCE_S
    return Check("rt_start", "pass" if ok else "fail", detail)
