"""The strategy table: every energy-management strategy, named once.

A strategy is one :class:`StrategySpec` here (name, kernel branch, the settings it reads,
one line of help) plus its branch in ``gateway/ems/step.py`` and its tests. The CLI
choices, the config validation and ``--help`` all read this table; nothing else lists
strategy names. Light on purpose (no numpy, no numba): the CLI parser imports it.
"""

from __future__ import annotations

from dataclasses import dataclass

# Kernel branch ids (``EmsConfig`` -> ``EMS_PARAMS_DTYPE.strategy``); ems_step dispatches on them.
STRATEGY_ADAPTIVE, STRATEGY_LOAD_FOLLOWING, STRATEGY_STOP_START, STRATEGY_ECMS = 0, 1, 2, 3
STRATEGY_ONLINE = 4


@dataclass(frozen=True)
class StrategySpec:
    name: str
    summary: str
    kernel_id: int | None  # None: offline only, not a branch of the online kernel
    settings: tuple[str, ...] = ()  # the ``ems.*`` settings the strategy reads beyond the common ones

    @property
    def online(self) -> bool:
        """Causal: runs in the gateway on measured signals alone."""
        return self.kernel_id is not None


STRATEGY_TABLE: tuple[StrategySpec, ...] = (
    StrategySpec("adaptive", "the paper's adaptive semi-global EMS: 0-20 s trial windows, eqs. (1)-(12), "
                 "3 s filter, section 3.5 protections", STRATEGY_ADAPTIVE,
                 ("inverter_efficiency", "fuel_lhv_j_per_kg", "transient_k_per_w_per_s", "filter_s",
                  "socl_frac", "socl_gain_per_frac", "cell_voltage_limit_v", "kinetic_recovery_frac",
                  "wear_weight_kg_per_pct", "zone_weight")),
    StrategySpec("load-following", "the paper's baseline: APU follows P_dem within 3-35 kW; 35 kW "
                 "below 35 % SoC until 40 %", STRATEGY_LOAD_FOLLOWING,
                 ("load_following_min_w", "latch_on_soc_frac", "latch_off_soc_frac")),
    StrategySpec("stop-start", "the paper's thermostat baseline: 35 kW below 35 % SoC, off at 40 %",
                 STRATEGY_STOP_START, ("stop_start_power_w", "latch_on_soc_frac", "latch_off_soc_frac")),
    StrategySpec("ecms", "equivalent-consumption minimisation with SoC feedback (not in the paper)",
                 STRATEGY_ECMS, ("ecms_equivalence", "ecms_soc_target_frac", "ecms_soc_gain")),
    StrategySpec("online", "ours, causal: APU at its 35 kW best point, started early while the "
                 "trailing demand is high, kept on while it stays high, 35-40 % SoC band as fallback",
                 STRATEGY_ONLINE,
                 ("online_power_w", "online_mean_tau_s", "online_start_w", "online_stop_w",
                  "online_soc_low_frac", "online_soc_start_frac", "online_soc_stop_frac",
                  "online_soc_max_frac", "online_min_on_s", "online_start_slope",
                  "cell_voltage_limit_v")),
    StrategySpec("dp", "global optimum by dynamic programming: knows the whole cycle, so offline only "
                 "(hil simulate, hil table1)", None),
)

STRATEGY_NAMES: tuple[str, ...] = tuple(s.name for s in STRATEGY_TABLE)
ONLINE_STRATEGY_NAMES: tuple[str, ...] = tuple(s.name for s in STRATEGY_TABLE if s.online)
DEFAULT_STRATEGY = "adaptive"


def strategy_spec(name: str) -> StrategySpec:
    for spec in STRATEGY_TABLE:
        if spec.name == name:
            return spec
    raise KeyError(name)


def strategy_help(online_only: bool) -> str:
    """``--help`` text for ``--strategy``: every choice with its one line (argparse-escaped)."""
    specs = [s for s in STRATEGY_TABLE if s.online or not online_only]
    text = "; ".join(f"{s.name}: {s.summary}" for s in specs) + f" (default: {DEFAULT_STRATEGY})"
    return text.replace("%", "%%")
