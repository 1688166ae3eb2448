"""Parameter validation: at configure time (clear errors naming the parameter) and at run
time (limits.* validated and applied to the safety gate; static parameters refused while
configured).  Real nodes, real parameter services."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import RosHarness

from wheel_power_manager.errors import ConfigError
from wheel_power_manager.ros.manager_node import WheelPowerManagerNode
from wheel_power_manager.ros.params import PARAMETERS, validate, validate_limits


def test_defaults_validate_to_the_shipped_truck() -> None:
    p = validate({})
    assert p.vehicle.name == "man_10t_8x8" and p.vehicle.n_wheels == 8
    assert p.terrain.surfaces[0].name == "concrete"
    assert p.strategy == "optimal" and p.control_rate_hz == 100.0
    assert not p.can.enabled and p.can.map_path.name == "wpm_driveline_map.yaml"


def test_per_wheel_terrain_and_other_vehicle() -> None:
    p = validate({"vehicle": "hmmwv_4x4", "terrain.wheels": ["ice", "concrete", "ice", "sand"],
                  "terrain.grade_percent": 10.0})
    assert [s.name for s in p.terrain.surfaces] == ["ice", "concrete", "ice", "sand"]
    assert p.terrain.grade_rad == pytest.approx(np.arctan(0.1))


@pytest.mark.parametrize(("values", "key", "text"), [
    ({"vehicle": "no_such_truck"}, "vehicle", "cannot read"),
    ({"terrain.surface": "lava"}, "terrain.surface", "unknown surface"),
    ({"terrain.wheels": ["ice", "ice"]}, "terrain.wheels", "8 surfaces"),
    ({"strategy": "fastest"}, "strategy", "unknown strategy"),
    ({"control_rate_hz": 0.0}, "control_rate_hz", "> 0"),
    ({"control_rate_hz": float("nan")}, "control_rate_hz", "> 0"),
    ({"stale_demand_s": -1.0}, "stale_demand_s", "> 0"),
    ({"status_rate_hz": -1.0}, "status_rate_hz", ">= 0"),
    ({"can.bitrate": 0}, "can.bitrate", "positive"),
    ({"can.wheel_states_from_can": True}, "can.wheel_states_from_can", "can.enabled"),
    ({"can.enabled": True, "can.map": "/nonexistent.yaml"}, "can.map", "not found"),
    ({"limits.torque_scale": 1.5}, "limits.torque_scale", "within"),
    ({"limits.ramp_down_time_s": float("inf")}, "limits.ramp_down_time_s", "finite"),
])
def test_bad_values_name_the_parameter(values: dict[str, Any], key: str, text: str) -> None:
    with pytest.raises(ConfigError, match=text) as info:
        validate(values)
    assert info.value.key == key


def test_runtime_limits_merge_over_the_current_ones() -> None:
    base = validate_limits({"limits.torque_scale": 0.5})
    merged = validate_limits({"limits.ramp_up_time_s": 1.0}, base)
    assert (merged.torque_scale, merged.ramp_up_time_s) == (0.5, 1.0)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    h = RosHarness(isolated=True)
    yield h
    h.close()


def _node(ros: RosHarness, **overrides: Any) -> WheelPowerManagerNode:
    params = [Parameter(k, value=v) for k, v in overrides.items()]
    node = WheelPowerManagerNode(context=ros.context, parameter_overrides=params)
    ros.add(node)
    return node


def test_configure_fails_cleanly_on_a_bad_parameter(ros: RosHarness) -> None:
    node = _node(ros, strategy="fastest")
    probe = ros.probe(())
    ros.run(node.trigger_configure)
    assert probe.lifecycle_state(node.get_name()) == "unconfigured"
    assert node.pipeline is None and not node.configured
    # Fixed, it configures.
    assert ros.run(lambda: node.set_parameters([Parameter("strategy", value="equal_torque")])
                   )[0].successful
    ros.run(node.trigger_configure)
    assert probe.lifecycle_state(node.get_name()) == "inactive" and node.configured
    assert node.pipeline is not None and node.pipeline.allocator.name == "equal_torque"


def test_limits_change_at_run_time_and_are_validated(ros: RosHarness) -> None:
    node = _node(ros)
    ros.run(node.trigger_configure)
    ros.run(node.trigger_activate)
    assert node.pipeline is not None
    rated = np.asarray(node.pipeline.vehicle.max_torque_nm)
    res = ros.run(lambda: node.set_parameters([Parameter("limits.torque_scale", value=0.25),
                                               Parameter("limits.ramp_up_time_s", value=1.0)]))
    assert all(r.successful for r in res)
    np.testing.assert_allclose(node.pipeline.gate.max_torque_nm, 0.25 * rated)
    assert node.pipeline.gate.settings.ramp_up_time_s == 1.0
    for name, bad in (("limits.torque_scale", 2.0), ("limits.torque_scale", -0.1),
                      ("limits.ramp_down_time_s", 0.0)):
        res = ros.run(lambda n=name, b=bad: node.set_parameters([Parameter(n, value=b)]))
        assert not res[0].successful, (name, bad)
    np.testing.assert_allclose(node.pipeline.gate.max_torque_nm, 0.25 * rated)
    # A static parameter is refused while configured (it would silently not apply) ...
    res = ros.run(lambda: node.set_parameters([Parameter("vehicle", value="hmmwv_4x4")]))
    assert not res[0].successful and "configure" in res[0].reason
    # ... and accepted once cleaned up.
    ros.run(node.trigger_deactivate)
    ros.run(node.trigger_cleanup)
    assert not node.configured
    res = ros.run(lambda: node.set_parameters([Parameter("vehicle", value="hmmwv_4x4")]))
    assert res[0].successful
    ros.run(node.trigger_configure)
    assert node.pipeline is not None and node.pipeline.vehicle.n_wheels == 4
    # The run-time limits survive a re-configure.
    np.testing.assert_allclose(node.pipeline.gate.max_torque_nm,
                               0.25 * np.asarray(node.pipeline.vehicle.max_torque_nm))


def test_every_parameter_has_a_description() -> None:
    assert all(spec.description for spec in PARAMETERS.values())
