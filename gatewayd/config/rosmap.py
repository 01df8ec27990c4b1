"""A segment's `ros:` mapping: topic, message type, field mapping and QoS (placeholder: topic and type only)."""

from __future__ import annotations

from gatewayd.config.reading import Report, check_keys, get_map, get_str
from gatewayd.config.yamlmarks import MapNode
from gatewayd.model import Field, RosMapping

ROS_KEYS = ("topic", "type", "fields", "qos")


def parse_ros(report: Report, segment: MapNode, path: str, fields: tuple[Field, ...] | None) -> RosMapping | None:
    """The segment's RosMapping, None when it has no `ros:` (or a wrong one, recorded)."""
    node = get_map(report, segment, "ros", path)
    if node is None:
        return None
    path = f"{path}.ros"
    check_keys(report, node, path, ROS_KEYS)
    return RosMapping(get_str(report, node, "topic", path), get_str(report, node, "type", path))
