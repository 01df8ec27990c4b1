"""The map's CANopen devices: the issue's diff_drive form, cia402_drive, the segments built, located errors.

Bad maps with their expected problems are data files (tests/maps/bad/canopen_*.yaml, run by test_config.py).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from gatewayd.config import load, validate
from gatewayd.model import Direction, Prim, Scalar, String
from gatewayd.protocols.cia402 import DriveSettings, NodeSpec
from gatewayd.shm.layout import layout_of

DATA = Path(__file__).parent / "data"
SHIPPED = Path(__file__).parent.parent / "gatewayd" / "data" / "drives" / "servo.eds"

ISSUE = """\
buses:
  can0: {kind: canopen, interface: socketcan, channel: can0, bitrate: 1000000, sync: 10ms}
devices:
  wheels:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 2, eds: drives/servo.eds}, right: {node: 3, eds: drives/servo.eds, invert: true}}
    wheel_radius: 0.1      # m
    track_width: 0.5       # m
    gear_ratio: 20
    encoder_cpr: 4096
    deadman: 200ms
"""


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "drives").mkdir(exist_ok=True)
    shutil.copy(SHIPPED, tmp_path / "drives" / "servo.eds")
    path = tmp_path / "gatewayd.yaml"
    path.write_text(text)
    return path


def test_the_issue_form_is_accepted_with_paths_relative_to_the_map(tmp_path: Path) -> None:
    """The issue's wheels device: three segments, the EDS resolved next to the map, the options kept."""
    config = load(write(tmp_path, ISSUE))
    wheels = config.device("wheels")
    assert [s.name for s in wheels.segments] == ["wheel_cmd", "wheel_ctl", "wheel_state"]
    assert wheels.protocol is not None and wheels.protocol.kind == "diff_drive"
    settings = DriveSettings.of(wheels)
    assert settings.drives[1] == NodeSpec("right", 3, (tmp_path / "drives" / "servo.eds").resolve(), invert=True)
    assert settings.gear_ratio == 20.0 and settings.encoder_cpr == 4096
    assert settings.given == {"gear_ratio", "wheel_radius", "track_width", "encoder_cpr"}
    cmd, ctl, state = wheels.segments
    assert cmd.direction is Direction.TO_DEVICE and cmd.deadman == 0.2
    assert [(f.name, f.point and f.point.key, f.safe) for f in cmd.fields] == [
        ("linear", "linear", 0.0), ("angular", "angular", 0.0)]
    assert cmd.ros is not None and cmd.ros.type == "geometry_msgs/Twist"
    assert dict(cmd.ros.fields) == {"linear.x": "linear", "angular.z": "angular"}
    assert all(f.once and f.type == Scalar(Prim.BOOL) for f in ctl.fields)
    assert [f.name for f in ctl.fields] == ["enable", "disable", "quick_stop", "fault_reset"]
    assert state.direction is Direction.TO_ROS and state.ros is not None
    assert state.ros.type == "sensor_msgs/JointState"
    keys = {f.name: f.point.key for f in state.fields if f.point}
    assert keys["right_velocity"] == "right.velocity" and keys["left_fault_text"] == "left.fault_text"
    assert state.field("left_state").type == String(24)
    assert layout_of(state).size > 0
    # JointState's names: constants of the segment, mapped before the positions and velocities.
    assert [(f.name, f.constant) for f in state.fields if f.constant is not None] == [
        ("left_joint", "left_wheel_joint"), ("right_joint", "right_wheel_joint")]
    assert dict(state.ros.fields)["name[0]"] == "left_joint" and dict(state.ros.fields)["name[1]"] == "right_joint"


