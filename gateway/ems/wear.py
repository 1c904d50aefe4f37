"""The EMS's estimate of the battery wear a trial would cause: section 6's wear term.

The paper's section 6 proposes a weighted multi-objective cost (fuel, battery life,
emissions). Our wear term is ``w · dQ/dt`` in kg/s: the weight w (kg of fuel per % of
capacity fade, ``EmsConfig.wear_weight_kg_per_pct``) times the rate at which the trial's
battery current would fade the cells' capacity, from the same Wang et al. (2011) model as the
plant (vehicle/ageing.py): the marginal fade per Ah at the trial's C-rate, ``0.55 ·
S(c, T)^(1/0.55) · Q^(1 - 1/0.55)``, times the cell's |I|/3600. Choices (docs/EMS.md):

* the pack current is ``P_bat / V_oc`` (the trial's battery power over the open-circuit
  voltage), shared equally by the parallel cells;
* the temperature is the nominal cell temperature (the vehicle's ambient, ``ageing.
  ambient_temp_c``), not a measurement: the bus carries no cell temperature;
* Q is the pack's cycle fade at the start of the trip (the BMS's state of health), held for
  the trip: a full tank adds ~0.02 % to the 7.5 % of the shipped mid-life pack, so
  integrating the EMS's own Ah would move the price by ~0.2 %.

The DP prices the same function (``fade_rate_pct_per_s``) on its own model's current.
Units: W, V, A, Ah, K, %, s, kg.
"""

from __future__ import annotations

from typing import Any

from numba import njit

from vehicle.ageing import cycle_fade_per_ah, cycle_stress
from vehicle.params import PlantParams


def pack_wear_params(r: Any, plant: PlantParams) -> None:
    """Fill the EMS parameter record's ``wear_*`` fields from the vehicle's battery and ageing."""
    r["wear_n_parallel"] = plant.battery.cells_parallel
    r["wear_cell_capacity_ah"] = plant.battery.cell_capacity_ah
    r["wear_temp_k"] = plant.ageing.ambient_k
    r["wear_cycle_fade_pct"] = plant.ageing.initial_cycle_fade_pct


@njit(cache=True)
def fade_rate_pct_per_s(pack_current_a: float, n_parallel: float, cell_capacity_ah: float,
                        temp_k: float, cycle_fade_pct: float) -> float:
    """Capacity fade rate, % per s, that this pack current causes (0 at no current)."""
    i_cell = abs(pack_current_a) / n_parallel
    if not (i_cell > 0.0):
        return 0.0
    stress = cycle_stress(i_cell / cell_capacity_ah, temp_k)
    return cycle_fade_per_ah(cycle_fade_pct, stress) * i_cell / 3600.0


@njit(cache=True)
def trial_wear_cost(pr, p_bat_w: float, voc_v: float) -> float:
    """Section 6 wear term of a trial, kg/s: the weight times the fade rate of P_bat / V_oc."""
    rate = fade_rate_pct_per_s(p_bat_w / voc_v, pr.wear_n_parallel, pr.wear_cell_capacity_ah,
                               pr.wear_temp_k, pr.wear_cycle_fade_pct)
    return pr.wear_weight_kg_pct * rate
