"""How each segment appears in ROS: topic, message type and which message field carries which segment field.

The one place both code generators (`codegen ros1`, `codegen ros2`) and the map's checks learn the ROS side
of a segment. API (stable; the ROS 2 generator and `gatewayd.ros.convert` use it):

    resolve(device, segment, package, dialect="ros1") -> Resolved    # ValueError when the mapping is wrong
    Resolved(segment, device, direction, topic, type, generated, assignments, qos, stamped)
        .type       'pkg/msg/Name' (ROS 2 form); .ros1_type 'pkg/Name'; .package; .msg_name
        .generated  True: the type is generated from the segment's struct (gatewayd.ros.genmsg)
        .stamped    True: the message has a top-level std_msgs/Header `header` the node stamps with the
                    sample's time (generated to_ros types get one)
    Assignment(msg_path, field, index, msg_field)
        msg_path  ('linear', 'x'): where in the message; field: the segment field's name;
        index     None: the whole message field; else the element of the array/sequence at msg_path (a
                  segment ARRAY field with an index fills elements index..index+count-1: the MultiArray rule)
        msg_field the definition at msg_path (gatewayd.ros.msgdefs.MsgField: base type, array length)
    check(segment, mapping) -> list[Issue]     # every mistake, for config.rosmap to locate in the YAML
    camel(name) -> 'CamelCase'; generated type names: camel(segment name), camel(struct type name)

Rules (issue 6): `type` None → a generated message named camel(segment name) in `package`, every field by
name. `topic` None → the segment's name (ROBIN's rule). A `*MultiArray` type without `fields:` carries the
segment's numeric fields (scalars, arrays of them; BOOL as 0/1) in declaration order in `data`. Another type
without `fields:` maps segment fields to message fields of the same name, or a one-field segment to a
message whose only field is `data` (std_msgs/Float64 and kin). Message fields left unmapped keep their
defaults. Types are checked against rosbags' ROS 1 noetic and ROS 2 jazzy stores: a mistake in both is an
error, in one only a warning naming that store (its generator will refuse the segment).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from gatewayd.hints import did_you_mean
from gatewayd.model import (
    Array,
    CType,
    Device,
    Direction,
    Prim,
    RosMapping,
    RosQos,
    Scalar,
    Segment,
    String,
    StructType,
    Time,
    type_name,
)
from gatewayd.ros import msgdefs
from gatewayd.ros.fits import fits
from gatewayd.ros.msgdefs import DIALECTS, ROS1, ROS2, STORE_NAMES, MsgField

HEADER = "std_msgs/msg/Header"
_PATH = re.compile(r"([A-Za-z][A-Za-z0-9_]*)(?:\[(\d{1,6})\])?\Z")


@dataclass(frozen=True, slots=True)
class Assignment:
    """One segment field carried at one place of the message (see the module docstring)."""

    msg_path: tuple[str, ...]
    field: str
    index: int | None
    msg_field: MsgField


@dataclass(frozen=True, slots=True)
class Resolved:
    """A segment's ROS side, fully resolved (see the module docstring)."""

    segment: str
    device: str
    direction: Direction
    topic: str
    type: str
    generated: bool
    assignments: tuple[Assignment, ...]
    qos: RosQos
    stamped: bool

    @property
    def ros1_type(self) -> str:
        """`pkg/Name`, as ROS 1 tools (rostopic, roscpp headers) spell it."""
        return msgdefs.ros1_name(self.type)

    @property
    def package(self) -> str:
        """The message type's package."""
        return self.type.split("/", 1)[0]

    @property
    def msg_name(self) -> str:
        """The message type's name without its package."""
        return self.type.rsplit("/", 1)[1]


@dataclass(frozen=True, slots=True)
class Issue:
    """A mistake in a mapping. `entry` indexes `RosMapping.fields` (None: about the mapping as a whole);
    `at` says what to point at: "key" (the message field), "value" (the segment field), "type" or "fields"."""

    entry: int | None
    at: str
    message: str
    hint: str | None = None
    warning: bool = False


def camel(name: str) -> str:
    """A generated message's name: `conveyor_state` → `ConveyorState` (ROS 2 insists on CamelCase)."""
    return "".join(part[:1].upper() + part[1:] for part in name.split("_") if part)


