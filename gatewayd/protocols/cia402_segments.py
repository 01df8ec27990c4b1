"""The segments of a CiA 402 device, built from its drives: command (with the deadman), control and state.

For `diff_drive` (prefix `wheel` by default) and roles left/right, `cia402_drive` (prefix: the device's name)
and the single role `drive`. Each field's `Point.key` is what gatewayd/drivers/cia402.py produces or takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from gatewayd.model import (
    Direction,
    Field,
    OnRange,
    Point,
    Prim,
    RosMapping,
    Scalar,
    Segment,
    String,
)

STATE_LENGTH = 24  # the longest CiA 402 state name, "not_ready_to_switch_on", is 22
FAULT_TEXT_LENGTH = 63
JOINT_NAME_LENGTH = 32
DEFAULT_JOINTS = ("left_wheel_joint", "right_wheel_joint")  # the names robot descriptions (URDF) use most
CONTROL = ("enable", "disable", "quick_stop", "fault_reset")
TWIST = RosMapping(type="geometry_msgs/Twist", fields=(("linear.x", "linear"), ("angular.z", "angular")))


@dataclass(frozen=True, slots=True)
class Polled:
    """An SDO-polled field of the state segment: its name, C type and unit."""

    name: str
    prim: Prim
    unit: str | None


@dataclass(frozen=True, slots=True)
class Shape:
    """What the segments depend on: the kind, roles, command form, limits, deadman and staleness."""

    kind: str
    prefix: str
    roles: tuple[str, ...]
    command: str  # twist | wheels (diff_drive); velocity (cia402_drive)
    max_speed: float | None
    deadman: float
    stale_after: float
    polled: tuple[Polled, ...] = ()
    joints: tuple[str, ...] = DEFAULT_JOINTS  # diff_drive: JointState's names, left then right


def segments(shape: Shape) -> tuple[Segment, ...]:
    """The command, control and state segments, in that order."""
    return (_command(shape), _control(shape), _state(shape))


def names(shape: Shape) -> tuple[str, str, str]:
    """The three segment names."""
    return f"{shape.prefix}_cmd", f"{shape.prefix}_ctl", f"{shape.prefix}_state"


def _speed(name: str, key: str, unit: str, limit: float | None) -> Field:
    low = None if limit is None else -limit
    return Field(name, Scalar(Prim.LREAL), unit=unit, minimum=low, maximum=limit, on_range=OnRange.CLAMP, safe=0.0,
                 point=Point(key))


def _command(shape: Shape) -> Segment:
    name = names(shape)[0]
    if shape.kind != "diff_drive":
        fields: Sequence[Field] = (_speed("velocity", "drive.velocity", "rad/s", shape.max_speed),)
        ros: RosMapping | None = None
    elif shape.command == "wheels":
        limit = shape.max_speed
        fields = (_speed("left", "left", "rad/s", limit), _speed("right", "right", "rad/s", limit))
        ros = None
    else:
        fields = (_speed("linear", "linear", "m/s", None), _speed("angular", "angular", "rad/s", None))
        ros = TWIST
    return Segment(name, Direction.TO_DEVICE, tuple(fields), deadman=shape.deadman, ros=ros)


def _control(shape: Shape) -> Segment:
    fields = tuple(Field(key, Scalar(Prim.BOOL), once=True, point=Point(key)) for key in CONTROL)
    return Segment(names(shape)[1], Direction.TO_DEVICE, fields)


_QUANTITIES: tuple[tuple[str, Scalar | String, str | None], ...] = (
    ("velocity", Scalar(Prim.LREAL), "rad/s"),
    ("position", Scalar(Prim.LREAL), "rad"),
    ("statusword", Scalar(Prim.UINT), None),
    ("fault", Scalar(Prim.UINT), None),
    ("state", String(STATE_LENGTH), None),
    ("fault_text", String(FAULT_TEXT_LENGTH), None),
)


def _state(shape: Shape) -> Segment:
    fields: list[Field] = [Field("enabled", Scalar(Prim.BOOL), point=Point("enabled"))]
    single = shape.kind != "diff_drive"
    for quantity, ctype, unit in _QUANTITIES:
        for role in shape.roles:
            name = quantity if single else f"{role}_{quantity}"
            fields.append(Field(name, ctype, unit=unit, point=Point(f"{role}.{quantity}")))
    fields += [Field(p.name, Scalar(p.prim), unit=p.unit, point=Point(f"sdo.{p.name}")) for p in shape.polled]
    ros = None
    if not single:
        # The joint names are constants of the segment (every sample carries them), so that JointState's `name`
        # is filled as robot_state_publisher and every other consumer needs it.
        fields += [Field(f"{role}_joint", String(JOINT_NAME_LENGTH), constant=joint)
                   for role, joint in zip(shape.roles, shape.joints, strict=True)]
        ros = RosMapping(type="sensor_msgs/JointState", fields=(
            ("name[0]", "left_joint"), ("name[1]", "right_joint"),
            ("position[0]", "left_position"), ("position[1]", "right_position"),
            ("velocity[0]", "left_velocity"), ("velocity[1]", "right_velocity")))
    return Segment(names(shape)[2], Direction.TO_ROS, tuple(fields), stale_after=shape.stale_after, ros=ros)
