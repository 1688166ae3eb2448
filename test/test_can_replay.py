"""``wpm replay-can`` on the real RAV4 log and on a recorded driveline log with faults."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import SHARED_DATA

from msg_adapters.can_codec import DrivelineCodec, default_map_path
from wheel_power_manager.cli import main

RAV4_LOG = SHARED_DATA / "comma2k19_rav4" / "rav4_bus0.candump.log"
RAV4_DBC = SHARED_DATA / "comma2k19_rav4" / "toyota_new_mc_pt_generated.dbc"


def test_replay_rav4_log_summary_and_csv(shared_data: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out_csv = tmp_path / "rav4.csv"
    rc = main(["replay-can", str(RAV4_LOG), "--dbc", str(RAV4_DBC),
               "--map", "rav4_wheel_speeds_map", "--csv", str(out_csv), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 53_680 and s["rejected"] == 0
    assert s["decoded"] + s["ignored"] == s["frames"]
    assert 59.0 < s["duration_s"] < 61.0
    fl = s["channels"]["speed_a1_left_radps"]
    assert 80.0 < fl["rate_hz"] < 86.0  # WHEEL_SPEEDS at 83 Hz
    v = s["channels"]["vehicle_speed_mps"]
    assert 7.5 < v["min"] < 9.0 and 19.0 < v["max"] < 21.0  # the 8 → 20 m/s profile
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == s["decoded"]
    wheel_rows = [r for r in rows if r["message"] == "WHEEL_SPEEDS"]
    assert len(wheel_rows) == fl["samples"]
    mean_speed = np.mean([float(r["speed_a2_right_radps"]) for r in wheel_rows])
    assert mean_speed == pytest.approx(s["channels"]["speed_a2_right_radps"]["mean"], rel=1e-5)


def _driveline_log(path: Path) -> int:
    """A recorded driveline bus: 50 cycles of commands + statuses, with injected faults.
    Returns the number of frames that must fail the E2E check."""
    suite = DrivelineCodec.from_yaml(default_map_path())
    drives = DrivelineCodec.from_yaml(default_map_path())
    bad = 0
    with can.Logger(str(path)) as log:
        for k in range(50):
            t = 100.0 + 0.01 * k
            frames = [*suite.encode_command(np.full(8, float(k))),
                      *(drives.encode_status(i, speed_radps=10.0 + i, torque_nm=float(k))
                        for i in range(8))]
            if k == 10:  # a bit flip in a status frame
                d = bytearray(frames[4].data)
                d[4] ^= 0x08
                frames[4] = can.Message(arbitration_id=frames[4].arbitration_id, data=d,
                                        is_extended_id=False)
                bad += 1
            if k == 20:  # a repeated command frame
                frames.append(frames[0])
                bad += 1
            for f in frames:
                f.timestamp = t
                log.on_message_received(f)
    return bad


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_replay_driveline_log_with_e2e(tmp_path: Path, suffix: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / f"driveline{suffix}"
    n_bad = _driveline_log(log)
    assert main(["replay-can", str(log), "--map", str(default_map_path()), "--e2e",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 50 * 11 + 1
    assert s["rejected"] == n_bad == 2
    assert s["e2e_rejected"] == {"bad_crc": 1, "repeated": 1}
    assert s["channels"]["speed_a3_left_radps"]["samples"] == 50
    assert s["channels"]["speed_a1_left_radps"]["min"] == pytest.approx(10.0)
    # the status frame with the bit flip did not contribute
    assert s["channels"]["torque_a1_right_nm"]["samples"] == 49
    # without --e2e the flipped frame decodes (to a wrong value): that is why --e2e exists
    assert main(["replay-can", str(log), "--map", str(default_map_path()), "--json"]) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["rejected"] == 0 and s2["channels"]["torque_a1_right_nm"]["samples"] == 50


def test_replay_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay-can", str(tmp_path / "none.log"), "--map", "no_such_map"]) == 1
    assert "no such file or shipped CAN map" in capsys.readouterr().err
    empty = tmp_path / "empty.log"
    empty.write_text("(1.0) can0 7FF#00\n")
    assert main(["replay-can", str(empty), "--map", str(default_map_path())]) == 1
    assert "no frame of the log matched" in capsys.readouterr().out
