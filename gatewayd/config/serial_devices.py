"""Devices on `kind: serial` buses (placeholder until the serial-device issue lands)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import MapNode
from gatewayd.model import Device

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context


def parse_serial_device(
    report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
) -> Device | None:
    """Not yet: every serial device is refused with a located error."""
    report.error(node, path, "devices on serial buses are not supported yet")
    return None
