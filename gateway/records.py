"""The ``gateway/ems`` telemetry record of one tick (field names from runtime/telemetry/registry.py).

PURE. NaN (and window -1, empty protections) where the EMS did not run. Units in the names.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dbc.messages import TRIAL_WINDOWS_S
from gateway.ems.strategy import EmsDecision, EmsInputs


def ems_record(common: dict[str, Any], inputs: EmsInputs | None, decision: EmsDecision | None,
               trials: tuple[np.ndarray, np.ndarray] | None, mode: str, demand_w: float,
               fault_count: int, frames_ok: int, frames_bad: int, lag_s: float,
               weights: tuple[float, float, str] = (0.0, 0.0, "config")) -> dict[str, Any]:
    """``weights``: the section 6 weights in effect this tick (wear kg/%, zone) and their source."""
    nan = math.nan
    if trials is not None:
        trials_w, trials_cost = trials[0].tolist(), trials[1].tolist()
    else:
        trials_w = trials_cost = [nan] * len(TRIAL_WINDOWS_S)
    i, d = inputs, decision
    return {
        **common,
        "pack_voltage_v": i.pack_voltage_v if i else nan,
        "pack_current_a": i.pack_current_a if i else nan,
        "dc_bus_voltage_v": i.dc_bus_voltage_v if i else nan,
        "apu_current_a": i.apu_current_a if i else nan,
        "soc_frac": i.soc_frac if i else nan,
        "vehicle_speed_mps": i.vehicle_speed_mps if i else nan,
        "p_dem_w": d.p_dem_w if d else nan,
        "p_dem_perceived_w": d.p_dem_perceived_w if d else nan,
        "trial_power_w": trials_w,
        "trial_cost_kg_s": trials_cost,
        "chosen_window_s": d.chosen_window_s if d else -1,
        "apu_demand_raw_w": d.apu_demand_raw_w if d else nan,
        "apu_demand_w": demand_w,
        "delta": d.delta if d else nan,
        "mean_apu_specific_cost_kg_j": d.mean_apu_specific_cost_kg_j if d else nan,
        "mean_eta_dis": d.mean_eta_dis if d else nan,
        "mean_eta_chg": d.mean_eta_chg if d else nan,
        "mean_chg_specific_cost_kg_j": d.mean_chg_specific_cost_kg_j if d else nan,
        "socl_frac": d.socl_frac if d else nan,
        "mode": mode,
        "protections": ",".join(d.protection_names) if d else "",
        "fault_count": fault_count,
        "frames_ok": frames_ok,
        "frames_bad": frames_bad,
        "tick_lag_s": lag_s,
        "wear_weight_kg_per_pct": weights[0],
        "zone_weight": weights[1],
        "weights_source": weights[2],
    }
