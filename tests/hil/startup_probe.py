"""Where a ``hil`` process's start-up time goes, for the vcan lane's real-time phase.

    startup_probe.py OUT_JSON -- hil-arguments...

Runs ``hil`` (``gateway.app.cli.main``) in this process after timing, one by one, the imports
of the heavy libraries it needs, and wraps the start-up steps the gateway and the emulator
take before their first tick (numba warm-up, bus open, zenoh publisher) with timers. Writes
``OUT_JSON`` as soon as the process reaches its loop (the first "running" line) and again at
exit: ``{"phases": [[name, start_s, duration_s], ...]}``, start_s since this interpreter
began (``time.perf_counter`` at the probe's first line, plus the interpreter's own start-up,
measured as process age from ``/proc/self/stat``). Test tooling only: nothing in the shipped
code knows about it. Units: s.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

T0 = time.perf_counter()


def process_age_s() -> float:
    """Seconds since this process was created (exec of the interpreter), from /proc."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


AGE_AT_T0_S = process_age_s()  # the interpreter's own start before this line ran
PHASES: list[list[Any]] = [["interpreter", 0.0, round(AGE_AT_T0_S, 3)]]
OUT: Path | None = None


def now_s() -> float:
    return AGE_AT_T0_S + time.perf_counter() - T0


def dump() -> None:
    if OUT is not None:
        OUT.write_text(json.dumps({"phases": PHASES, "argv": sys.argv[3:], "pid": os.getpid()}) + "\n")


def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t = now_s()
        try:
            return fn(*args, **kwargs)
        finally:
            PHASES.append([name, round(t, 3), round(now_s() - t, 3)])
            dump()
    return wrapper


def main() -> int:
    global OUT
    if len(sys.argv) < 3 or sys.argv[2] != "--":
        print("usage: startup_probe.py OUT_JSON -- hil-arguments...", file=sys.stderr)
        return 2
    OUT = Path(sys.argv[1])
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    command = sys.argv[3] if len(sys.argv) > 3 else ""
    heavy = ("numpy", "numba", "can", "cantools", "zenoh") if command in ("gateway", "emulator") else ("zenoh",)
    for mod in heavy:  # only what the command imports anyway, in its own order of weight
        t = now_s()
        __import__(mod)
        PHASES.append([f"import {mod}", round(t, 3), round(now_s() - t, 3)])
    t = now_s()
    import gateway.app.cli as cli
    PHASES.append(["import hil cli", round(t, 3), round(now_s() - t, 3)])
    if command in ("gateway", "emulator"):
        t = now_s()
        import gateway.app.telemetry_wiring as wiring
        import gateway.service as service
        import plant_emulator.core as emulator_core
        import runtime.bus as bus
        PHASES.append(["import hil modules", round(t, 3), round(now_s() - t, 3)])
        service.warm_up = timed("numba warm-up (EMS)", service.warm_up)  # type: ignore[assignment]
        emulator_core.EmulatorCore.warm_up = timed(  # type: ignore[method-assign]
            "numba warm-up (plant)", emulator_core.EmulatorCore.warm_up)
        bus.BusPort.open = timed("bus open", bus.BusPort.open)  # type: ignore[method-assign]
        wiring.make_publisher = timed("zenoh publisher", wiring.make_publisher)
    dump()
    try:
        return int(cli.main(sys.argv[3:]) or 0)
    finally:
        PHASES.append(["exit", round(now_s(), 3), 0.0])
        dump()


if __name__ == "__main__":
    sys.exit(main())
