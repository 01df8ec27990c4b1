"""A segment's `ros:` mapping: parsed into the model, resolved against rosbags' real message definitions.

Located errors live in tests/maps/bad/ros_mapping.yaml (test_config runs it); here: the issue's form becomes
the right RosMapping and resolves to the right assignments, generated message types, and rosbags stays
unimported for maps without `ros:`.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import pytest

from gatewayd.config import loads, validate
from gatewayd.model import Direction, Field, Prim, RosMapping, RosQos, Scalar, Segment
from gatewayd.ros.genmsg import generated_msg, generated_types
from gatewayd.ros.mapping import camel, check, resolve
from gatewayd.ros.msgdefs import ROS1, ROS2, MsgField, normalise, ros1_name
from tests.rig import REPO

ISSUE = """
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
types:
  Axis:
    members:
      x: {type: REAL, offset: 0}
      y: {type: REAL, offset: 2}
      z: {type: REAL, offset: 4}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      conveyor_state:
        direction: to_ros
        ros: {topic: /line1/conveyor, type: std_msgs/Float64MultiArray, qos: {depth: 1, durability: transient_local}}
        fields:
          belt_speed:  {type: REAL, from: {holding: 10, encoding: float32}}
          label:       {type: "STRING[8]", from: {holding: 60, count: 4}}
          temps:       {type: "ARRAY[0..2] OF INT", from: {input: 20}}
          parts_count: {type: UDINT, from: {input: 4, encoding: uint32}}
      pack_state:
        direction: to_ros
        ros:
          topic: /battery/state
          type: sensor_msgs/BatteryState
          fields: {voltage: volts, current: amps, percentage: soc, cell_voltage: cells, "cell_temperature[1]": amps}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}, unit: V}
          amps:  {type: REAL, from: {holding: 2, encoding: float32}, unit: A}
          soc:   {type: REAL, from: {holding: 4, encoding: float32}, scale: 0.01}
          cells: {type: "ARRAY[0..3] OF REAL", from: {holding: 30, encoding: float32}}
      arm_pose:
        direction: to_ros
        fields:
          tool: {type: Axis, from: {holding: 100}}
          when: {type: TIME, from: {holding: 110}}
      wheel_cmd:
        direction: to_device
        ros: {type: geometry_msgs/Twist, fields: {linear.x: speed, angular.z: turn}}
        fields:
          speed: {type: REAL, to: {holding: 40, encoding: float32}}
          turn:  {type: LREAL, to: {holding: 44, encoding: float32}}
      offset_cmd:
        direction: to_device
        ros: {type: geometry_msgs/Vector3, topic: offset}
        fields:
          x: {type: REAL, to: {holding: 50, encoding: float32}}
          z: {type: REAL, to: {holding: 52, encoding: float32}}
      level:
        direction: to_ros
        ros: {type: std_msgs/Float32}
        fields:
          height: {type: REAL, from: {holding: 70, encoding: float32}}
"""


@pytest.fixture(scope="module")
def config():
    return loads(ISSUE, "issue.yaml")


def _resolved(config, name, dialect=ROS1):
    device, segment = next((d, s) for d, s in config.segments() if s.name == name)
    return resolve(device, segment, "gw", dialect)


def _places(resolved):
    return [(".".join(a.msg_path), a.field, a.index) for a in resolved.assignments]


def test_issue_form_becomes_the_model(config) -> None:
    """The issue's `ros:` forms parse into RosMapping with topic, type, field pairs in map order, and QoS."""
    state = config.device("conveyor").segments[0]
    assert state.ros == RosMapping("/line1/conveyor", "std_msgs/Float64MultiArray", (), RosQos(1, "transient_local"))
    pack = config.device("conveyor").segments[1]
    assert pack.ros is not None
    assert pack.ros.fields == (("voltage", "volts"), ("current", "amps"), ("percentage", "soc"),
                               ("cell_voltage", "cells"), ("cell_temperature[1]", "amps"))
    assert pack.ros.qos == RosQos()
    assert config.device("conveyor").segments[2].ros is None


