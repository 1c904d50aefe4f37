"""The ``Strategy`` interface: one tick in, one decision out, time passed by the caller.

Every strategy (adaptive, load-following, stop-start, ECMS) is the same compiled kernel
with a different ``strategy`` id, so the gateway, the simulator and replay run one copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gateway.ems.config import (
    WEAR_WEIGHT_MAX_KG_PER_PCT,
    ZONE_WEIGHT_MAX,
    EmsConfig,
    build_ems_params,
    new_ems_state,
)
from gateway.ems.equations import (
    MODE_CS,
    PROT_CELL_VOLTAGE,
    PROT_INPUT,
    PROT_MAX_APU,
    PROT_SOCL,
    ems_init,
)
from gateway.ems.step import ems_step
from vehicle.params import PlantParams

PROTECTION_NAMES = {
    PROT_MAX_APU: "max_apu",
    PROT_SOCL: "socl_boost",
    PROT_CELL_VOLTAGE: "cell_voltage",
    PROT_INPUT: "input_guard",
}


@dataclass(frozen=True)
class EmsInputs:
    """What the EMS measures each tick (Fig. 6 plus SoC, speed and plug-in power)."""

    pack_voltage_v: float
    pack_current_a: float  # positive = discharge
    dc_bus_voltage_v: float
    apu_current_a: float  # generator inverter DC output current
    soc_frac: float
    vehicle_speed_mps: float = 0.0
    charger_power_w: float = 0.0


@dataclass(frozen=True)
class EmsDecision:
    apu_demand_w: float  # after the 3 s filter and every limit: always in [0, APU max]
    apu_demand_raw_w: float  # argmin of eq. (12) (or the baseline's rule) before the filter
    chosen_window_s: int  # -1 when no window was chosen (CD mode, rule 1, baselines)
    p_dem_w: float
    p_dem_perceived_w: float
    socl_frac: float
    charge_sustaining: bool
    protections: int  # bit field, see PROTECTION_NAMES
    delta: float
    mean_apu_specific_cost_kg_j: float
    mean_eta_dis: float
    mean_eta_chg: float
    mean_chg_specific_cost_kg_j: float

    @property
    def protection_names(self) -> tuple[str, ...]:
        return tuple(name for bit, name in PROTECTION_NAMES.items() if self.protections & bit)


class Strategy(Protocol):
    name: str

    def reset(self, soc_frac: float) -> None: ...

    def step(self, inputs: EmsInputs) -> EmsDecision: ...


class KernelStrategy:
    """A strategy backed by the compiled EMS kernel; state lives in numpy records."""

    def __init__(self, config: EmsConfig, plant: PlantParams, soc_frac: float = 1.0) -> None:
        self.name = config.strategy
        self.config = config
        self.params = build_ems_params(config, plant)
        self.state = new_ems_state()
        self.reset(soc_frac)

    def reset(self, soc_frac: float) -> None:
        ems_init(self.state, self.params, float(soc_frac))

    def step(self, inputs: EmsInputs) -> EmsDecision:
        demand = ems_step(
            self.state, self.params,
            float(inputs.pack_voltage_v), float(inputs.pack_current_a),
            float(inputs.dc_bus_voltage_v), float(inputs.apu_current_a),
            float(inputs.soc_frac), float(inputs.vehicle_speed_mps), float(inputs.charger_power_w),
        )
        s = self.state[0]
        return EmsDecision(
            apu_demand_w=float(demand),
            apu_demand_raw_w=float(s["out_raw_w"]),
            chosen_window_s=int(s["out_window"]),
            p_dem_w=float(s["out_p_dem_w"]),
            p_dem_perceived_w=float(s["out_p_perceived_w"]),
            socl_frac=float(s["out_socl"]),
            charge_sustaining=int(s["mode"]) == MODE_CS,
            protections=int(s["out_protect"]),
            delta=float(s["out_delta"]),
            mean_apu_specific_cost_kg_j=float(s["out_s_apu"]),
            mean_eta_dis=float(s["out_eta_dis"]),
            mean_eta_chg=float(s["out_eta_chg"]),
            mean_chg_specific_cost_kg_j=float(s["out_s_chg"]),
        )

    def set_weights(self, wear_weight_kg_per_pct: float, zone_weight: float) -> None:
        """Change the section 6 weights between ticks (a journey's zone, a fleet's policy).

        The caller validates the values (the gateway checks the DBC frame's range); a value
        outside [0, max] or not finite raises ValueError and changes nothing.
        """
        for name, value, hi in (("wear_weight_kg_per_pct", wear_weight_kg_per_pct, WEAR_WEIGHT_MAX_KG_PER_PCT),
                                ("zone_weight", zone_weight, ZONE_WEIGHT_MAX)):
            if not (0.0 <= value <= hi):
                raise ValueError(f"ems.{name} = {value!r} outside [0, {hi:g}]")
        self.params[0]["wear_weight_kg_pct"] = float(wear_weight_kg_per_pct)
        self.params[0]["zone_weight"] = float(zone_weight)

    def weights(self) -> tuple[float, float]:
        """The section 6 weights in effect: (kg of fuel per % fade, emissions-zone weight)."""
        r = self.params[0]
        return float(r["wear_weight_kg_pct"]), float(r["zone_weight"])

    def trials(self) -> tuple[np.ndarray, np.ndarray]:
        """Trial APU powers (W) and their costs (kg/s) of the last tick, windows 0..20 s."""
        s = self.state[0]
        return s["trial_w"].copy(), s["trial_cost"].copy()


def make_strategy(config: EmsConfig, plant: PlantParams, soc_frac: float = 1.0) -> KernelStrategy:
    return KernelStrategy(config, plant, soc_frac)
