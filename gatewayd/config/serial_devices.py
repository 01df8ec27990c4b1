"""Devices on `kind: serial` buses: the common keys (bus, protocol, poll, timeout), then the protocol's own
module — gatewayd/protocols/bms.py for a JBD or Daly BMS, gatewayd/protocols/frames.py for a device printing
text or binary records — parses the rest into its typed settings and segments (docs/devices/bms.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from gatewayd.config.durations import duration
from gatewayd.config.reading import Report, check_keys, describe, get_duration, get_str, join, value_of
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import Device, DeviceProtocol
from gatewayd.protocols import bms, frames

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

PROTOCOLS = (*bms.PROTOCOLS, "frames")
BMS_KEYS = bms.KEYS
FRAMES_KEYS = frames.KEYS
DEFAULT_POLL = 1.0
_ELSEWHERE = {k: f"'{k}' applies to jbd and daly devices" for k in BMS_KEYS if k not in FRAMES_KEYS}
_NOT_BMS = {k: f"'{k}' applies to frames devices" for k in FRAMES_KEYS if k not in BMS_KEYS}


def parse_serial_device(
    report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
) -> Device | None:
    """The Device of a map entry on a serial bus, or None when it is wrong (every mistake recorded)."""
    at = value_of(report, node, "protocol", path, required=True)
    protocol = _protocol(report, at, path)
    if protocol is None:
        check_keys(report, node, path, (*BMS_KEYS, *FRAMES_KEYS))
        return None
    if protocol == "frames":
        check_keys(report, node, path, FRAMES_KEYS, _ELSEWHERE)
    else:
        check_keys(report, node, path, BMS_KEYS, _NOT_BMS)
    bus = get_str(report, node, "bus", path, required=True)
    poll = get_duration(report, node, "poll", path) or DEFAULT_POLL
    timeout = get_duration(report, node, "timeout", path)
    built: tuple[Any, Any] | None
    if protocol == "frames":
        built = frames.parse_frames(report, node, path, context)
    else:
        built = bms.parse_bms(report, node, path, protocol, context)
    if built is None or bus is None:
        return None
    segments, settings = built
    return Device(name, bus, 1, poll, segments, timeout=timeout, protocol=DeviceProtocol(protocol, settings))


def _protocol(report: Report, at: Node | None, path: str) -> str | None:
    if at is None:
        return None
    where = join(path, "protocol")
    if not (isinstance(at, ScalarNode) and isinstance(at.value, str)):
        report.error(at, where, f"expected one of {', '.join(PROTOCOLS)}, got {describe(at)}")
        return None
    if at.value not in PROTOCOLS:
        report.error(at, where, f"protocol '{at.value}' is not one of {', '.join(PROTOCOLS)}",
                     did_you_mean(at.value, PROTOCOLS))
        return None
    return at.value


def render_device(device: Device) -> dict[str, Any]:
    """A serial device as map keys that parse back to an equal Device (paths already absolute)."""
    assert device.protocol is not None
    settings = device.protocol.settings
    out: dict[str, Any] = {"bus": device.bus, "protocol": device.protocol.kind, "poll": duration(device.poll)}
    if device.timeout is not None:
        out["timeout"] = duration(device.timeout)
    if isinstance(settings, bms.BmsSettings):
        out.update(bms.render_bms(device, settings))
    elif isinstance(settings, frames.FramesSettings):
        out.update(frames.render_frames(device, settings))
    else:
        raise ValueError(f"device {device.name}: no settings of a serial protocol")
    return out