def test_multiarray_carries_numeric_fields_in_declaration_order(config) -> None:
    """A *MultiArray without fields: takes scalars and arrays of numbers in order, leaving strings out."""
    r = _resolved(config, "conveyor_state")
    assert (r.topic, r.type, r.ros1_type, r.generated) == ("/line1/conveyor", "std_msgs/msg/Float64MultiArray",
                                                           "std_msgs/Float64MultiArray", False)
    assert _places(r) == [("data", "belt_speed", 0), ("data", "temps", 1), ("data", "parts_count", 4)]
    assert r.qos.durability == "transient_local" and not r.stamped


def test_standard_type_mapping_resolves_paths_and_stamps_header(config) -> None:
    """BatteryState: mapped fields at their places (whole arrays, one element), the rest default; header stamped."""
    r = _resolved(config, "pack_state")
    assert _places(r) == [("voltage", "volts", None), ("current", "amps", None), ("percentage", "soc", None),
                          ("cell_voltage", "cells", None), ("cell_temperature", "amps", 1)]
    assert r.assignments[3].msg_field == MsgField("cell_voltage", "float32", 0)
    assert r.stamped and r.msg_name == "BatteryState" and r.package == "sensor_msgs"


def test_command_mappings_by_path_by_name_and_single_data(config) -> None:
    """Twist by path, Vector3 by field names without fields:, std_msgs/Float32 for a one-field segment."""
    twist = _resolved(config, "wheel_cmd")
    assert _places(twist) == [("linear.x", "speed", None), ("angular.z", "turn", None)]
    assert twist.direction is Direction.TO_DEVICE and not twist.stamped
    assert _places(_resolved(config, "offset_cmd")) == [("x", "x", None), ("z", "z", None)]
    assert _resolved(config, "offset_cmd").topic == "offset"
    assert _places(_resolved(config, "level")) == [("data", "height", None)]


def test_segment_without_ros_gets_a_generated_type_on_its_own_name(config) -> None:
    """ROBIN's rule: topic = segment name; the type is generated, CamelCase, every field by name, stamped."""
    r = _resolved(config, "arm_pose")
    assert (r.topic, r.type, r.ros1_type, r.generated, r.stamped) == ("arm_pose", "gw/msg/ArmPose", "gw/ArmPose",
                                                                      True, True)
    assert [a.msg_field.base for a in r.assignments] == ["gw/msg/Axis", "time"]


def test_generated_messages_in_both_dialects(config) -> None:
    """ROBIN's type table in .msg text: nested struct types get their own message; ROS 2 spells time its way."""
    ros1 = generated_types(config, "gw", ROS1)
    assert sorted(ros1) == ["ArmPose", "Axis"]
    assert ros1["ArmPose"].splitlines()[1:] == ["std_msgs/Header header  # stamp: the sample's time", "Axis tool",
                                                 "time when"]
    assert ros1["Axis"].splitlines()[1:] == ["float32 x", "float32 y", "float32 z"]
    ros2 = generated_types(config, "gw", ROS2)
    assert ros2["ArmPose"].splitlines()[3] == "builtin_interfaces/Time when"
    assert generated_types(config, "gw", ROS1) == ros1  # deterministic


def test_generated_msg_refuses_names_a_dialect_cannot_spell() -> None:
    """ROS 2 field names are lower case; a to_ros field named header would hide the stamp."""
    seg = Segment("motor", Direction.TO_DEVICE, (Field("Speed", Scalar(Prim.REAL)),))
    assert "float32 Speed" in generated_msg(seg, "gw", ROS1)
    with pytest.raises(ValueError, match="Speed"):
        generated_msg(seg, "gw", ROS2)
    with pytest.raises(ValueError, match="header"):
        generated_msg(Segment("s", Direction.TO_ROS, (Field("header", Scalar(Prim.REAL)),)), "gw")


def test_generated_name_collision_is_refused() -> None:
    """Two segments (or a segment and a struct type) that become one message name are an error, not a merge."""
    config = loads(ISSUE.replace("level:", "arm_Pose:").replace("ros: {type: std_msgs/Float32}", ""), "x.yaml")
    with pytest.raises(ValueError, match="both become message ArmPose"):
        generated_types(config, "gw")