def test_joint_names_from_the_map_reach_the_segment_and_survive_expand(tmp_path: Path) -> None:
    """`joints:` names the wheels as the robot description does; `validate --expand` writes them back."""
    from gatewayd.config import loads
    from gatewayd.config.render import render_map

    joints = "    joints: {left: base_l_wheel, right: base_r_wheel}\n"
    text = ISSUE.replace("    deadman: 200ms\n", "    deadman: 200ms\n" + joints)
    config = load(write(tmp_path, text))
    state = config.device("wheels").segments[2]
    assert (state.field("left_joint").constant, state.field("right_joint").constant) == ("base_l_wheel",
                                                                                           "base_r_wheel")
    assert loads(render_map(config), str(tmp_path / "expanded.yaml")).device("wheels") == config.device("wheels")


def test_wheels_command_form_sdo_fields_and_single_drive(tmp_path: Path) -> None:
    """command: wheels gives left/right rad/s limited by max_wheel_speed; cia402_drive has its own prefix;
    an SDO-polled field joins the state segment with its type and unit."""
    text = ISSUE.replace("    deadman: 200ms\n", """    deadman: 200ms
    command: wheels
    max_wheel_speed: 12
    sdo: {bus_voltage: {drive: left, index: 0x6079, type: REAL, scale: 0.001, unit: V}}
  spindle:
    bus: can0
    profile: cia402_drive
    node: 9
    gear_ratio: 5
""")
    config = load(write(tmp_path, text))
    cmd = config.device("wheels").segments[0]
    assert [(f.name, f.minimum, f.maximum) for f in cmd.fields] == [("left", -12.0, 12.0), ("right", -12.0, 12.0)]
    state = config.device("wheels").segments[2]
    volts = state.field("bus_voltage")
    assert volts.type == Scalar(Prim.REAL) and volts.unit == "V"
    assert volts.point is not None and volts.point.key == "sdo.bus_voltage"
    spindle = config.device("spindle")
    assert [s.name for s in spindle.segments] == ["spindle_cmd", "spindle_ctl", "spindle_state"]
    assert spindle.segments[0].fields[0].point is not None
    assert spindle.segments[0].fields[0].point.key == "drive.velocity"
    assert DriveSettings.of(spindle).drives == (NodeSpec("drive", 9),)  # no eds: the shipped generic servo
    assert DriveSettings.of(spindle).drives[0].eds_file == SHIPPED


def test_two_diff_drives_without_prefixes_collide_at_their_profile(tmp_path: Path) -> None:
    """Generated segment names join the duplicate check, located at the second device's profile:."""
    text = ISSUE + """  wheels2:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 4}, right: {node: 5}}
"""
    config, problems = validate(str(write(tmp_path, text)))
    assert config is None
    messages = [str(p) for p in problems if not p.warning]
    assert len(messages) == 3
    assert all(":15:14: devices.wheels2.wheel_" in m and "already used by devices.wheels.wheel_" in m
               for m in messages)


def test_a_third_party_eds_is_accepted(tmp_path: Path) -> None:
    """The vendor-style EDS in tests/data passes the object checks like gatewayd's own."""
    shutil.copy(DATA / "acme_servo402.eds", tmp_path / "acme.eds")
    text = ISSUE.replace("eds: drives/servo.eds", "eds: acme.eds")
    assert load(write(tmp_path, text)).device("wheels").segments


def test_mode_9_without_sync_is_warned_about(tmp_path: Path) -> None:
    """Cyclic synchronous velocity expects a SYNC every cycle: a bus without `sync:` gets a warning, located at
    the device's `mode`; the same device on a bus with SYNC gets none."""
    path = tmp_path / "m9.yaml"
    path.write_text(
        "buses:\n"
        "  c: {kind: canopen, interface: virtual, channel: t}\n"
        "  s: {kind: canopen, interface: virtual, channel: u, sync: 10ms}\n"
        "devices:\n"
        "  lift: {bus: c, profile: cia402_drive, node: 5, mode: 9}\n"
        "  lift2: {bus: s, profile: cia402_drive, node: 6, mode: 9, prefix: lift_b}\n"
    )
    config, problems = validate(path)
    assert config is not None
    sync = [p for p in problems if "SYNC" in p.message]
    assert [(p.line, p.path, p.warning) for p in sync] == [(5, "devices.lift.mode", True)]
