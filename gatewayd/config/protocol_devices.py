"""Devices on buses that are not register buses: a serial BMS, CANopen drives, raw CAN with a DBC file.

Each such bus kind has its own config module, which knows its protocol's keys and builds the device's segments
(the BMS state segment from `cells:`, the diff-drive segments from the drives, DBC messages into fields). This
module only routes a device to the module of its bus's kind; they share one signature and the `Context`.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
    if kind == "serial":
        from gatewayd.config import serial_devices

        return serial_devices.parse_serial_device
    if kind in ("canopen", "can"):
        from gatewayd.config import can_devices

        return can_devices.parse_can_device
    return None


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


def render_device(device: Device) -> dict[str, Any]:
    """A non-register device written back as map YAML (`gatewayctl validate --expand`), by its protocol's module.

    The module that parses a protocol offers `render_device(device) -> dict`. Such a device cannot be written
    as explicit register segments (its fields have no registers), so a protocol without one is refused."""
    kind = device.protocol.kind if device.protocol is not None else ""
    module_name = _RENDERERS.get(kind)
    if module_name is None:
        raise ValueError(f"device {device.name}: writing back a {kind!r} device is not supported")
    module = importlib.import_module(module_name)
    render: Callable[[Device], dict[str, Any]] = module.render_device
    return render(device)


# protocol kind -> the config module that writes such a device back
_RENDERERS = {
    "dbc": "gatewayd.protocols.dbc",
    "jbd": "gatewayd.config.serial_devices",
    "daly": "gatewayd.config.serial_devices",
    "frames": "gatewayd.config.serial_devices",
    "diff_drive": "gatewayd.config.can_devices",
    "cia402_drive": "gatewayd.config.can_devices",
}
