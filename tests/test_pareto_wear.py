"""The section 6 Pareto study (issue 15 item 4): its file, and the table and plot made from it."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from gateway.simulator.pareto_wear import grouped, main, table_markdown
from gateway.simulator.study import find_study, load_study


def test_study_sweeps_the_wear_weight_for_three_strategies_on_three_cycles():
    study = load_study(find_study("pareto_wear"))
    assert tuple(study.objectives[:2]) == ("co2_soc_corrected_g_per_km", "capacity_fade_pct_per_1000_km")
    by = {}
    for c in study.cases:
        by.setdefault(c.strategy, set()).add((c.cycle, c.sets))
    assert {c.cycle for c in study.cases} == {"nedc", "artemis", "wltc"}
    assert len(by["adaptive"]) == 3 * 7 and len(by["ecms"]) == 3 * 5 and len(by["dp"]) == 3 * 4
    assert all(c.mode == "cs" for c in study.cases)
    assert ("nedc", ("ems.wear_weight_kg_per_pct=0.0",)) in by["dp"]


def _row(cycle, strategy, weight, co2, fade):
    return {"status": "ok", "case.cycle": cycle, "case.strategy": strategy,
            "set.ems.wear_weight_kg_per_pct": None if weight is None else str(weight),
            "co2_soc_corrected_g_per_km": co2, "capacity_fade_pct_per_1000_km": fade,
            "cell_ah_per_100_km": 10 * fade, "mean_charge_c_rate": 1.0, "apu_starts": 10, "soc_end": 0.4}


def test_table_and_plot_from_results(tmp_path: Path, capsys):
    rows = [_row("nedc", "adaptive", 300.0, 151.5, 0.030), _row("nedc", "adaptive", 0.0, 150.0, 0.040),
            _row("nedc", "stop-start", None, 138.9, 0.070), _row("wltc", "dp", 0.0, 147.8, 0.05)]
    path = tmp_path / "r.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path)
    assert main([str(path), "--plot", str(tmp_path / "img")]) == 0
    out = capsys.readouterr().out
    assert "| nedc | adaptive EMS (paper) | 300 | 151.5 | +1.0 % | 0.0300 | -25 % |" in out
    assert "| nedc | stop-start | — | 138.9 |" in out
    assert (tmp_path / "img" / "pareto_wear.png").stat().st_size > 10_000
    for r in rows:
        r["weight"] = float(r["set.ems.wear_weight_kg_per_pct"] or 0.0)
    assert [r["weight"] for r in grouped(rows)[("nedc", "adaptive")]] == [0.0, 300.0]
    assert table_markdown(rows).count("\n") == 1 + len(rows)


def test_missing_results_file_is_one_error_line(tmp_path: Path, capsys):
    assert main([str(tmp_path / "none.parquet")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "none.parquet" in err and err.count("\n") == 1