def test_resolve_refuses_a_wrong_driver_mapping() -> None:
    """Segments built by drivers (not parsed) are checked by resolve: a misspelt field is a ValueError."""
    seg = Segment("wheel_cmd", Direction.TO_DEVICE, (Field("speed", Scalar(Prim.REAL)),),
                  ros=RosMapping(type="geometry_msgs/Twist", fields=(("linear.xx", "speed"),)))
    issues = check(seg, seg.ros)
    assert [i.message for i in issues] == ["linear (geometry_msgs/msg/Vector3) has no field xx"]
    assert issues[0].hint == "did you mean x?"
    config = loads(ISSUE, "issue.yaml")
    device = config.device("conveyor")
    with pytest.raises(ValueError, match=r"wheel_cmd: ros: linear .* has no field xx"):
        resolve(device, seg, "gw")
    fixed = replace(seg, ros=RosMapping(type="geometry_msgs/Twist", fields=(("linear.x", "speed"),)))
    assert _places(resolve(device, fixed, "gw")) == [("linear.x", "speed", None)]


def test_one_dialect_only_is_a_warning_and_that_generator_refuses() -> None:
    """std_msgs/Header.seq exists in ROS 1 only: validate warns; resolve works for ROS 1, refuses for ROS 2."""
    seg = Segment("hdr", Direction.TO_ROS, (Field("n", Scalar(Prim.UDINT)),),
                  ros=RosMapping(type="std_msgs/Header", fields=(("seq", "n"),)))
    issues = check(seg, seg.ros)
    assert [(i.warning, i.message.split(":")[0]) for i in issues] == [(True, "ROS 2 jazzy")]
    config = loads(ISSUE, "issue.yaml")
    device = config.device("conveyor")
    assert _places(resolve(device, seg, "gw", ROS1)) == [("seq", "n", None)]
    with pytest.raises(ValueError, match="no field seq"):
        resolve(device, seg, "gw", ROS2)


def test_type_names_in_both_spellings() -> None:
    """pkg/Name and pkg/msg/Name are one type; CamelCase of segment names as ROS 2 wants message names."""
    assert normalise("sensor_msgs/BatteryState") == normalise("sensor_msgs/msg/BatteryState")
    assert normalise("BatteryState") is None
    assert ros1_name("sensor_msgs/msg/BatteryState") == "sensor_msgs/BatteryState"
    assert camel("conveyor_state") == "ConveyorState" and camel("hc10_cmd") == "Hc10Cmd"


def test_validate_without_ros_never_imports_rosbags(tmp_path) -> None:
    """rosbags (a heavy import) loads only for maps with a ros: type; the demo map has none."""
    probe = ("import sys; from gatewayd.config import validate; validate(sys.argv[1]); "
             "print('rosbags' in sys.modules)")
    plain = subprocess.run([sys.executable, "-c", probe, str(REPO / "etc" / "gatewayd.yaml")], capture_output=True,
                           text=True, check=True, cwd=REPO, timeout=60)
    assert plain.stdout.strip() == "False"
    mapped = tmp_path / "issue.yaml"
    mapped.write_text(ISSUE)
    with_ros = subprocess.run([sys.executable, "-c", probe, str(mapped)], capture_output=True, text=True,
                              check=True, cwd=REPO, timeout=60)
    assert with_ros.stdout.strip() == "True"
    assert validate(mapped)[0] is not None


def test_a_drivers_default_mapping_is_checked_at_the_device() -> None:
    """check_default_mapping locates a driver-built mapping's mistake at the node the config module gives."""
    from gatewayd.config.reading import Report
    from gatewayd.config.rosmap import check_default_mapping
    from gatewayd.config.yamlmarks import compose

    node, _ = compose("devices:\n  base: {bus: can0}\n", "drive.yaml")
    seg = Segment("wheel_state", Direction.TO_ROS, (Field("left", Scalar(Prim.LREAL)),),
                  ros=RosMapping(type="sensor_msgs/JointState", fields=(("positon[0]", "left"),)))
    report = Report("drive.yaml")
    assert node is not None
    check_default_mapping(report, node, "devices.base", seg)
    assert [str(p) for p in report.problems] == [
        "drive.yaml:1:1: devices.base.ros.fields.positon[0]: segment wheel_state: sensor_msgs/msg/JointState has no "
        "field positon (did you mean position?)"]