def resolve(device: Device, segment: Segment, package: str, dialect: str = ROS1) -> Resolved:
    """The segment's ROS side for one dialect; ValueError naming the segment when its mapping is wrong there."""
    mapping = segment.ros or RosMapping()
    errors = [i for i in _check_dialect(segment, mapping, dialect) if not i.warning]
    if errors:
        raise ValueError(f"segment {segment.name}: ros: {errors[0].message}")
    topic = mapping.topic or segment.name
    if mapping.type is None:
        return Resolved(segment.name, device.name, segment.direction, topic, f"{package}/msg/{camel(segment.name)}",
                        True, _generated(segment, package, dialect), mapping.qos,
                        segment.direction is Direction.TO_ROS)
    msgtype = msgdefs.normalise(mapping.type)
    assert msgtype is not None  # checked above
    assignments = tuple(a for a, _ in _assignments_checked(segment, mapping, msgtype, dialect) if a is not None)
    stamped = _has_header(msgtype, dialect) and not any(a.msg_path[:2] == ("header", "stamp") for a in assignments)
    return Resolved(segment.name, device.name, segment.direction, topic, msgtype, False, assignments, mapping.qos,
                    stamped)


def check(segment: Segment, mapping: RosMapping) -> list[Issue]:
    """Every mistake of a segment's mapping against both dialects (a mistake in one only is a warning)."""
    if mapping.type is None:
        if mapping.fields:
            return [Issue(None, "fields", "fields: maps onto a message type, and this mapping has no type:",
                          "without type: the segment gets a generated message carrying every field by name")]
        return []
    known = check_type(mapping.type)
    if known:
        return known
    msgtype = msgdefs.normalise(mapping.type)
    assert msgtype is not None
    have = [d for d in DIALECTS if msgdefs.fields_of(msgtype, d) is not None]
    per = {d: _check_dialect(segment, mapping, d) for d in have}
    out: list[Issue] = []
    for d in DIALECTS:
        if d not in have:
            other = STORE_NAMES[d]
            out.append(Issue(None, "type", f"{msgtype} is not in {other}: codegen {d} will refuse this segment",
                             warning=True))
    first = per[have[0]]
    both = [i for i in first if len(have) == 1 or i in per[have[1]]]
    out += both
    for d in have:
        for i in per[d]:
            if i not in both and not i.warning:
                note = f"{STORE_NAMES[d]}: {i.message}; codegen {d} will refuse this segment"
                out.append(Issue(i.entry, i.at, note, i.hint, warning=True))
    return out


def check_type(name: str) -> list[Issue]:
    """The mistake of a message type name: not `pkg/Name`, or in neither type store (with a did-you-mean)."""
    msgtype = msgdefs.normalise(name)
    if msgtype is None:
        return [Issue(None, "type", f"'{name}' is not a message type", "write it as pkg/Name, e.g. "
                      "sensor_msgs/BatteryState")]
    if all(msgdefs.fields_of(msgtype, d) is None for d in DIALECTS):
        return [Issue(None, "type", f"unknown message type {name}", _type_hint(msgtype))]
    return []


def _type_hint(msgtype: str) -> str | None:
    known = sorted({*msgdefs.known_types(ROS1), *msgdefs.known_types(ROS2)})
    hint = did_you_mean(msgtype, known)
    if hint is None:
        hint = did_you_mean(msgtype.rsplit("/", 1)[1], [t.rsplit("/", 1)[1] for t in known])
        if hint is not None:
            name = hint.removeprefix("did you mean ").removesuffix("?")
            full = next(t for t in known if t.endswith("/" + name))
            hint = f"did you mean {msgdefs.ros1_name(full)}?"
    else:
        hint = f"did you mean {msgdefs.ros1_name(hint.removeprefix('did you mean ').removesuffix('?'))}?"
    return hint


# ---------------------------------------------------------------------------------------------------------------
# One dialect


def _check_dialect(segment: Segment, mapping: RosMapping, dialect: str) -> list[Issue]:
    if mapping.type is None:
        return check(segment, mapping)
    msgtype = msgdefs.normalise(mapping.type)
    if msgtype is None or msgdefs.fields_of(msgtype, dialect) is None:
        return [Issue(None, "type", f"{mapping.type} is not in {STORE_NAMES[dialect]}")]
    issues = [i for _, i in _assignments_checked(segment, mapping, msgtype, dialect) if i is not None]
    return issues


