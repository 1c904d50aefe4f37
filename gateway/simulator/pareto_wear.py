"""Section 6 Pareto fronts from a ``pareto_wear`` study: table (Markdown) and plot (PNG).

Reads the Parquet file ``hil sweep pareto_wear`` writes (studies/pareto_wear.toml): one
full-tank charge-sustaining run per cycle x strategy x wear weight. For each cycle and
strategy the rows, ordered by weight, trace fuel (CO2 g/km, SoC-corrected) against capacity
fade (% per 1000 km, cycle + calendar: docs/PLANT.md); the table lists every row with its
change against the same strategy's weight-0 run, and the plot draws one panel per cycle.

Run: ``python -m gateway.simulator.pareto_wear RESULTS.parquet [--plot DIR]`` (prints the
table; ``--plot`` writes DIR/pareto_wear.png). Units: g/km, %/1000 km, Ah/100 km, kg/%.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

WEIGHT = "set.ems.wear_weight_kg_per_pct"
FUEL = "co2_soc_corrected_g_per_km"
FADE = "capacity_fade_pct_per_1000_km"
STRATEGIES = {"adaptive": "adaptive EMS (paper)", "ecms": "ECMS (SoC feedback)", "dp": "DP optimum",
              "stop-start": "stop-start"}
CYCLE_ORDER = ("nedc", "artemis", "wltc")

Row = dict[str, Any]


def load_rows(path: Path) -> list[Row]:
    import pyarrow.parquet as pq

    rows = [r for r in pq.read_table(path).to_pylist() if r.get("status") == "ok"]
    for r in rows:
        r["weight"] = float(r.get(WEIGHT) or 0.0)
    return rows


def grouped(rows: Sequence[Row]) -> dict[tuple[str, str], list[Row]]:
    """(cycle, strategy) -> its rows by rising weight."""
    out: dict[tuple[str, str], list[Row]] = {}
    for r in rows:
        out.setdefault((r["case.cycle"], r["case.strategy"]), []).append(r)
    for v in out.values():
        v.sort(key=lambda r: r["weight"])
    return out


def _cycles(groups: dict[tuple[str, str], list[Row]]) -> list[str]:
    found = {c for c, _ in groups}
    return [c for c in CYCLE_ORDER if c in found] + sorted(found - set(CYCLE_ORDER))


def table_markdown(rows: Sequence[Row]) -> str:
    groups = grouped(rows)
    lines = ["| cycle | strategy | wear weight kg/% | CO2 g/km SoC-corr. | Δ fuel | fade %/1000 km | Δ fade "
             "| cell Ah/100 km | mean charge C-rate | APU starts | end SoC |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for cycle in _cycles(groups):
        for strategy in STRATEGIES:
            mine = groups.get((cycle, strategy), [])
            if not mine:
                continue
            base = mine[0]
            for r in mine:
                d_fuel = r[FUEL] / base[FUEL] - 1.0
                d_fade = r[FADE] / base[FADE] - 1.0
                weight = "—" if strategy == "stop-start" else f"{r['weight']:g}"
                lines.append(
                    f"| {cycle} | {STRATEGIES[strategy]} | {weight} | {r[FUEL]:.1f} | {100 * d_fuel:+.1f} % "
                    f"| {r[FADE]:.4f} | {100 * d_fade:+.0f} % | {r['cell_ah_per_100_km']:.2f} "
                    f"| {r['mean_charge_c_rate']:.2f} | {r['apu_starts']} | {100 * r['soc_end']:.1f} % |")
    return "\n".join(lines)


def plot(rows: Sequence[Row], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = grouped(rows)
    cycles = _cycles(groups)
    fig, axes = plt.subplots(1, len(cycles), figsize=(5.2 * len(cycles), 4.6), squeeze=False)
    style = {"adaptive": ("tab:blue", "o"), "ecms": ("tab:orange", "s"), "dp": ("tab:green", "^"),
             "stop-start": ("tab:red", "*")}
    for ax, cycle in zip(axes[0], cycles, strict=True):
        for strategy, label in STRATEGIES.items():
            mine = groups.get((cycle, strategy), [])
            if not mine:
                continue
            color, marker = style[strategy]
            xs = [r[FADE] for r in mine]
            ys = [r[FUEL] for r in mine]
            ax.plot(xs, ys, marker=marker, color=color, label=label, ms=9 if strategy == "stop-start" else 5)
            if strategy != "stop-start":
                for r in mine:
                    ax.annotate(f"{r['weight']:g}", (r[FADE], r[FUEL]), textcoords="offset points",
                                xytext=(4, 3), fontsize=7, color=color)
        ax.set_title(f"{cycle}: full tank, charge sustaining")
        ax.set_xlabel("capacity fade, % per 1000 km")
        ax.set_ylabel("CO2 g/km, SoC-corrected")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Section 6: fuel against battery wear over the wear weight (labels: kg of fuel per % of fade)",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gateway.simulator.pareto_wear", description=__doc__.split("\n")[0])
    ap.add_argument("results", type=Path, help="Parquet file of hil sweep pareto_wear")
    ap.add_argument("--plot", type=Path, metavar="DIR", help="write DIR/pareto_wear.png")
    args = ap.parse_args(argv)
    try:
        rows = load_rows(args.results)
    except OSError as exc:
        print(f"error: {args.results}: {exc}", file=sys.stderr)
        return 2
    if not rows:
        print(f"error: {args.results}: no successful rows", file=sys.stderr)
        return 1
    print(table_markdown(rows))
    if args.plot is not None:
        print(f"wrote {plot(rows, args.plot / 'pareto_wear.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
