"""The YAML DBC map: real RAV4 log, the Rivian per-axle DBC, corrupted frames and logs."""

from __future__ import annotations

import math
from itertools import islice
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from conftest import SHARED_DATA

from msg_adapters.can_map import (
    can_map_from_dict,
    iter_decoded_log,
    iter_log_messages,
    load_can_map,
    load_dbc,
)
from wheel_power_manager.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
RAV4_LOG = SHARED_DATA / "comma2k19_rav4" / "rav4_bus0.candump.log"
RAV4_DBC = SHARED_DATA / "comma2k19_rav4" / "toyota_new_mc_pt_generated.dbc"
RIVIAN_DBC = SHARED_DATA / "dbc" / "rivian_primary_actuator.dbc"
RAV4_MAP = ROOT / "config" / "can" / "rav4_wheel_speeds_map.yaml"
RIVIAN_MAP = ROOT / "config" / "can" / "rivian_axle_torque_map.yaml"


@pytest.fixture(autouse=True)
def _needs_data(shared_data: Path) -> None:
    """Fails (not skips) with a clear message when the reference data is missing."""


def _rav4_map_dict() -> dict[str, object]:
    raw = yaml.safe_load(RAV4_MAP.read_text())
    raw["dbc"] = str(RAV4_DBC)
    return raw  # type: ignore[no-any-return]


def test_rav4_real_log_decodes_consistently() -> None:
    m = load_can_map(RAV4_MAP, dbc_override=RAV4_DBC)
    assert m.wheel_names == ("a1_left", "a1_right", "a2_left", "a2_right")
    out = list(iter_decoded_log(RAV4_LOG, m))
    st = m.stats
    assert st.frames == 53_680
    assert st.rejected == 0 and st.malformed_lines == 0
    assert st.decoded == len(out) and st.decoded + st.ignored == st.frames
    wheel = [d for d in out if d.message_name == "WHEEL_SPEEDS"]
    # 83 Hz over 60 s
    assert 4_800 < len(wheel) < 5_200
    ws = np.array([d.wheel_speed_radps for d in wheel])
    assert np.all(np.isfinite(ws))
    # 8 → 20 m/s profile with r = 0.35 m: 23 .. 57 rad/s
    assert 20.0 < ws.min() < 26.0 and 54.0 < ws.max() < 60.0
    # the car's own speed signal agrees with the mean wheel speed × nominal radius
    speed = np.array([(d.t_s, d.vehicle_speed_mps) for d in out if d.vehicle_speed_mps])
    t_w = np.array([d.t_s for d in wheel])
    v_from_wheels = np.interp(speed[:, 0], t_w, ws.mean(axis=1) * 0.35)
    rel = np.abs(v_from_wheels - speed[:, 1]) / speed[:, 1]
    assert np.median(rel) < 0.03
    # accelerating in the first seconds: REP-103 accel_x > 0 there (the map flips Toyota's sign)
    ax = [d.accel_x_mps2 for d in out if d.accel_x_mps2 is not None and d.t_s < 46_412.0]
    assert np.mean(ax) > 0.3
    # frames carry only their own channels
    assert all(np.all(np.isnan(d.wheel_speed_radps)) for d in out if d.message_name == "SPEED")


def test_fault_bit_and_range_invalidate_one_wheel() -> None:
    m = can_map_from_dict(_rav4_map_dict())
    wm = m.db.get_message_by_name("WHEEL_SPEEDS")
    vals: dict[str, float] = {s.name: 0 for s in wm.signals}
    vals.update(WHEEL_SPEED_FL=36.0, WHEEL_SPEED_FR=36.0, WHEEL_SPEED_RL=36.0,
                WHEEL_SPEED_RR=36.0, WHEEL_SPEED_FR_FAULT=1)
    d = m.decode(can.Message(arbitration_id=wm.frame_id, data=wm.encode(vals),
                             is_extended_id=False, timestamp=2.5))
    assert d is not None and d.t_s == 2.5
    assert math.isnan(d.wheel_speed_radps[1])
    np.testing.assert_allclose(d.wheel_speed_radps[[0, 2, 3]], 10.0 / 0.35, rtol=1e-3)
    assert m.stats.invalid_values == 1
    vals.update(WHEEL_SPEED_FR_FAULT=0, WHEEL_SPEED_RL=-60.0)  # below the map's min
    d = m.decode(can.Message(arbitration_id=wm.frame_id, data=wm.encode(vals),
                             is_extended_id=False))
    assert d is not None and math.isnan(d.wheel_speed_radps[2])
    assert np.isfinite(d.wheel_speed_radps[[0, 1, 3]]).all()
    with pytest.raises(ValueError):
        d.wheel_speed_radps[0] = 1.0  # frozen record, frozen arrays


