"""Shared by the telemetry tests: a free loopback port and polling another thread's progress."""

from __future__ import annotations

import time
from collections.abc import Callable

from gateway.app.telemetry_wiring import free_loopback_port as free_port

__all__ = ["free_port", "wait_for"]


def wait_for(predicate: Callable[[], object], timeout_s: float = 90.0) -> bool:
    """Poll a condition on another thread's progress (never asserts on elapsed time).

    The timeout only bounds how long a broken run hangs: a loaded CI machine (load 8-12 on 2
    cores) took longer than the former 15 s to route a zenoh sample, which failed a correct run.
    """
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
