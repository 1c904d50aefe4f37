"""Commands to a gateway over zenoh: ``hil/<rig>/cmd/ems_weights``, the rig's section 6 weights.

Any local peer can put on ``hil/**`` (docs/TELEMETRY.md, Untrusted samples), so every sample
is untrusted. The publisher declares the subscriber with a ring channel (the newest
:data:`RING_SAMPLES` samples, oldest dropped by zenoh: no Python callback runs on zenoh's
threads, which could abort the process at interpreter exit) and attaches its non-blocking
poll to a :class:`CommandInbox`. The gateway loop calls ``take()`` between ticks: it drains at
most ``RING_SAMPLES`` samples, checks each, keeps the newest good command and counts the rest
by reason. Nothing here raises (a bug is counted as ``internal``). No zenoh import.

Accepted payload: at most :data:`MAX_COMMAND_BYTES` of UTF-8 JSON, one object whose keys
are a non-empty subset of the limits given (for the weights: ``wear_weight_kg_per_pct`` kg of
fuel per % capacity fade and ``zone_weight``, EmsConfig's names and units), each a finite
number (not a bool) inside its ``[lo, hi]``. A missing key leaves that weight as it is.
Example: ``{"zone_weight": 3.0}``.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from runtime.telemetry.registry import KEY_ROOT, check_rig

WEIGHTS_COMMAND = "cmd/ems_weights"
MAX_COMMAND_BYTES = 512  # a genuine command is ~60 bytes
RING_SAMPLES = 16  # samples kept between two takes (one tick): a flood keeps only the newest
REASONS = (
    "too_large",     # more than MAX_COMMAND_BYTES
    "not_json",      # not UTF-8 JSON (nesting too deep included)
    "not_object",    # JSON, but not one object
    "bad_field",     # an unknown key, or no key at all
    "not_number",    # a value that is not a finite number (NaN, inf, a string, a bool, null)
    "out_of_range",  # a number outside its [lo, hi]
    "internal",      # a bug in the checks: the sample is dropped, the gateway goes on
)


class CommandRejected(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def command_key(rig: str, command: str = WEIGHTS_COMMAND) -> str:
    """``hil/<rig>/cmd/ems_weights``: where the rig's weight commands to ``rig``'s gateway go."""
    return f"{KEY_ROOT}/{check_rig(rig)}/{command}"


def parse_command(payload: bytes, limits: Mapping[str, tuple[float, float]]) -> dict[str, float]:
    """The checked command (key -> float) or CommandRejected naming the reason and the key."""
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandRejected("too_large", f"{len(payload)} bytes > {MAX_COMMAND_BYTES}")
    try:
        obj = json.loads(payload)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise CommandRejected("not_json", str(exc)[:120]) from None
    if not isinstance(obj, dict):
        raise CommandRejected("not_object", f"a JSON {type(obj).__name__}, not an object")
    unknown = sorted(set(obj) - set(limits))
    if unknown or not obj:
        raise CommandRejected("bad_field", f"keys {unknown[:4] if unknown else 'none'}; allowed: {', '.join(limits)}")
    out: dict[str, float] = {}
    for key, value in obj.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                (isinstance(value, float) and not math.isfinite(value)):
            raise CommandRejected("not_number", f"{key} = {str(value)[:40]!r}")
        lo, hi = limits[key]
        if not lo <= value <= hi:  # compared before float(): a 400-digit int does not overflow
            raise CommandRejected("out_of_range", f"{key} = {str(value)[:40]} outside [{lo:g}, {hi:g}]")
        out[key] = float(value)
    return out


class Payload(Protocol):
    """What a received sample's payload offers (zenoh's ZBytes): its size before any copy."""

    def __len__(self) -> int: ...

    def to_bytes(self) -> bytes: ...


Poll = Callable[[], Payload | None]


class CommandInbox:
    """The newest good command and the count of rejects; ``offer`` may be called from any
    thread, ``take`` drains the attached poll (the loop's thread, between ticks)."""

    def __init__(self, limits: Mapping[str, tuple[float, float]]) -> None:
        self.limits = dict(limits)
        self._poll: Poll | None = None
        self._lock = threading.Lock()
        self._latest: dict[str, float] | None = None
        self._new_rejects: dict[str, int] = {}
        self.accepted = 0
        self.rejected: dict[str, int] = dict.fromkeys(REASONS, 0)

    def offer(self, payload: bytes) -> str | None:
        """Check one sample (any thread); None if taken, else the reason. Never raises."""
        try:
            command = parse_command(bytes(payload), self.limits)
            reason = None
        except CommandRejected as exc:
            command, reason = None, exc.reason
        except Exception:  # a bug here must not reach zenoh's callback
            command, reason = None, "internal"
        with self._lock:
            if command is not None:
                # merged: two samples between ticks, one per weight, both count
                self._latest = {**(self._latest or {}), **command}
                self.accepted += 1
            else:
                assert reason is not None
                self.rejected[reason] += 1
                self._new_rejects[reason] = self._new_rejects.get(reason, 0) + 1
        return reason

    def attach(self, poll: Poll | None) -> None:
        """The subscriber's non-blocking receive (None: detached, e.g. the session closed)."""
        self._poll = poll

    def _drain(self) -> None:
        poll = self._poll
        for _ in range(RING_SAMPLES if poll is not None else 0):
            try:
                payload = poll() if poll is not None else None
                if payload is None:
                    return
                size = len(payload)  # judged before copying: a huge sample is never copied
                data = payload.to_bytes() if size <= MAX_COMMAND_BYTES else b" " * (MAX_COMMAND_BYTES + 1)
            except Exception:  # a closed subscriber, a broken sample: counted, the loop goes on
                with self._lock:
                    self.rejected["internal"] += 1
                    self._new_rejects["internal"] = self._new_rejects.get("internal", 0) + 1
                return
            self.offer(data)

    def take(self) -> tuple[dict[str, float] | None, dict[str, int]]:
        """Drain the attached poll, then (the command received since the last take, or None;
        rejects since then by reason). Never raises."""
        self._drain()
        with self._lock:
            command, self._latest = self._latest, None
            rejects, self._new_rejects = self._new_rejects, {}
        return command, rejects

    def counts(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "rejected": {k: v for k, v in self.rejected.items() if v}}