def test_corrupted_frames_counted_never_raised() -> None:
    m = can_map_from_dict(_rav4_map_dict())
    wid = m.db.get_message_by_name("WHEEL_SPEEDS").frame_id
    bad = [
        can.Message(arbitration_id=wid, data=b"\x01\x02\x03", is_extended_id=False),
        can.Message(arbitration_id=wid, data=bytes(8), is_extended_id=True),  # other ID space
        can.Message(arbitration_id=wid, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(is_error_frame=True),
        can.Message(arbitration_id=wid, data=bytes(12), is_fd=True, is_extended_id=False),
    ]
    assert [m.decode(b) for b in bad] == [None] * 5
    assert m.stats.rejected == 2 and m.stats.ignored == 3
    assert m.stats.reject_reasons == {"WHEEL_SPEEDS: wrong length 3": 1,
                                      "WHEEL_SPEEDS: wrong length 12": 1}


def test_malformed_candump_lines_skipped(tmp_path: Path) -> None:
    lines = list(islice(RAV4_LOG.open(), 400))
    garbage = ["(12.5) can0 ZZZ#0011\n", "this is not candump\n", "(1.0) can0 0AA#00112\n"]
    mixed = lines[:100] + garbage[:2] + lines[100:300] + garbage[2:] + lines[300:]
    (tmp_path / "bad.log").write_text("".join(mixed))
    m = can_map_from_dict(_rav4_map_dict())
    out = list(iter_decoded_log(tmp_path / "bad.log", m))
    m2 = can_map_from_dict(_rav4_map_dict())
    ref = list(iter_decoded_log(_write(tmp_path / "good.log", lines), m2))
    # the odd-length hex line parses as a 3-byte 0x0AA frame: rejected by length
    assert m.stats.malformed_lines == 2
    assert m.stats.rejected == 1
    assert len(out) == len(ref) > 50


def _write(p: Path, lines: list[str]) -> Path:
    p.write_text("".join(lines))
    return p


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_asc_and_blf_logs_decode_like_candump(tmp_path: Path, suffix: str) -> None:
    msgs = list(islice(iter_log_messages(RAV4_LOG), 2_000))
    out_path = tmp_path / f"rav4{suffix}"
    with can.Logger(str(out_path)) as logger:
        for msg in msgs:
            logger.on_message_received(msg)
    m_ref = can_map_from_dict(_rav4_map_dict())
    ref = [m_ref.decode(msg) for msg in msgs]
    ref_speeds = np.array([d.wheel_speed_radps for d in ref
                           if d is not None and d.message_name == "WHEEL_SPEEDS"])
    m = can_map_from_dict(_rav4_map_dict())
    got = [d for d in iter_decoded_log(out_path, m) if d.message_name == "WHEEL_SPEEDS"]
    assert len(got) == len(ref_speeds) > 100
    np.testing.assert_allclose(np.array([d.wheel_speed_radps for d in got]), ref_speeds)


def test_rivian_per_axle_torque_is_configuration() -> None:
    # the DBC needs its stray VAL_ line dropped
    m = load_can_map(RIVIAN_MAP, dbc_override=RIVIAN_DBC)
    tm = m.db.get_message_by_name("VDM_Torque_Rear")
    vals: dict[str, float] = {s.name: 0 for s in tm.signals}
    vals.update(VDM_OutputTorqueRear=-400, VDM_OutputTorqueRearQ=1, VDM_Torque_Rear_Max=0,
                VDM_Torque_Rear_Min=0, VDM_DriverIntendedTorque_Rear=0)
    d = m.decode(can.Message(arbitration_id=tm.frame_id, data=tm.encode(vals),
                             is_extended_id=False))
    assert d is not None
    np.testing.assert_allclose(d.wheel_torque_nm, [np.nan, np.nan, -200.0, -200.0])
    vals["VDM_OutputTorqueRearQ"] = 0  # quality flag says invalid
    d = m.decode(can.Message(arbitration_id=tm.frame_id, data=tm.encode(vals),
                             is_extended_id=False))
    assert d is not None and np.all(np.isnan(d.wheel_torque_nm))
    sm = m.db.get_message_by_name("ESP_WSpeed_Front")
    vals = {s.name: 0 for s in sm.signals}
    vals.update(ESP_Wheel_Speed_Left_Front=72.0, ESP_Wheel_Speed_Left_Front_Q=1,
                ESP_Wheel_Speed_Right_Front=36.0, ESP_Wheel_Speed_Right_Front_Q=2)
    d = m.decode(can.Message(arbitration_id=sm.frame_id, data=sm.encode(vals),
                             is_extended_id=False))
    assert d is not None
    assert d.wheel_speed_radps[0] == pytest.approx(20.0 / 0.42, rel=1e-3)
    assert math.isnan(d.wheel_speed_radps[1])


def test_dbc_quirks_handled_and_reported() -> None:
    assert len(load_dbc(RAV4_DBC).messages) > 50  # needs strict=False (overlapping signals)
    assert load_dbc(RIVIAN_DBC).get_message_by_name("VDM_Torque_Front").frame_id == 529
    with pytest.raises(ConfigError):
        load_dbc(ROOT / "no_such.dbc")


@pytest.mark.parametrize(
    ("patch", "key"),
    [
        ({"bogus": 1}, "bogus"),
        ({"wheel_names": ["a", "a"]}, "wheel_names"),
        ({"nominal_radius_m": None}, "wheel_speeds[0].unit"),
        ({"vehicle_speed": {"message": "SPEED", "signal": "NOPE", "unit": "km/h"}},
         "vehicle_speed.signal"),
        ({"vehicle_speed": {"message": "NOPE", "signal": "SPEED", "unit": "km/h"}},
         "vehicle_speed.message"),
        ({"vehicle_speed": {"message": "SPEED", "signal": "SPEED", "unit": "furlong/s"}},
         "vehicle_speed.unit"),
        ({"dbc": "/nonexistent.dbc"}, "dbc"),
    ],
)
def test_config_errors_name_the_key(patch: dict[str, object], key: str) -> None:
    raw = _rav4_map_dict() | patch
    with pytest.raises(ConfigError) as ei:
        can_map_from_dict(raw, source="t.yaml")
    assert ei.value.key == key
