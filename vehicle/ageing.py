"""Semi-empirical LiFePO4 capacity fade, one copy for the plant, the EMS and the DP.

Cycle ageing, Wang et al., "Cycle-life model for graphite-LiFePO4 cells", J. Power Sources
196 (2011) 3942-3948 (A123 ANR26650 cells, our cell class):

    Q_loss [%] = B(c) * exp(-(31700 - 370.3 c) / (R T)) * Ah^0.55

with c the C-rate, T in K, Ah the cell's charge throughput in Ah. The product
``B(c) exp(..)`` is the *stress* S (% per Ah^z). Under changing conditions the fade is
accumulated with an equivalent throughput: the Ah at which the present stress would have
caused the fade already there, Ah_eq = (Q / S)^(1/z); a step of dAh at stress S then gives
Q' = S (Ah_eq + dAh)^z. This is exact for constant conditions (it reproduces the closed form
for any step size) and needs no state but Q itself. Its slope, the marginal fade per Ah,
is dQ/dAh = z S^(1/z) Q^(1 - 1/z): what the EMS and the DP price (gateway/ems/wear.py).

Calendar ageing, Naumann et al., "Analysis and modeling of calendar aging of a commercial
LiFePO4/graphite cell", J. Energy Storage 17 (2018) 153-169, Table 5.1 of the accompanying
thesis (Sony/Murata LFP cell: ASSUMPTION that our A123-class cell ages alike):

    Q_cal [%] = k_ref exp(-Ea/R (1/T - 1/T_ref)) (c (SoC - 0.5)^3 + d) * sqrt(t)

with k_ref = 0.0012571 % s^-0.5, Ea = 17126 J/mol, c = 2.8575, d = 0.60225, T_ref = 298.15 K,
t in s, accumulated with a virtual time t* = (Q / k)^2, as Naumann does (exact for constant
storage conditions). Units: %, Ah, A, K, s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GAS_CONSTANT_J_PER_MOL_K = 8.314  # Wang et al. 2011 use R = 8.314
# Wang et al. 2011, Table 3: pre-exponential factor B by C-rate. 0.5C = 31630 and 2C = 21681
# are cross-checked here against Goebel/Hesse's implementation of the model for the A123
# cell (B = 31630 - (2c/3 - 1/3) 9949); ASSUMPTION: 6C = 12934 and 10C = 15512 as recalled
# from the same table, not cross-checked; linear interpolation between the points and the
# end values beyond them (ASSUMPTION: the model was fitted on 0.5C-10C, so the C-rate is
# clamped to that range).
WANG_C_RATE = np.array([0.5, 2.0, 6.0, 10.0])
WANG_B = np.array([31630.0, 21681.0, 12934.0, 15512.0])
WANG_EA_J_PER_MOL = 31700.0  # Wang et al. 2011, eq. (3): Ea = 31700 - 370.3 c J/mol
WANG_EA_PER_C_RATE = 370.3
WANG_Z = 0.55  # Wang et al. 2011: power-law factor of the throughput
C_RATE_MIN, C_RATE_MAX = 0.5, 10.0
# Naumann et al. 2018, Table 5.1: calendar capacity loss, sqrt(t) model
NAUMANN_K_REF_PCT_PER_SQRT_S = 0.0012571
NAUMANN_EA_J_PER_MOL = 17126.0
NAUMANN_C = 2.8575
NAUMANN_D = 0.60225
NAUMANN_T_REF_K = 298.15
KELVIN = 273.15


@njit(cache=True)
def wang_b(c_rate: float) -> float:
    """B of Wang et al.'s Table 3, linear in the C-rate between its points, clamped."""
    n = WANG_C_RATE.shape[0]
    if c_rate <= WANG_C_RATE[0]:
        return WANG_B[0]
    if c_rate >= WANG_C_RATE[n - 1]:
        return WANG_B[n - 1]
    i = 0
    while c_rate > WANG_C_RATE[i + 1]:
        i += 1
    w = (c_rate - WANG_C_RATE[i]) / (WANG_C_RATE[i + 1] - WANG_C_RATE[i])
    return WANG_B[i] + w * (WANG_B[i + 1] - WANG_B[i])


@njit(cache=True)
def cycle_stress(c_rate: float, temp_k: float) -> float:
    """S = B(c) exp(-(31700 - 370.3 c) / (R T)), % per Ah^0.55; c clamped to 0.5-10 C."""
    c = abs(c_rate)
    if c < C_RATE_MIN:
        c = C_RATE_MIN
    elif c > C_RATE_MAX:
        c = C_RATE_MAX
    ea = WANG_EA_J_PER_MOL - WANG_EA_PER_C_RATE * c
    return wang_b(c) * math.exp(-ea / (GAS_CONSTANT_J_PER_MOL_K * temp_k))


@njit(cache=True)
def cycle_fade_after(fade_pct: float, stress: float, d_ah: float) -> float:
    """Cycle fade after ``d_ah`` of throughput at ``stress``, from ``fade_pct`` (equivalent Ah)."""
    if d_ah <= 0.0 or stress <= 0.0:
        return fade_pct
    ah_eq = (fade_pct / stress) ** (1.0 / WANG_Z) if fade_pct > 0.0 else 0.0
    return stress * (ah_eq + d_ah) ** WANG_Z


@njit(cache=True)
def cycle_fade_per_ah(fade_pct: float, stress: float) -> float:
    """Marginal cycle fade dQ/dAh = z S^(1/z) Q^(1 - 1/z), % per Ah (0 for a new cell)."""
    if fade_pct <= 0.0 or stress <= 0.0:
        return 0.0
    return WANG_Z * stress ** (1.0 / WANG_Z) * fade_pct ** (1.0 - 1.0 / WANG_Z)


@njit(cache=True)
def calendar_stress(temp_k: float, soc_frac: float) -> float:
    """k(T, SoC) of Naumann et al. 2018, % per sqrt(s)."""
    k_t = NAUMANN_K_REF_PCT_PER_SQRT_S * math.exp(
        -NAUMANN_EA_J_PER_MOL / GAS_CONSTANT_J_PER_MOL_K * (1.0 / temp_k - 1.0 / NAUMANN_T_REF_K))
    s = soc_frac - 0.5
    return k_t * (NAUMANN_C * s * s * s + NAUMANN_D)


@njit(cache=True)
def calendar_fade_after(fade_pct: float, stress: float, dt_s: float) -> float:
    """Calendar fade after ``dt_s`` at ``stress`` from ``fade_pct`` (virtual time, Naumann)."""
    if dt_s <= 0.0 or stress <= 0.0:
        return fade_pct
    t_virtual = (fade_pct / stress) ** 2 if fade_pct > 0.0 else 0.0
    return stress * math.sqrt(t_virtual + dt_s)
