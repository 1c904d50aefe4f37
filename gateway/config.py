"""The gateway service's settings (section ``[gateway]``, with ``[mode]`` nested): checks of
received frames, plausibility, buffers and warnings. Light: the config system imports it
without the codec. Units in the names and on each field."""

from __future__ import annotations

from dataclasses import dataclass, field

from gateway.mode import ModeConfig
from runtime.config import ConfigError, setting, validate


class GatewayConfigError(ConfigError):
    """A gateway setting outside its allowed range (the message names it)."""


@dataclass(frozen=True)
class GatewayConfig:
    timeout_periods: float = setting(3.0, lo=0.5, hi=100.0, unit="DBC periods", doc="freshness timeout")
    max_counter_jump: int = setting(3, lo=1, hi=15, unit="counts", doc="largest alive-counter step still in sequence")
    resync_frames: int = setting(1, lo=0, hi=100, unit="frames", doc="in-sequence frames rejected after a counter jump")
    plausibility_voltage_v: float = setting(
        20.0, lo=0.1, hi=1000.0, unit="V",
        doc="DC bus and pack terminal voltage are one node in the 414E: a larger gap is a sensor fault")
    plausibility_ticks: int = setting(5, lo=1, hi=1000, unit="ticks", doc="consecutive ticks before the mismatch is an event")
    pending_limit: int = setting(512, lo=8, hi=1_000_000, unit="frames", doc="lock-step buffer of frames awaiting their SIM_Step")
    sync_window_steps: int = setting(10, lo=1, hi=1000, unit="steps",
                                     doc="lock-step: a SIM_Step is accepted only this many steps after the last (gateway/sync.py)")
    # 1 would let a single forged step renumber the run
    sync_resync_steps: int = setting(3, lo=2, hi=100, unit="steps",
                                     doc="consecutive steps outside the window that adopt their numbering "
                                         "(lock-step), or that agree on a new run start (real time)")
    max_frames_per_tick: int = setting(1024, lo=16, hi=65536, unit="frames",
                                       doc="real time: frames judged per tick at most; a flood beyond is shed (gateway/intake.py)")
    keep_frames_per_id: int = setting(8, lo=1, hi=65536, unit="frames",
                                      doc="the newest frames of each of our ids a flood leaves")
    warn_interval_s: float = setting(1.0, lo=0.0, hi=3600.0, unit="s", doc="rate limit of warnings per kind")
    epoch_offset_ns: int = 0  # added to t_ns in telemetry (ns since the Unix epoch); set by the clock, not a setting
    mode: ModeConfig = field(default_factory=ModeConfig)

    def __post_init__(self) -> None:
        validate(self, "gateway", GatewayConfigError)
        if self.keep_frames_per_id > self.max_frames_per_tick:
            raise GatewayConfigError("gateway.keep_frames_per_id must not exceed gateway.max_frames_per_tick")
