"""EMS configuration: the calibration the controller carries, and its packing for the kernel.

``EmsConfig`` holds the strategy constants (frozen dataclass, TOML section ``[ems]``);
``build_ems_params`` combines it with the vehicle's battery and APU data (the look-up tables
of eqs. (2), (5), (6)) into the record the compiled step reads. Units: W, V, ohm, s, kg.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gateway.ems.equations import APU_POINTS, EMS_PARAMS_DTYPE, EMS_STATE_DTYPE, FILTER_MAX
from gateway.ems.strategies import DEFAULT_STRATEGY, ONLINE_STRATEGY_NAMES, strategy_spec
from gateway.ems.wear import pack_wear_params
from runtime.config import ConfigError, Origins, build, setting, where
from vehicle.params import PlantParams, pack_energy_j, pack_tables

WEAR_WEIGHT_MAX_KG_PER_PCT = 1000.0
ZONE_WEIGHT_MAX = 100.0


class EmsConfigError(ConfigError):
    """An EMS setting is outside its allowed range (the message names it)."""


@dataclass(frozen=True)
class EmsConfig:
    strategy: str = setting(DEFAULT_STRATEGY, choices=ONLINE_STRATEGY_NAMES,
                            doc="the online strategy (gateway/ems/strategies.py)")
    dt_s: float = setting(0.1, lo=0.01, hi=1.0, unit="s", doc="[paper] 3.1: 10 Hz")
    inverter_efficiency: float = setting(0.95, lo=0.5, hi=1.0, doc="[paper] 3.2: eta_inv of eq. (2)")
    fuel_lhv_j_per_kg: float = setting(43.0e6, lo=1e7, hi=1.5e8, unit="J/kg", doc="[paper] 3.2: Qf")
    transient_k_per_w_per_s: float = setting(0.07 / 10000.0, lo=0.0, hi=1e-3, unit="1/(W/s)",
                                             doc="[paper] 3.2: k = 7 % per 10 kW/s")
    transient_rate_cap_w_per_s: float = setting(
        0.0, lo=0.0, hi=1e7, unit="W/s",
        doc="reading of eq. (2)'s P-dot for a trial: 0 = the request's jump over one tick (default, "
        "docs/EMS.md); > 0 caps |P-dot| at this rate (20000 = the APU's slew limit)")
    cs_entry_soc_frac: float = setting(0.40, lo=0.05, hi=0.95, unit="fraction",
                                       doc="[paper] 3.4: CS entry at the 40 % lower SoC boundary")
    filter_s: float = setting(3.0, lo=0.1, hi=6.0, unit="s", doc="[paper] 3.4: 3 s output filter")
    socl_frac: float = setting(0.35, lo=0.0, hi=0.95, unit="fraction",
                               doc="[paper] 3.5.1 SoCL. ASSUMPTION: 35 %, the floor of the paper's baselines")
    socl_gain_per_frac: float = setting(10.0, lo=0.0, hi=100.0, unit="1/fraction",
                                        doc="[paper] 3.5.1: +10 % perceived demand per 1 % below SoCL")
    charge_recovery: int = setting(1, lo=0, hi=1, doc="rule 3, charge-sustaining recovery (ours, a section 3.5 "
                                   "law; docs/EMS.md): 1 = on, 0 = the paper's section 3.5 only")
    recovery_full_power_deficit_frac: float = setting(
        0.03, lo=0.001, hi=0.5, unit="fraction",
        doc="rule 3: the SoC deficit below SoCL at which the recovery power reaches the APU maximum")
    recovery_release_soc_frac: float = setting(
        0.40, lo=0.0, hi=0.95, unit="fraction",
        doc="rule 3: the best-efficiency APU power stays a trial from SoC < SoCL until this SoC")
    cell_voltage_limit_v: float = setting(2.1, lo=1.5, hi=3.5, unit="V", doc="[paper] 3.5.2: 2.1 V per cell")
    kinetic_recovery_frac: float = setting(0.5, lo=0.0, hi=1.0, unit="fraction",
                                           doc="[paper] 3.5.2 kinetic credit. ASSUMPTION: half the kinetic "
                                           "energy comes back on the way to rest")
    load_following_min_w: float = setting(3000.0, lo=0.0, hi=1e5, unit="W", doc="[paper] 5: 3 kW floor")
    latch_on_soc_frac: float = setting(0.35, lo=0.0, hi=0.95, unit="fraction",
                                       doc="[paper] 5: baselines run the APU at 35 kW below 35 %")
    latch_off_soc_frac: float = setting(0.40, lo=0.0, hi=0.95, unit="fraction", doc="[paper] 5: ... until 40 %")
    stop_start_power_w: float = setting(35000.0, lo=0.0, hi=1e6, unit="W", doc="[paper] 5: stop-start at 35 kW")
    ecms_equivalence: float = setting(1.0, lo=0.0, hi=10.0, doc="ECMS equivalence factor (not in the paper)")
    ecms_soc_target_frac: float = setting(0.40, lo=0.0, hi=1.0, unit="fraction", doc="ECMS SoC target")
    ecms_soc_gain: float = setting(20.0, lo=0.0, hi=1000.0, doc="ECMS SoC feedback gain")
    # Section 6 weights (docs/EMS.md): 0 is exactly the paper's cost; the gateway may change
    # both during a journey (EMS_WeightCmd frame or zenoh, docs/FAULTS.md).
    wear_weight_kg_per_pct: float = setting(
        0.0, lo=0.0, hi=WEAR_WEIGHT_MAX_KG_PER_PCT, unit="kg/%",
        doc="[paper] 6: battery-wear weight, kg of fuel per % of capacity fade a trial would cause")
    zone_weight: float = setting(
        0.0, lo=0.0, hi=ZONE_WEIGHT_MAX, unit="1",
        doc="[paper] 6: emissions-zone weight; fuel burned now costs (1 + w) times its mass in eq. (10)")
    # The online strategy (ours, gateway/ems/online.py; docs/EMS.md "The online strategy"):
    # one calibration for every cycle, chosen as docs/EMS.md states.
    online_power_w: float = setting(35000.0, lo=0.0, hi=1e6, unit="W",
                                    doc="online: APU power while on (35 kW = the locus optimum, Fig. 4); "
                                    "held inside the APU's [min, max]")
    online_mean_tau_s: float = setting(20.0, lo=0.1, hi=3600.0, unit="s",
                                       doc="online: time constant of the mean demand the start/stop rule reads")
    online_start_w: float = setting(30000.0, lo=0.0, hi=1e6, unit="W",
                                    doc="online: start early (below online_soc_start_frac) at this mean demand")
    online_stop_w: float = setting(15000.0, lo=0.0, hi=1e6, unit="W",
                                   doc="online: above online_soc_stop_frac, stop once the mean demand is below this")
    online_soc_low_frac: float = setting(0.33, lo=0.0, hi=0.95, unit="fraction",
                                         doc="online: thermostat floor, the APU starts below it whatever the demand")
    online_soc_start_frac: float = setting(0.40, lo=0.0, hi=0.95, unit="fraction",
                                           doc="online: below this SoC a high mean demand starts the APU")
    online_soc_stop_frac: float = setting(0.40, lo=0.0, hi=0.95, unit="fraction",
                                          doc="online: above this SoC a low mean demand stops the APU")
    online_soc_max_frac: float = setting(0.45, lo=0.0, hi=0.95, unit="fraction",
                                         doc="online: the APU stops above this SoC whatever the demand")
    online_min_on_s: float = setting(30.0, lo=0.0, hi=3600.0, unit="s",
                                     doc="online: minimum on time, spreads a start's cost over its fuel")
    online_start_slope: int = setting(1, lo=0, hi=1,
                                      doc="online: 1 = the start demand falls linearly from online_start_w at "
                                      "online_soc_start_frac to 0 at online_soc_low_frac; 0 = flat")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def make_ems_config(source: Origins = "defaults", **values: Any) -> EmsConfig:
    """Validated config; ``values`` override the defaults; ``source`` names where each came from."""
    cfg = build(EmsConfig, "ems", values, source, EmsConfigError)
    if cfg.latch_on_soc_frac > cfg.latch_off_soc_frac:
        raise EmsConfigError(f"{where(source, 'latch_on_soc_frac')}: ems.latch_on_soc_frac must not exceed "
                             "ems.latch_off_soc_frac")
    if cfg.recovery_release_soc_frac < cfg.socl_frac:
        raise EmsConfigError(f"{where(source, 'recovery_release_soc_frac')}: ems.recovery_release_soc_frac "
                             "must not be below ems.socl_frac")
    # the online strategy's band: floor <= start, stop <= top (docs/EMS.md)
    for lower, upper in (("online_soc_low_frac", "online_soc_start_frac"),
                         ("online_soc_low_frac", "online_soc_stop_frac"),
                         ("online_soc_start_frac", "online_soc_max_frac"),
                         ("online_soc_stop_frac", "online_soc_max_frac")):
        if getattr(cfg, lower) > getattr(cfg, upper):
            named = lower if where(source, lower) != "defaults" else upper
            raise EmsConfigError(f"{where(source, named)}: ems.{lower} = {getattr(cfg, lower):g} must not exceed "
                                 f"ems.{upper} = {getattr(cfg, upper):g}")
    if round(cfg.filter_s / cfg.dt_s) > FILTER_MAX:
        raise EmsConfigError(f"{where(source, 'filter_s')}: ems.filter_s / ems.dt_s exceeds {FILTER_MAX} ticks")
    return cfg


def build_ems_params(cfg: EmsConfig, plant: PlantParams) -> np.ndarray:
    """The kernel's parameter record: strategy constants + the vehicle's look-up tables."""
    rec = np.zeros(1, EMS_PARAMS_DTYPE)
    r = rec[0]
    r["strategy"] = strategy_spec(cfg.strategy).kernel_id
    r["dt_s"] = cfg.dt_s
    r["apu_max_w"] = plant.apu.max_power_w
    r["apu_min_w"] = plant.apu.min_power_w
    r["inverter_eff"] = cfg.inverter_efficiency
    r["q_f_j_kg"] = cfg.fuel_lhv_j_per_kg
    r["k_transient_per_w_s"] = cfg.transient_k_per_w_per_s
    r["rate_cap_w_s"] = cfg.transient_rate_cap_w_per_s
    locus = plant.locus
    if len(locus.engine_efficiency) > APU_POINTS:
        raise EmsConfigError("APU locus table longer than the kernel's capacity")
    r["apu_step_w"] = locus.step_w
    r["apu_n"] = len(locus.engine_efficiency)
    # eta_apu of eq. (2) is the engine + generator locus efficiency (Fig. 4); the inverter
    # enters eq. (2) separately through eta_inv.
    r["apu_eta"][: len(locus.engine_efficiency)] = locus.engine_efficiency
    tables = pack_tables(plant.battery)
    r["ocv_pack_v"][:] = tables["ocv_pack_v"]
    r["r_dis_pack_ohm"][:] = tables["r_dis_pack_ohm"]
    r["r_chg_pack_ohm"][:] = tables["r_chg_pack_ohm"]
    r["n_series"] = plant.battery.cells_series
    r["cell_v_limit"] = cfg.cell_voltage_limit_v
    r["pack_energy_j"] = pack_energy_j(plant.battery)
    r["cs_entry_soc"] = cfg.cs_entry_soc_frac
    r["socl_frac"] = cfg.socl_frac
    r["socl_gain_per_frac"] = cfg.socl_gain_per_frac  # 10 per unit SoC = 10 % per 1 %
    r["recovery_on"] = cfg.charge_recovery
    r["recovery_w_per_frac"] = plant.apu.max_power_w / cfg.recovery_full_power_deficit_frac
    r["recovery_release_soc"] = cfg.recovery_release_soc_frac
    r["vehicle_mass_kg"] = plant.vehicle.test_mass_kg
    r["kinetic_recovery_frac"] = cfg.kinetic_recovery_frac
    r["filter_ticks"] = int(round(cfg.filter_s / cfg.dt_s))
    r["lf_min_w"] = cfg.load_following_min_w
    r["latch_on_soc"] = cfg.latch_on_soc_frac
    r["latch_off_soc"] = cfg.latch_off_soc_frac
    r["ss_power_w"] = min(cfg.stop_start_power_w, plant.apu.max_power_w)
    r["ecms_equivalence"] = cfg.ecms_equivalence
    r["ecms_soc_target"] = cfg.ecms_soc_target_frac
    r["ecms_soc_gain"] = cfg.ecms_soc_gain
    r["wear_weight_kg_pct"] = cfg.wear_weight_kg_per_pct
    r["zone_weight"] = cfg.zone_weight
    pack_wear_params(r, plant)
    r["online_power_w"] = min(max(cfg.online_power_w, plant.apu.min_power_w), plant.apu.max_power_w)
    r["online_mean_gain"] = min(1.0, cfg.dt_s / cfg.online_mean_tau_s)  # first-order filter per tick
    r["online_start_w"] = cfg.online_start_w
    r["online_stop_w"] = cfg.online_stop_w
    r["online_soc_low"] = cfg.online_soc_low_frac
    r["online_soc_start"] = cfg.online_soc_start_frac
    r["online_soc_stop"] = cfg.online_soc_stop_frac
    r["online_soc_max"] = cfg.online_soc_max_frac
    r["online_min_on_ticks"] = int(round(cfg.online_min_on_s / cfg.dt_s))
    r["online_start_slope"] = cfg.online_start_slope
    return rec


def new_ems_state() -> np.ndarray:
    return np.zeros(1, EMS_STATE_DTYPE)
