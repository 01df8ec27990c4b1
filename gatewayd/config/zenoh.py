"""The map's `zenoh:` section (placeholder until the zenoh issue lands: refused with a located error)."""

from __future__ import annotations

from gatewayd.config.reading import Report, value_of
from gatewayd.config.yamlmarks import MapNode
from gatewayd.model import ZenohSettings

ZENOH_KEYS = ("mode", "connect", "listen", "ros2", "fleet", "config")


def parse_zenoh(report: Report, top: MapNode) -> ZenohSettings | None:
    """The ZenohSettings of the map, None when it has no `zenoh:` section (zenoh is off by default)."""
    node = value_of(report, top, "zenoh", "")
    if node is None:
        return None
    report.error(node, "zenoh", "zenoh publishing is not supported yet")
    return None
