"""Devices on buses that are not register buses: a serial BMS, CANopen drives, raw CAN with a DBC file, a
plugin's devices.

Each such bus kind names the parser of its devices in the table of kinds (gatewayd/protocols), which knows its
protocol's keys and builds the device's typed settings and segments (the BMS state segment from `cells:`, the
diff-drive segments from the drives, DBC messages into fields). This module only routes a device to the parser
of its bus's kind; they share one signature and the `Context`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from gatewayd import protocols
from gatewayd.config.checks import Sites
from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.model import Bus, Device, StructType


@dataclass(frozen=True, slots=True)
class Context:
    """What a protocol device parser needs beyond its own node: the map's directory (relative paths in the map
    are relative to it), the declared struct types, the cross-device sites, the kind of every bus, and the
    valid buses themselves (a device's settings may depend on its bus's, e.g. CSV mode on SYNC)."""

    base: Path
    structs: Mapping[str, StructType]
    sites: Sites
    bus_kinds: Mapping[str, str | None]
    buses: Mapping[str, Bus] = dataclasses.field(default_factory=dict)  # the valid buses, by name


Parser = Callable[[Report, str, MapNode, str, str, Context], "Device | None"]


def bus_kind_of(node: Node, bus_kinds: Mapping[str, str | None]) -> str | None:
    """The kind of the bus a device mapping names (None when it names none or an unknown one)."""
    if not isinstance(node, MapNode):
        return None
    entry = node.entry("bus")
    if entry is None or not isinstance(entry.value, ScalarNode) or not isinstance(entry.value.value, str):
        return None
    return bus_kinds.get(entry.value.value)


def _parser(kind: str) -> Parser | None:
    found = protocols.kind(kind)
    return None if found is None or found.parse_device is None else cast(Parser, protocols.resolve(found.parse_device))


def parse_protocol_device(
    report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
) -> Device | None:
    """The Device of a map entry on a bus of `kind` (serial, canopen, can), or None when it is wrong."""
    parser = _parser(kind)
    if parser is None:
        report.error(node, path, f"devices on {kind} buses are not supported")
        return None
    # The ROS mappings these modules build themselves (BMS -> BatteryState, wheels -> JointState/Twist) are
    # checked against rosbags' definitions by tests/test_protocol_ros_defaults.py, not at every load: that would
    # import rosbags into the daemon for a check whose outcome does not depend on the map.
    return parser(report, name, node, path, kind, context)
