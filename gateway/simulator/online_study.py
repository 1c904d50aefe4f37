"""The online strategy against the DP optimum, stop-start and the adaptive EMS (issue 15, item 5).

Full-tank charge-sustaining runs (40 % SoC until the 30 L tank is empty, as ``hil simulate
--mode cs``) of each strategy on the paper's cycles, the demanding cycles and two generated
trips the calibration was not chosen on; the figure compared is the SoC-corrected g CO2/km
(start cost included: the plant charges every start). Prints the table of docs/RESULTS.md:

    python -m gateway.simulator.online_study [--cycles nedc,artemis] [--json]

Units: g CO2/km, SoC in %, gaps in % of the DP figure.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Any

from gateway.ems.config import make_ems_config
from gateway.simulator.dp_model import make_dp_config
from gateway.simulator.dp_run import run_dp_simulation
from gateway.simulator.simulate import run_simulation
from gateway.simulator.trips import TripShape, synthetic_trip
from plant_emulator.cycles import DEMANDING_CYCLES, PAPER_CYCLES, DriveCycle, load_cycle
from vehicle.params import PlantParams, load_plant_params

STRATEGIES = ("dp", "stop-start", "adaptive", "online")
# Trips the calibration never saw (docs/EMS.md): seeded, so the table reproduces exactly.
HELD_OUT_TRIPS: dict[str, tuple[float, TripShape, int]] = {
    "trip-mixed-50km": (50.0, TripShape(), 1),
    "trip-fast-80km": (80.0, TripShape(cruise_kmh=(60.0, 140.0), cruise_s=(60.0, 600.0),
                                        stop_s=(5.0, 60.0), accel_mps2=1.5, decel_mps2=1.5), 2),
}
STUDY_CYCLES: tuple[str, ...] = PAPER_CYCLES + DEMANDING_CYCLES + tuple(HELD_OUT_TRIPS)


@dataclass(frozen=True)
class Row:
    cycle: str
    summaries: dict[str, dict[str, Any]]

    def co2(self, strategy: str) -> float:
        return float(self.summaries[strategy]["co2_soc_corrected_g_per_km"])

    def gap_pct(self, strategy: str) -> float:
        """SoC-corrected CO2 above the DP's, in % of the DP's."""
        return 100.0 * (self.co2(strategy) / self.co2("dp") - 1.0)


def study_cycle(name: str) -> DriveCycle:
    if name in HELD_OUT_TRIPS:
        km, shape, seed = HELD_OUT_TRIPS[name]
        return synthetic_trip(name, km, shape, seed)
    return load_cycle(name)


def run_row(name: str, plant: PlantParams, strategies: tuple[str, ...] = STRATEGIES) -> Row:
    cycle = study_cycle(name)
    out: dict[str, dict[str, Any]] = {}
    for strategy in strategies:
        if strategy == "dp":
            res = run_dp_simulation(cycle, plant, "cs", make_ems_config(), make_dp_config())
        else:
            res = run_simulation(cycle, plant, make_ems_config(strategy=strategy), "cs")
        out[strategy] = res.summary
    return Row(name, out)


def markdown(rows: list[Row]) -> str:
    head = ("| cycle | DP g/km | online g/km | online − DP | stop-start − DP | adaptive − DP "
            "| online SoC min | online starts | stop-start starts | unmet kWh |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        on = r.summaries["online"]
        lines.append(
            f"| {r.cycle} | {r.co2('dp'):.2f} | {r.co2('online'):.2f} | {r.gap_pct('online'):+.2f} % "
            f"| {r.gap_pct('stop-start'):+.2f} % | {r.gap_pct('adaptive'):+.2f} % "
            f"| {100.0 * on['soc_min']:.1f} % | {on['apu_starts']} | {r.summaries['stop-start']['apu_starts']} "
            f"| {on['unmet_traction_kwh']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gateway.simulator.online_study", description=__doc__)
    ap.add_argument("--cycles", default=",".join(STUDY_CYCLES), help="comma-separated cycle names")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    plant = load_plant_params()
    rows = [run_row(name.strip(), plant) for name in args.cycles.split(",") if name.strip()]
    if args.json:
        print(json.dumps({r.cycle: {s: {"co2_soc_corrected_g_per_km": r.co2(s), "gap_pct": r.gap_pct(s),
                                        "soc_min": r.summaries[s]["soc_min"],
                                        "apu_starts": r.summaries[s]["apu_starts"]}
                                    for s in r.summaries} for r in rows}, indent=1))
    else:
        print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
