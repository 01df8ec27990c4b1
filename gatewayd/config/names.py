"""Which names the map may give buses, devices, segments, fields and types (they all end up in C)."""

from __future__ import annotations

import re

from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import ScalarNode
from gatewayd.model import C_KEYWORDS

# Segment names become the shm object name, the semaphore name (sem.<name>), the C struct name and the ROS
# topic name; the sidecar is <name>.meta. 200 characters leave room for "sem." and ".meta" under NAME_MAX.
IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,199}")

_WHY = {
    "segment": "segment names become shm, semaphore, C struct and ROS topic names",
    "device": "device names appear in generated C and in gatewayctl commands",
    "bus": "bus names appear in generated C and in gatewayctl commands",
    "field": "field names become C struct members and ROS message fields",
    "member": "member names become C struct members and ROS message fields",
    "type": "type names become C struct names and ROS message names",
    "parameter": "parameter names are keys of the devices that use the profile",
}


def check_name(report: Report, key: ScalarNode, path: str, what: str) -> bool:
    """True if `key` may name a `what` (segment, device, bus, field, member, type, parameter); else records why
    not."""
    name = key.text
    rule = "letters, digits and _, not starting with a digit, at most 200 characters"
    if IDENTIFIER.fullmatch(name) is None:
        report.error(key, path, f"{what} name '{name}' is not a C identifier", f"{_WHY[what]}: {rule}")
        return False
    if name in C_KEYWORDS:
        report.error(key, path, f"{what} name '{name}' is a C or C++ keyword", _WHY[what])
        return False
    if what == "segment" and not name[0].isalpha():
        report.warn(key, path, f"segment name '{name}' does not start with a letter", "ROS 1 topic names must")
    return True
