"""The "online" strategy: a demand-aware thermostat at the APU's best operating point (ours).

Not in the paper (issue 15, item 5). Causal: each tick it reads what every EMS branch reads
(P_dem of Fig. 6, the SoC, the pack's OCV and resistance at that SoC) and keeps a mean
demand and an on/off latch of its own; it knows nothing of the cycle ahead. What it does and
why it works, with the measurements, is in docs/EMS.md ("The online strategy"):

- when the APU runs, it runs at its best point (35 kW, the top of the Fig. 4 locus, 31.2 %):
  part load burns more fuel per joule than the battery round trip it would save;
- what is left to choose is WHEN it runs. A joule the APU makes while the vehicle draws it
  goes straight to traction; one made at idle goes through the pack's charge and discharge
  losses. So while the 20 s mean demand is high the APU starts early (below 40 % SoC, at a
  threshold falling to 0 at the 33 % floor) and stays on past 40 % (up to 45 %); on light
  driving the 33-40 % band alone holds charge, as stop-start's band does;
- a start costs fuel and cranking energy, so it stops only once the mean demand has fallen
  (and not before a minimum on time).

Time passes by ``dt_s`` per call (ticks), never a clock. Units: W, s, SoC as a fraction.
"""

from __future__ import annotations

from numba import njit

from gateway.ems.equations import predicted_cell_voltage

# A finite but absurd P_dem (a corrupt frame the gateway's range check missed) must not
# overflow the mean into inf/NaN for good: the 414E's pack gives at most 300 kW.
MEAN_INPUT_LIMIT_W = 1.0e6


@njit(cache=True)
def online_step(st, pr, voc: float, r_dis: float, p_dem: float, soc: float):
    """One charge-sustaining tick; returns (APU demand in W, voltage protection acted)."""
    # The minute-scale mean demand: a first-order filter of P_dem (time constant
    # online_mean_tau_s). Sustained demand, not an acceleration, is what the APU can meet
    # directly once it has cranked and ramped.
    x = p_dem if p_dem < MEAN_INPUT_LIMIT_W else MEAN_INPUT_LIMIT_W
    if x < -MEAN_INPUT_LIMIT_W:
        x = -MEAN_INPUT_LIMIT_W
    st.online_mean_w += (x - st.online_mean_w) * pr.online_mean_gain
    mean_w = st.online_mean_w
    on = st.online_on == 1
    vprot = False
    # 3.5.2: with the APU off, would the battery alone pull a cell below the limit?
    if p_dem > 0.0 and predicted_cell_voltage(voc, r_dis, pr.n_series, p_dem) < pr.cell_v_limit:
        vprot = True
    if on:
        st.online_on_ticks += 1
        may_stop = st.online_on_ticks >= pr.online_min_on_ticks
        if soc >= pr.online_soc_max:
            on = False  # the band's hard top: no charge above it, whatever the demand or time
        elif soc >= pr.online_soc_stop and mean_w < pr.online_stop_w and may_stop:
            on = False  # full enough and the vehicle no longer takes the power directly
    else:
        start = soc < pr.online_soc_low  # the thermostat floor: charge must be held
        if soc < pr.online_soc_start and mean_w >= start_threshold_w(pr, soc):
            start = True  # demand high: most of the APU's output goes straight to traction
        # No section 3.5.1 rule 1 start: a demand above the APU maximum lasts seconds (an
        # acceleration), shorter than crank + ramp (about 3 s); starting for it cost a start
        # per acceleration (Artemis: 299 starts against stop-start's 49) and filled the pack.
        if start:
            on = True
            st.online_on_ticks = 0
    if vprot and not on:
        # section 3.5.2 before any band or time: the battery alone must not carry this demand
        on = True
        st.online_on_ticks = 0
    st.online_on = 1 if on else 0
    if not on:
        return 0.0, vprot
    return pr.online_power_w, vprot


@njit(cache=True)
def start_threshold_w(pr, soc: float) -> float:
    """Mean demand that starts the APU early: ``online_start_w`` at ``online_soc_start``,
    falling linearly to 0 W at the floor ``online_soc_low`` when ``online_start_slope`` is
    1 (the emptier the pack, the less the rule waits for a good moment); flat when 0."""
    span = pr.online_soc_start - pr.online_soc_low
    if span <= 0.0 or pr.online_start_slope == 0:
        return pr.online_start_w
    frac = (soc - pr.online_soc_low) / span
    if frac < 0.0:
        frac = 0.0
    return pr.online_start_w * frac
