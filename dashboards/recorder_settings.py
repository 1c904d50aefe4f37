"""The ``[recorder]`` section of the one config system: what ``hil record`` writes and how.

Each field is a setting (runtime/config.py: unit, range, meaning); ``hil record``'s flags are
the same as ``--set recorder.<key>=...`` (``FILE.rrd`` is ``recorder.output``), and the app
layers them with ``HIL_RECORDER__<KEY>``, ``--config FILE`` and these defaults
(gateway/app/config.py). Where the recorder connects is the ``[telemetry]`` section's
(runtime/telemetry/settings.py).

Units: sizes in MB (10^6 bytes), times in wall seconds. Zero means "off" for the rotation
limits and the live port (TOML has no null). Light at import: no zenoh, no rerun.
"""

from __future__ import annotations

from dataclasses import dataclass

from dashboards.disk import DEFAULT_MARGIN_MB
from runtime.config import ConfigError, setting, validate
from runtime.telemetry.registry import KEY_ROOT, check_rig

DEFAULT_KEY = f"{KEY_ROOT}/**"


class RecorderConfigError(ConfigError):
    """A ``[recorder]`` setting out of its range (names its source when it has one)."""


def _check_rig_filter(rig: str) -> None:
    if rig:  # "": every rig that recorder.key matches
        check_rig(rig)


def _check_key(key: str) -> None:
    if not key.startswith(f"{KEY_ROOT}/"):
        raise ValueError(f"key expression {key!r} must start with {KEY_ROOT}/ (e.g. {DEFAULT_KEY})")


@dataclass(frozen=True)
class RecorderSettings:
    output: str = setting("", doc="the .rrd file to write ({rig} is replaced per rig); the FILE.rrd "
                          "argument; empty: it must be given")
    rig: str = setting("", doc="record only this rig, into exactly the output file (flag --rig); "
                       "empty: every rig recorder.key matches", rule=_check_rig_filter)
    key: str = setting(DEFAULT_KEY, doc="zenoh key expression when no rig is given (flag --key)", rule=_check_key)
    rotate_mb: float = setting(0.0, unit="MB", lo=0.0, hi=1e6,
                               doc="start a new part past this size; 0: never (flag --rotate-mb)")
    rotate_s: float = setting(0.0, unit="s", lo=0.0, hi=1e7,
                              doc="start a new part every this many seconds; 0: never (flag --rotate-s)")
    flush_s: float = setting(10.0, unit="s", lo=0.01, hi=3600.0,
                             doc="write buffered data to the file this often: what a kill -9 can lose "
                             "(flag --flush-s)")
    disk_reserve_mb: float = setting(DEFAULT_MARGIN_MB, unit="MB", lo=0.0, hi=1e6,
                                     doc="free space to leave on the disk beside each flush and the footer; "
                                     "with less, the file is closed cleanly and hil record exits 3 "
                                     "(flag --disk-reserve-mb)")
    progress_s: float = setting(5.0, unit="s", lo=0.01, hi=3600.0,
                                doc="a progress line this often (flag --progress-s)")
    quiet: bool = setting(False, doc="no progress lines (flag --quiet)")
    compact: bool = setting(True, doc="compact each file when it is closed, rerun rrd optimize (flag --no-compact)")
    live_port: int = setting(0, unit="TCP port", lo=0, hi=65535,
                             doc="also serve the recording live on rerun+http://127.0.0.1:PORT/proxy; "
                             "0: no live view (flag --live-port)")

    def __post_init__(self) -> None:
        validate(self, "recorder", RecorderConfigError)
        if self.rig and self.key != DEFAULT_KEY:
            raise RecorderConfigError(f"recorder.rig {self.rig!r} and recorder.key {self.key!r}: set one of them")

    def subscription(self) -> str:
        """What to record: the rig, else the key expression (dashboards.recorder.subscription)."""
        return self.rig or self.key