def _assignments_checked(
    segment: Segment, mapping: RosMapping, msgtype: str, dialect: str
) -> list[tuple[Assignment | None, Issue | None]]:
    if mapping.fields:
        return _explicit(segment, mapping.fields, msgtype, dialect)
    return _implicit(segment, msgtype, dialect)


def _explicit(
    segment: Segment, entries: Sequence[tuple[str, str]], msgtype: str, dialect: str
) -> list[tuple[Assignment | None, Issue | None]]:
    out: list[tuple[Assignment | None, Issue | None]] = []
    names = [f.name for f in segment.fields]
    taken: dict[str, int] = {}
    paths: list[tuple[tuple[str, ...], int]] = []
    for n, (path, field_name) in enumerate(entries):
        if field_name not in names:
            out.append((None, Issue(n, "value", f"segment {segment.name} has no field {field_name}",
                                    did_you_mean(field_name, names))))
            continue
        if segment.direction is Direction.TO_DEVICE and field_name in taken:
            out.append((None, Issue(n, "value", f"{field_name} is already taken from {entries[taken[field_name]][0]}"
                                    ": a command field can have one source only")))
            continue
        taken.setdefault(field_name, n)
        found = _locate(path, msgtype, dialect, n)
        if isinstance(found, Issue):
            out.append((None, found))
            continue
        msg_path, index, msg_field = found
        key = msg_path + ((f"[{index}]",) if index is not None else ())
        clash = next((entries[k][0] for p, k in paths if _overlap(p, key)), None)
        if clash is not None:
            out.append((None, Issue(n, "key", f"{path} overlaps {clash}, mapped before")))
            continue
        field = segment.field(field_name)
        if index is not None and isinstance(field.type, Array):
            out.append((None, Issue(n, "key", f"{path} is one element, {field_name} is {type_name(field.type)}: "
                                    "an array does not fit one element")))
            continue
        why = fits(field.type, msg_field, index is not None, segment.direction, dialect)
        if why is not None:
            out.append((None, Issue(n, "key", f"{path} is {_spelled(msg_field, index)}, {field_name} is "
                                    f"{type_name(field.type)}: {why}")))
            continue
        paths.append((key, n))
        out.append((Assignment(msg_path, field_name, index, msg_field), None))
    return out


