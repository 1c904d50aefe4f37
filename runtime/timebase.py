"""One time base per run: where a process's ``sim_time`` starts and how it maps to bus time.

PURE: times come in as integer ns on the owner's injected clock (``runtime.clock``); nothing
here reads a clock. Three times describe every moment of a run (docs/TELEMETRY.md, Time):

- ``sim_time_s``: seconds since the run's first tick. The plant emulator's step 0 is that
  tick when an emulator drives the rig; the gateway follows it through the bus (lock-step:
  ``SIM_Step(k)`` means ``k * period``; real time: ``SIM_Step(k)`` received at ``t`` means the
  run started at ``t - k * period``). A gateway that has heard no real-time step (a real
  vehicle, or the emulator not started yet) counts from its own first tick.
- bus time: the CAN timestamps of the process's logs, i.e. its clock plus
  ``epoch_offset_ns`` (ns since the Unix epoch, taken once at start).
- ``run_start_ns``: the bus time of ``sim_time`` 0 as this process knows it, published with
  every real-time record so the recorder can put a process that joined late (or re-based
  its origin) on the recording's one timeline. Lock-step has none: there ``sim_time`` is the
  step number times the period in every process, whatever the wall clock did.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

# A real-time SIM_Step whose implied run start is this far from the one in use means a new or
# stalled emulator run: re-base. Below it, the difference is frame latency and jitter (ms).
REBASE_TOLERANCE_NS = 1_000_000_000
# ...but only once this many consecutive steps k, k+1, ... agree on the new origin: one forged
# CRC-valid SIM_Step (random step number) must not move sim_time by 1e11 s (the chaos run saw
# the recorder then reject every gateway record as out of range). The gateway passes its
# ``sync_resync_steps``, the same vote lock-step uses (docs/FAULTS.md rows 19, 19b).
REBASE_STEPS = 3


class TimeSource(StrEnum):
    OWN = "own"  # seconds since this process's own first tick
    EMULATOR = "emulator"  # the emulator's step 0, learnt from real-time SIM_Step frames
    LOCKSTEP = "lock-step"  # t_ns is already k * period (SIM_Step in lock-step)


@dataclass
class RunTimeBase:
    """The owner's ``sim_time`` origin; ``epoch_offset_ns`` turns its clock into bus time."""

    epoch_offset_ns: int = 0
    source: TimeSource = TimeSource.OWN
    origin_ns: int | None = None  # owner-clock time of sim_time 0 (None in lock-step)
    last_step: int | None = None  # the last step that was followed
    rebases: int = 0
    rebase_steps: int = REBASE_STEPS
    ignored_steps: int = 0  # steps that disagreed with the origin and were not (yet) followed
    # a proposed new origin: (implied origin ns, its latest step, consecutive steps agreeing)
    candidate: tuple[int, int, int] | None = None

    def use_lockstep(self) -> None:
        """Lock-step: the owner's ``t_ns`` is ``k * period`` itself; no origin, no run start."""
        self.source = TimeSource.LOCKSTEP
        self.origin_ns = None

    @property
    def lockstep(self) -> bool:
        return self.source is TimeSource.LOCKSTEP

    def start(self, t_ns: int) -> None:
        """The owner's first tick at ``t_ns``: the origin if nothing better is known yet."""
        if self.origin_ns is None and not self.lockstep:
            self.origin_ns = int(t_ns)

    def follow_step(self, t_ns: int, step: int, period_ns: int) -> str | None:
        """A real-time ``SIM_Step(step)`` received at ``t_ns``; a notice when the origin moves.

        The first one sets the origin to ``t_ns - step * period`` (the run started then, give or
        take the frame's latency). A later one that goes back (a new emulator run) or implies an
        origin off by more than :data:`REBASE_TOLERANCE_NS` moves it only when it is the
        ``rebase_steps``-th consecutive step (k, k+1, ...) agreeing on that new origin; until
        then it is ignored and counted (``ignored_steps``), so a forged step costs nothing.
        """
        if self.lockstep or step < 0 or period_ns <= 0:
            return None
        implied = int(t_ns) - step * int(period_ns)
        previous = self.origin_ns
        if self.source is not TimeSource.EMULATOR or previous is None:
            self.origin_ns, self.source, self.last_step, self.candidate = implied, TimeSource.EMULATOR, step, None
            shift_s = (implied - previous) * 1e-9 if previous is not None else 0.0
            return (f"time base: sim_time follows the emulator's real-time SIM_Step (step {step}; "
                    f"origin moved {shift_s:+.3f} s from this process's first tick)")
        went_back = self.last_step is not None and step <= self.last_step
        if not went_back and abs(implied - previous) <= REBASE_TOLERANCE_NS:
            self.last_step, self.candidate = step, None
            return None
        cand = self.candidate
        agreeing = cand[2] + 1 if cand is not None and step == cand[1] + 1 \
            and abs(implied - cand[0]) <= REBASE_TOLERANCE_NS else 1
        if agreeing < self.rebase_steps:
            self.candidate = (implied, step, agreeing)
            self.ignored_steps += 1
            return None
        self.origin_ns, self.last_step, self.candidate = implied, step, None
        self.rebases += 1
        why = "its steps went back (new run)" if went_back else "its clock moved"
        return (f"time base: the emulator {why}; sim_time re-based to its step {step} after {agreeing} "
                f"consecutive steps agreed (origin moved {(implied - previous) * 1e-9:+.3f} s)")

    def sim_time_s(self, t_ns: int) -> float:
        """Seconds since the run's first tick at owner-clock time ``t_ns``."""
        if self.lockstep or self.origin_ns is None:
            return t_ns * 1e-9
        return (t_ns - self.origin_ns) * 1e-9

    def bus_ns(self, clock_ns: int) -> int:
        """Owner-clock ``clock_ns`` as bus time (ns since the Unix epoch)."""
        return int(clock_ns) + self.epoch_offset_ns

    @property
    def run_start_ns(self) -> int | None:
        """Bus time of sim_time 0 (real time only; None in lock-step or before the first tick)."""
        if self.lockstep or self.origin_ns is None:
            return None
        return self.origin_ns + self.epoch_offset_ns
