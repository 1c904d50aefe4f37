"""Which section 6 weights the EMS uses this tick: configured, set by the rig, or commanded on the bus.

PURE: no clock, no bus, no zenoh. Weights are (``wear_weight_kg_per_pct`` kg of fuel per %
of capacity fade, ``zone_weight`` dimensionless: APU fuel costs (1 + w) times its mass).

Three sources, one rule (docs/FAULTS.md rows 30-37):

* ``config``: ``ems.wear_weight_kg_per_pct`` / ``ems.zone_weight`` (``--set``, env,
  ``--config``) are the start values;
* ``zenoh``: a rig command (``hil/<rig>/cmd/ems_weights``) replaces them for the rest of the
  run -- an operator's deliberate setting, held until the next one (the *base* weights);
* ``bus``: the ``EMS_WeightCmd`` frame overrides the base while it is fresh (the input
  monitor's rule: 3 cycles, 3 s). When its sender stops, the gateway goes back to the base.

Why back to the base rather than holding the last bus value: a sender that died cannot
withdraw its command, so a zone weight held for the rest of a journey would keep costing
fuel after the zone is left; the base weights are what the run's recorded configuration
(and the rig's last command) say, so a recording explains itself; and it is the rule every
other input follows (stale = not used). A bad command never gets here: the monitor rejects
bad frames (CRC, counter, range) and the rig path checks every sample before it offers one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

SOURCES = ("config", "zenoh", "bus")


@dataclass(frozen=True, slots=True)
class Weights:
    wear_weight_kg_per_pct: float
    zone_weight: float

    def describe(self) -> str:
        return f"wear {self.wear_weight_kg_per_pct:g} kg/%, zone {self.zone_weight:g}"


def weights_problem(weights: Weights, wear_max: float, zone_max: float) -> str | None:
    """Why ``weights`` cannot be used (not finite, outside [0, max]), or None."""
    for name, value, hi in (("wear_weight_kg_per_pct", weights.wear_weight_kg_per_pct, wear_max),
                            ("zone_weight", weights.zone_weight, zone_max)):
        if not isinstance(value, float | int) or isinstance(value, bool) or not math.isfinite(value):
            return f"{name} = {value!r} is not a finite number"
        if not 0.0 <= value <= hi:
            return f"{name} = {value!r} outside [0, {hi:g}]"
    return None


class WeightSelector:
    """The weights in effect and where they came from; ``select`` once per tick."""

    def __init__(self, configured: Weights) -> None:
        self.base = configured
        self.base_source = "config"
        self.in_effect = configured
        self.source = "config"
        self.changes = 0  # changes of the weights in effect (not counting the start values)

    def rig_command(self, weights: Weights) -> None:
        """A checked rig command: the new base (in effect from the next ``select`` unless the
        bus command overrides it)."""
        self.base = weights
        self.base_source = "zenoh"

    def select(self, bus: Weights | None) -> tuple[Weights, str | None]:
        """The weights for this tick given the fresh bus command (None: none, or stale), and a
        notice text when they or their source changed (None otherwise)."""
        wanted, source = (bus, "bus") if bus is not None else (self.base, self.base_source)
        if wanted == self.in_effect and source == self.source:
            return wanted, None
        if source != "bus" and self.source == "bus":
            text = (f"weight command EMS_WeightCmd stale: back to the {source} weights "
                    f"({wanted.describe()})")
        else:
            text = f"weights now {wanted.describe()} (from {source})"
        if wanted != self.in_effect:
            self.changes += 1
        self.in_effect, self.source = wanted, source
        return wanted, text


class WeightedStrategy(Protocol):
    def set_weights(self, wear_weight_kg_per_pct: float, zone_weight: float) -> None: ...

    def weights(self) -> tuple[float, float]: ...


class WeightControl:
    """The gateway's side: picks the weights each tick and sets them on the strategy.

    ``message``: the weight command's message name in the codec (None: the bus carries none).
    ``wear_max``/``zone_max``: EmsConfig's ranges, which the rig commands are checked against.
    """

    def __init__(self, configured: Weights, strategy: WeightedStrategy, message: str | None,
                 wear_max: float, zone_max: float) -> None:
        self.selector = WeightSelector(configured)
        self.strategy = strategy
        self.message = message
        self.wear_max, self.zone_max = wear_max, zone_max
        self.rig_accepted = 0
        self.rig_rejected = 0

    def on_rig(self, command: Mapping[str, float]) -> str | None:
        """A rig command (either weight or both; a missing one stays as it is): None if taken
        as the new base weights, else why not (counted)."""
        base = self.selector.base
        unknown = sorted(set(command) - {"wear_weight_kg_per_pct", "zone_weight"})
        weights = Weights(command.get("wear_weight_kg_per_pct", base.wear_weight_kg_per_pct),
                          command.get("zone_weight", base.zone_weight))
        problem = f"unknown keys {unknown}" if unknown else weights_problem(weights, self.wear_max, self.zone_max)
        if problem is not None:
            self.rig_rejected += 1
            return problem
        self.rig_accepted += 1
        self.selector.rig_command(weights)
        return None

    def select(self, fresh: Mapping[str, bool], fields: Mapping[str, Mapping[str, float]]
               ) -> tuple[str, str] | None:
        """Pick and set this tick's weights from the monitor's view; a (level, text) notice
        when they changed. Never raises."""
        bus: Weights | None = None
        if self.message is not None and fresh.get(self.message, False):
            f = fields[self.message]
            bus = Weights(f["wear_weight_kg_per_pct"], f["zone_weight"])
        weights, text = self.selector.select(bus)
        if text is None:
            return None
        try:
            self.strategy.set_weights(weights.wear_weight_kg_per_pct, weights.zone_weight)
        except ValueError as exc:  # the monitor checked the DBC range, which is EmsConfig's
            return ("ERROR", f"weights not applied: {exc}")
        return ("WARN" if self.source != "bus" and "stale" in text else "INFO", text)

    @property
    def source(self) -> str:
        return self.selector.source

    def record(self) -> tuple[float, float, str]:
        """(wear kg/%, zone, source) as the EMS has them now, for the telemetry record."""
        wear, zone = self.strategy.weights()
        return wear, zone, self.selector.source

    def status(self, accepted: Mapping[str, int], errors: Mapping[str, Mapping[str, int]]) -> dict[str, Any]:
        """The weights in effect, their source and the command counts (the status query)."""
        wear, zone, source = self.record()
        name = self.message
        return {"wear_weight_kg_per_pct": wear, "zone_weight": zone, "source": source,
                "changes": self.selector.changes,
                "bus_accepted": accepted.get(name, 0) if name else 0,
                "bus_rejected": sum(errors.get(name, {}).values()) if name else 0,
                "rig_accepted": self.rig_accepted, "rig_rejected": self.rig_rejected}