def _overlap(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    n = min(len(a), len(b))
    return (a[:n] == b[:n] and not (len(a) > n and a[n].startswith("["))) or a == b


def _locate(
    path: str, msgtype: str, dialect: str, n: int
) -> tuple[tuple[str, ...], int | None, MsgField] | Issue:
    """Walk `linear.x` or `position[1]` down the message definitions."""
    parts = path.split(".")
    names: list[str] = []
    index: int | None = None
    current = msgtype
    for k, part in enumerate(parts):
        m = _PATH.match(part)
        if m is None or (m.group(2) is not None and k != len(parts) - 1):
            return Issue(n, "key", f"'{path}' is not a message field path",
                         "write name, name.sub or name[i]; an index only on the last name")
        name = m.group(1)
        fields = msgdefs.fields_of(current, dialect) or ()
        found = next((f for f in fields if f.name == name), None)
        where = f"{'.'.join(names)} ({current})" if names else current
        if found is None:
            return Issue(n, "key", f"{where} has no field {name}",
                         did_you_mean(name, [f.name for f in fields]) or _list(fields))
        names.append(name)
        if k < len(parts) - 1 and (not found.is_message or found.is_array):
            return Issue(n, "key", f"{'.'.join(names)} is {found.spelled()}, it has no fields")
        current = found.base
        if m.group(2) is not None:
            index = int(m.group(2))
            if not found.is_array:
                return Issue(n, "key", f"{'.'.join(names)} is {found.spelled()}, not an array: it has no [{index}]")
            if found.length and index >= found.length:
                return Issue(n, "key", f"{'.'.join(names)} has {found.length} elements, [{index}] is beyond them")
        last = found
    return tuple(names), index, last


def _list(fields: Sequence[MsgField]) -> str:
    return "fields: " + ", ".join(f.name for f in fields) if fields else "it has no fields"


def _spelled(f: MsgField, index: int | None) -> str:
    return f.base if index is not None else f.spelled()


def _implicit(segment: Segment, msgtype: str, dialect: str) -> list[tuple[Assignment | None, Issue | None]]:
    fields = msgdefs.fields_of(msgtype, dialect) or ()
    data = next((f for f in fields if f.name == "data"), None)
    if msgtype.endswith("MultiArray") and data is not None:
        return _multiarray(segment, data, dialect)
    by_name = {f.name: f for f in fields}
    if len(segment.fields) == 1 and len(fields) == 1 and data is not None and segment.fields[0].name not in by_name:
        only = segment.fields[0]
        why = fits(only.type, data, False, segment.direction, dialect)
        if why:
            return [(None, Issue(None, "type", f"{msgtype} data is {data.spelled()}, {only.name} is "
                                 f"{type_name(only.type)}: {why}"))]
        return [(Assignment(("data",), only.name, None, data), None)]
    missing = [f.name for f in segment.fields if f.name not in by_name]
    if missing:
        return [(None, Issue(None, "type", f"{msgtype} has no field {', '.join(missing)} of segment {segment.name}",
                             "map them with fields: {message field: segment field}"))]
    out: list[tuple[Assignment | None, Issue | None]] = []
    for f in segment.fields:
        why = fits(f.type, by_name[f.name], False, segment.direction, dialect)
        issue = Issue(None, "type", f"{f.name}: {msgtype} has {by_name[f.name].spelled()}, the segment "
                      f"{type_name(f.type)}: {why}") if why else None
        out.append((None, issue) if issue else (Assignment((f.name,), f.name, None, by_name[f.name]), None))
    return out


def _multiarray(segment: Segment, data: MsgField, dialect: str) -> list[tuple[Assignment | None, Issue | None]]:
    out: list[tuple[Assignment | None, Issue | None]] = []
    index = 0
    for f in segment.fields:
        count = f.type.count if isinstance(f.type, Array) else 1
        element = f.type.element if isinstance(f.type, Array) else f.type
        if not isinstance(element, Scalar):
            continue  # strings, times, structs are not numbers: a MultiArray leaves them out
        why = fits(element, data, True, segment.direction, dialect)
        if why:
            out.append((None, Issue(None, "type", f"data is {data.spelled()}, {f.name} is {type_name(f.type)}: {why}")))
        else:
            out.append((Assignment(("data",), f.name, index, data), None))
        index += count
    if not out:
        out.append((None, Issue(None, "type", f"segment {segment.name} has no numeric field for a MultiArray")))
    return out


def _has_header(msgtype: str, dialect: str) -> bool:
    fields = msgdefs.fields_of(msgtype, dialect) or ()
    return any(f.name == "header" and f.base == HEADER and not f.is_array for f in fields)


# ---------------------------------------------------------------------------------------------------------------
# Generated types


def ros_base(ctype: CType, package: str, dialect: str = ROS1) -> MsgField:
    """The message field a segment field of `ctype` becomes in a generated type (ROBIN's type table).

    ROS 1 keeps ROBIN's `byte` for BYTE (int8 in ROS 1); ROS 2's `byte` is an unsigned octet, so there BYTE
    becomes int8.
    """
    if isinstance(ctype, Array):
        element = ros_base(ctype.element, package, dialect)
        return MsgField("", element.base, ctype.count)
    if isinstance(ctype, String):
        return MsgField("", "string")
    if isinstance(ctype, Time):
        return MsgField("", "time")
    if isinstance(ctype, StructType):
        return MsgField("", f"{package}/msg/{camel(ctype.name)}")
    if dialect == ROS2 and ctype.prim is Prim.BYTE:
        return MsgField("", "int8")
    return MsgField("", _PRIM_ROS[ctype.prim])


_PRIM_ROS = {
    Prim.BOOL: "bool", Prim.BYTE: "byte", Prim.SINT: "int8", Prim.USINT: "uint8", Prim.INT: "int16",
    Prim.UINT: "uint16", Prim.DINT: "int32", Prim.UDINT: "uint32", Prim.LINT: "int64", Prim.ULINT: "uint64",
    Prim.REAL: "float32", Prim.LREAL: "float64", Prim.CHAR: "char",
}


def _generated(segment: Segment, package: str, dialect: str) -> tuple[Assignment, ...]:
    out = []
    for f in segment.fields:
        base = ros_base(f.type, package, dialect)
        out.append(Assignment((f.name,), f.name, None, MsgField(f.name, base.base, base.length)))
    return tuple(out)
