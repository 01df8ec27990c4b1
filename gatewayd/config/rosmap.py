"""A segment's `ros:` mapping: topic, message type, message-field → segment-field mapping and QoS, all checked.

    ros:
      topic: /battery/state                    # default: the segment's name (ROBIN's rule)
      type: sensor_msgs/BatteryState           # default: a message generated from the segment's struct
      fields: {voltage: volts, current: amps}  # message field path: segment field (linear.x, position[1])
      qos: {depth: 1, durability: transient_local, reliability: reliable}

The syntax is read here; what the names and types mean (does the message have that field, does a STRING fit a
float64) is `gatewayd.ros.mapping.check`'s job, against rosbags' real ROS 1 and ROS 2 definitions. That module
(and with it rosbags) is imported only when a map has a `ros:` key.
"""

from __future__ import annotations

import enum
import re

from gatewayd.config.reading import Report, check_keys, get_choice, get_int, get_map, get_str, join, value_of
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.model import Direction, Field, RosMapping, RosQos, Segment

ROS_KEYS = ("topic", "type", "fields", "qos")
QOS_KEYS = ("depth", "durability", "reliability")

# A ROS graph name both ROS 1 and ROS 2 accept: optional leading / or ~/, tokens of letters, digits and _, the
# first token starting with a letter, no token starting with a digit.
_TOPIC = re.compile(r"(?:/|~/)?[A-Za-z][A-Za-z0-9_]*(?:/[A-Za-z_][A-Za-z0-9_]*)*\Z")


class Durability(enum.Enum):
    """QoS durability: `transient_local` is a latched topic in ROS 1."""

    VOLATILE = "volatile"
    TRANSIENT_LOCAL = "transient_local"


class Reliability(enum.Enum):
    """QoS reliability (ROS 2; ROS 1 topics are always reliable TCP)."""

    RELIABLE = "reliable"
    BEST_EFFORT = "best_effort"


def parse_ros(report: Report, segment: MapNode, path: str, fields: tuple[Field, ...] | None) -> RosMapping | None:
    """The segment's RosMapping, None when it has no `ros:` (or a wrong one, recorded)."""
    node = get_map(report, segment, "ros", path)
    if node is None:
        return None
    rpath = join(path, "ros")
    check_keys(report, node, rpath, ROS_KEYS)
    topic = _topic(report, node, rpath)
    msgtype = get_str(report, node, "type", rpath)
    entries = _entries(report, node, rpath)
    qos = _qos(report, node, rpath)
    mapping = RosMapping(topic, msgtype, tuple((key.text, value) for key, value, _ in entries), qos)
    if msgtype is not None or entries:
        _check(report, node, rpath, mapping, entries, _segment(segment, path, fields))
    return mapping


def _topic(report: Report, node: MapNode, path: str) -> str | None:
    topic = get_str(report, node, "topic", path)
    at = value_of(report, node, "topic", path)
    if topic is None or at is None:
        return None
    if not _TOPIC.match(topic) or "__" in topic:
        report.error(at, join(path, "topic"), f"'{topic}' is not a ROS topic name",
                     "letters, digits and _ in /-separated names, each starting with a letter or _, the first "
                     "with a letter; no __")
        return None
    return topic


def _entries(report: Report, node: MapNode, path: str) -> list[tuple[ScalarNode, str, Node]]:
    """(message-field key node, segment field name, value node) of each `fields:` entry, in map order."""
    mapping = get_map(report, node, "fields", path)
    if mapping is None:
        return []
    fpath = join(path, "fields")
    if not mapping.entries:
        report.error(mapping, fpath, "fields: is empty", "map at least one field, or leave fields: out")
    out = []
    for entry in mapping.entries:
        name = get_str(report, mapping, entry.name, fpath, required=True)
        if name is not None:
            out.append((entry.key, name, entry.value))
    return out


def _qos(report: Report, node: MapNode, path: str) -> RosQos:
    qos = get_map(report, node, "qos", path)
    if qos is None:
        return RosQos()
    qpath = join(path, "qos")
    check_keys(report, qos, qpath, QOS_KEYS)
    default = RosQos()
    depth = get_int(report, qos, "depth", qpath, 1, 10000)
    durability = get_choice(report, qos, "durability", qpath, Durability)
    reliability = get_choice(report, qos, "reliability", qpath, Reliability)
    return RosQos(
        default.depth if depth is None else depth,
        default.durability if durability is None else durability.value,
        default.reliability if reliability is None else reliability.value,
    )


def _segment(node: MapNode, path: str, fields: tuple[Field, ...] | None) -> Segment | None:
    """The segment as far as the mapping checks need it (name, direction, fields); None if those are wrong."""
    entry = node.entry("direction")
    raw = entry.value.value if entry is not None and isinstance(entry.value, ScalarNode) else None
    direction = next((d for d in Direction if d.value == raw), None)
    if fields is None or direction is None:
        return None
    return Segment(path.rsplit(".", 1)[-1], direction, fields)


def _check(
    report: Report,
    node: MapNode,
    path: str,
    mapping: RosMapping,
    entries: list[tuple[ScalarNode, str, Node]],
    segment: Segment | None,
) -> None:
    from gatewayd.ros import mapping as ros  # imported here: maps without ros: never load it (or rosbags)

    if segment is None:  # the segment's own errors are reported already; the type can still be checked
        issues = ros.check_type(mapping.type) if mapping.type is not None else []
    else:
        issues = ros.check(segment, mapping)
    type_at = value_of(report, node, "type", path)
    fields_entry = node.entry("fields")
    for issue in issues:
        at: Node = node
        where = path
        if issue.entry is not None:
            key, _, value = entries[issue.entry]
            at = value if issue.at == "value" else key
            where = join(join(path, "fields"), key.text)
        elif issue.at == "type" and type_at is not None:
            at, where = type_at, join(path, "type")
        elif issue.at == "fields" and fields_entry is not None:
            at, where = fields_entry.key, join(path, "fields")
        report.record(at, where, issue.message, issue.hint, issue.warning)


def check_default_mapping(report: Report, at: Node, path: str, segment: Segment) -> None:
    """Check a mapping a driver's config module built itself (no YAML of its own): problems located at `at`.

    For segments such as the BMS's BatteryState or diff_drive's Twist, so a wrong default is a validate error
    at the device, not a codegen surprise.
    """
    if segment.ros is None:
        return
    from gatewayd.ros import mapping as ros

    for issue in ros.check(segment, segment.ros):
        where = join(path, "ros")
        if issue.entry is not None:
            where = join(join(where, "fields"), segment.ros.fields[issue.entry][0])
        report.record(at, where, f"segment {segment.name}: {issue.message}", issue.hint, issue.warning)
