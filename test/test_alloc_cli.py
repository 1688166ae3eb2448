"""``wpm allocate``: the JSON interface, batches, and errors that name the field."""

from __future__ import annotations

import copy
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from wheel_power_manager.cli import main
from wheel_power_manager.cli.allocate import solve_stream

PROBLEM = {
    "speed_mps": 5.0, "required_force_n": 40000.0, "yaw_moment_nm": 0.0, "strategy": "optimal",
    "wheels": [
        {"name": f"a{1 + i // 2}_{'left' if i % 2 == 0 else 'right'}",
         "normal_load_n": 27800.0 - 2000.0 * (i // 2), "friction": 0.8 if i != 3 else 0.3,
         "tire": {"B": 10.0, "C": 1.9, "E": 0.97}, "rolling_radius_m": 0.6,
         "driveline_efficiency": 0.95, "max_torque_nm": 8000.0,
         "y_m": 1.035 if i % 2 == 0 else -1.035}
        for i in range(8)],
}
RESULT_KEYS = {"status", "wheels", "total_force_n", "yaw_moment_nm", "unallocated_force_n",
               "loss_w", "slip_efficiency", "driveline_efficiency", "solve_time_us",
               "iterations"}


def _run(text: str) -> tuple[list[dict], str, int]:
    out, err = io.StringIO(), io.StringIO()
    errors = solve_stream(text, out, err)
    return [json.loads(line) for line in out.getvalue().splitlines()], err.getvalue(), errors


def test_single_problem_gives_the_documented_result() -> None:
    [res], _, errors = _run(json.dumps(PROBLEM, indent=2))
    assert errors == 0
    assert set(res) == RESULT_KEYS
    assert res["status"] == "optimal"
    assert [w["name"] for w in res["wheels"]] == [w["name"] for w in PROBLEM["wheels"]]
    assert set(res["wheels"][0]) == {"name", "torque_nm", "force_n", "slip"}
    assert res["total_force_n"] == pytest.approx(40000.0, rel=1e-4)
    assert abs(res["yaw_moment_nm"]) < 50.0
    assert res["loss_w"]["total"] == pytest.approx(res["loss_w"]["slip"]
                                                   + res["loss_w"]["driveline"])
    for w in res["wheels"]:
        assert w["torque_nm"] == pytest.approx(w["force_n"] * 0.6)
        assert 0.0 <= w["torque_nm"] <= 8000.0
    assert res["wheels"][3]["force_n"] < res["wheels"][2]["force_n"]  # less grip, less force


def test_batch_goes_on_past_malformed_problems() -> None:
    bad_type = copy.deepcopy(PROBLEM)
    bad_type["wheels"][2]["tire"]["C"] = "soft"
    missing = copy.deepcopy(PROBLEM)
    del missing["wheels"][5]["friction"]
    bad_strategy = dict(PROBLEM, strategy="best")
    no_wheels = dict(PROBLEM, wheels=[])
    unknown = copy.deepcopy(PROBLEM)
    unknown["wheels"][0]["frcition"] = 0.8
    baseline = dict(PROBLEM, strategy="equal_torque")
    yaw_no_y = copy.deepcopy(PROBLEM)
    del yaw_no_y["wheels"][1]["y_m"]
    lines = [json.dumps(p) for p in (PROBLEM, bad_type, missing, bad_strategy)]
    lines += ["{not json", json.dumps(no_wheels), json.dumps(unknown), json.dumps(baseline),
              json.dumps(yaw_no_y), json.dumps(dict(PROBLEM, speed_mps=-1.0))]
    results, _, errors = _run("\n".join(lines) + "\n")
    assert len(results) == len(lines)
    fields = [r["error"]["field"] if "error" in r else None for r in results]
    assert fields == [None, "wheels[2].tire.C", "wheels[5].friction", "strategy", "",
                      "wheels", "wheels[0].frcition", None, "wheels[1].y_m", "speed_mps"]
    assert results[0]["status"] == "optimal"
    assert results[7]["status"] in ("baseline", "saturated")
    assert results[4]["error"]["line"] == 5
    assert errors == 8


def test_without_optional_fields() -> None:
    p = copy.deepcopy(PROBLEM)
    for key in ("yaw_moment_nm", "strategy"):
        del p[key]
    for w in p["wheels"]:
        del w["max_torque_nm"], w["y_m"]
    [res], _, errors = _run(json.dumps(p))
    assert errors == 0 and res["status"] == "optimal"


def test_cli_reads_a_file_and_stdin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "p.json"
    f.write_text(json.dumps(PROBLEM))
    assert main(["allocate", "--problem", str(f)]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "optimal"
    proc = subprocess.run([sys.executable, "-m", "wheel_power_manager.cli", "allocate",
                           "--problem", "-"], input=json.dumps(PROBLEM) + "\n{}\n",
                          capture_output=True, text=True, timeout=120, check=False)
    out = [json.loads(line) for line in proc.stdout.splitlines()]
    assert proc.returncode == 1
    assert out[0]["status"] == "optimal" and out[1]["error"]["field"] == "speed_mps"
    assert main(["allocate", "--problem", str(tmp_path / "missing.json")]) == 2
