"""Names the code uses from the DBC, each spelled once (both cores, replay and tests import them).

The DBC spells them; ``dbc/busmap.py`` maps their signals to fields. Units per ``dbc/README.md``.
With a bus map (a rig's own DBC), the inbound and outbound names below name the *groups* of
fields of our own DBC (freshness and fault bits are per group); the rig's messages that
carry them are the map's.
"""

from __future__ import annotations

# inbound to the gateway: essential (control stops without them) and auxiliary
PACK_STATUS, CELL_STATUS, APU_STATUS, VEHICLE = "BMS_PackStatus", "BMS_CellStatus", "APU_Status", "VCU_Vehicle"
ESSENTIAL = (PACK_STATUS, APU_STATUS)
AUXILIARY = (CELL_STATUS, VEHICLE)
INBOUND = ESSENTIAL + AUXILIARY
# the emulator's clock frame: lock-step trigger, or the real-time run's time reference
STEP_MESSAGE = "SIM_Step"
STEP_MODE_LOCKSTEP, STEP_MODE_REALTIME = 0, 1  # value table of SIM_StepMode
# the section 6 weight command to the gateway (ours, like SIM_Step: not part of a bus map)
WEIGHT_MESSAGE = "EMS_WeightCmd"
# outbound from the gateway
DEMAND_MESSAGE, STATUS_MESSAGE = "EMS_ApuDemand", "EMS_Status"

APU_STATE_FAULT = 4  # value table of APU_State
WINDOW_NONE = 31  # value table of EMS_ChosenWindow: no window chosen
# The 414E range extender's maximum electrical power (NOTES.md section 8: 35 kW APU): the
# demand signal of any bus map must hold 0..this (the gateway re-checks its vehicle's value).
APU_MAX_POWER_W = 35_000.0
# [paper] 3.1/3.4: trailing moving-average windows 0..20 s in 1 s steps, one trial APU power
# each. EMS_ChosenWindow carries one of them; telemetry carries all of their trials.
TRIAL_WINDOWS_S: tuple[int, ...] = tuple(range(21))
