"""The chaos judge's one timeline: every time of a run mapped onto CLOCK_MONOTONIC (ns).

Three clocks stamp a chaos run: the scheduler's fault times and the listener's kernel receive
times are real time (CLOCK_REALTIME, ns since the Unix epoch); each process stamps its CAN log
and its records' ``bus_time`` with CLOCK_MONOTONIC plus an epoch offset it takes once at its
start (runtime/clock.py). On this machine real time drifted from monotonic time by ~5 ms/s
and once stepped by 5 s in the middle of a run, so comparing the listener's times with a
process's (or with the recording) is wrong by up to seconds after a minute. The scheduler
samples both clocks every 0.2 s (``chaos.json`` ``clock``); :class:`ClockMap` turns real time
into monotonic time from those samples, and :func:`process_offset` finds each process's
epoch offset by matching its own Tx frames with the listener's copies of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from runtime.bus import read_log

S = 1_000_000_000
MATCH_WINDOW_NS = S // 2  # a frame's copy on the bus is looked for within +-0.5 s of the guess


class ClockMap:
    """Real time -> monotonic time, interpolated between the scheduler's samples."""

    def __init__(self, samples: Sequence[Sequence[int]]) -> None:
        pairs = sorted((int(m), int(r)) for m, r in samples)
        self.mono = np.asarray([m for m, _ in pairs], dtype=np.float64)
        # a step back of real time would make the map ambiguous: keep it non-decreasing
        self.real = np.maximum.accumulate(np.asarray([r for _, r in pairs], dtype=np.float64))

    def to_mono(self, real_ns: np.ndarray | int) -> np.ndarray:
        values = np.asarray(real_ns, dtype=np.float64)
        if len(self.mono) < 2:  # an old run without samples: one clock
            return values.astype(np.int64)
        offset = np.interp(values, self.real, self.real - self.mono)  # real - mono at that moment
        return (values - offset).astype(np.int64)

    def scalar(self, real_ns: int) -> int:
        return int(self.to_mono(np.asarray([real_ns]))[0])


def own_tx(path: Path, arbitration_id: int) -> list[tuple[int, bytes]]:
    """(t_ns, data) of the process's own frames of one id; a log cut short counts as far as it reads."""
    frames: list[tuple[int, bytes]] = []
    try:
        for f in read_log(path):
            if not f.is_rx and f.arbitration_id == arbitration_id:
                frames.append((f.t_ns, bytes(f.data)))
    except Exception:  # noqa: BLE001 -- kill -9 or a full disk cut the last line
        pass
    return frames


def process_offset(own: Sequence[tuple[int, bytes]], bus_mono: dict[bytes, np.ndarray], guess_ns: int) -> int:
    """The epoch offset of a process: its stamp minus the monotonic time of the same frame on
    the bus (median over the frames found within :data:`MATCH_WINDOW_NS` of ``guess_ns``)."""
    diffs: list[int] = []
    for t, data in own:
        times = bus_mono.get(data)
        if times is None or not len(times):
            continue
        mono = t - guess_ns
        i = int(np.clip(np.searchsorted(times, mono), 1, max(1, len(times) - 1)))
        nearest = min((times[j] for j in {i - 1, i} if 0 <= j < len(times)), key=lambda c: abs(int(c) - mono))
        if abs(int(nearest) - mono) <= MATCH_WINDOW_NS:
            diffs.append(mono - int(nearest))
    return guess_ns + (int(np.median(diffs)) if diffs else 0)


def rows_to_mono(rows_ns: np.ndarray, lives: Sequence[tuple[int, int, int]]) -> np.ndarray:
    """Recorded ``bus_time`` values -> monotonic time, each by the offset of the incarnation whose
    life (monotonic start - 1 s .. stop + 1 s) it falls in; -1 where none does."""
    out = np.full(len(rows_ns), -1, dtype=np.int64)
    for offset, start, stop in lives:
        mono = rows_ns.astype(np.int64) - offset
        hit = (out < 0) & (mono >= start - S) & (mono <= stop + S)
        out[hit] = mono[hit]
    return out


def unrecorded(expected: np.ndarray, rec_ns: np.ndarray, rec_step: np.ndarray | None,
               windows: Sequence[tuple[int, int]], start: int, end: int, tol_ns: int) -> tuple[int, np.ndarray]:
    """(how many expected times outside the windows were checked, those no recording holds).

    Missing is a time with no recorded row within ``tol_ns`` and, with ``rec_step``, each hole
    in a recorded step sequence (k, then k + n with n > 1: the n - 1 ticks between, placed
    evenly in time) outside the windows; a restart starts a new, lower sequence.
    """
    def outside(t: np.ndarray) -> np.ndarray:
        keep = (t > start) & (t < end)
        for a, b in windows:
            keep &= ~((t >= a) & (t <= b))
        return keep

    want = expected[outside(expected)]
    order = np.argsort(rec_ns, kind="stable")
    have = rec_ns[order].astype(np.int64)
    missing = want
    if len(have) and len(want):
        idx = np.clip(np.searchsorted(have, want), 1, max(1, len(have) - 1))
        near = np.minimum(np.abs(have[idx] - want), np.abs(have[idx - 1] - want))
        missing = want[near > tol_ns]
    if rec_step is not None and len(have) > 1:
        steps = np.asarray(rec_step, dtype=np.float64)[order]
        jumps = np.diff(steps)
        lost = []
        for i in np.flatnonzero(jumps > 1):
            n = int(jumps[i])
            lost += [int(have[i] + (have[i + 1] - have[i]) * j / n) for j in range(1, n)]
        lost_ns = np.asarray(lost, dtype=np.int64)
        missing = np.union1d(missing, lost_ns[outside(lost_ns)])
    return len(want), np.sort(missing)
