"""``wpm sim``: the summary, the JSON keys documented in doc/simulator.md, the outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from wheel_power_manager.cli import main

REPO = Path(__file__).resolve().parents[1]
RUN_KEYS = {"driveline", "running_gear_efficiency", "slip_efficiency", "rolling_efficiency",
            "driveline_efficiency", "overall_efficiency", "consumption_per_km",
            "consumption_unit", "source_energy_kj", "circulating_kj", "min_p_mu",
            "energy_residual_rel", "distance_m"}
GAIN_KEYS = {"reference", "running_gear_pct", "slip_efficiency_pct", "overall_pct",
             "consumption_saving_pct"}


def test_sim_json_compares_optimal_and_standard(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "wheel_power_manager.cli", "sim", "paper_fig4", "--duration",
         "3", "--json", "--out", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=300, check=True)
    doc = json.loads(out.stdout)
    assert doc["scenario"] == "paper_fig4"
    assert next(r["driveline"] for r in doc["runs"]) == "optimal"
    assert doc["runs"][1]["driveline"].startswith("standard")
    for r in doc["runs"]:
        assert set(r) >= RUN_KEYS
        assert 0.0 < r["running_gear_efficiency"] <= 1.0
        assert abs(r["energy_residual_rel"]) < 0.005
    assert len(doc["gains"]) == 1 and set(doc["gains"][0]) >= GAIN_KEYS
    assert (tmp_path / "paper_fig4.png").stat().st_size > 10_000
    header = (tmp_path / "paper_fig4_optimal.csv").read_text().splitlines()[0].split(",")
    assert "torque_nm_a1_left" in header and "slip_a4_right" in header
    assert len((tmp_path / "paper_fig4_standard.csv").read_text().splitlines()) == 301


def test_sim_table_one_driveline_and_errors(capsys: object) -> None:
    assert main(["sim", "split_mu", "--driveline", "open", "--duration", "1"]) == 0
    text = capsys.readouterr().out  # type: ignore[attr-defined]
    assert "open" in text and "η_rg" in text
    assert main(["sim", "no_such_scenario"]) == 1
