"""The device kinds built into gatewayd that a map names like a profile: `protocol: jbd|daly|frames` on a serial
bus, `profile: diff_drive|cia402_drive` on a canopen bus, `dbc:` on a can bus — for `gatewayctl profiles`.

Their keys are the parsers' own lists (config/serial_devices.py, protocols/cia402.py, protocols/dbc.py), so
the listing cannot drift from what a map may say. The segments a kind generates are shown by parsing a small
example device through the real loader: the names, directions, ROS types and fields are the ones a map with
those settings gets. `frames` and `dbc` devices take their segments from the map (and the DBC file), so they
have no example.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass

from gatewayd.config import loads, serial_devices
from gatewayd.model import Config, Device, Segment, type_name
from gatewayd.protocols import cia402, dbc


@dataclass(frozen=True, slots=True)
class BuiltinKind:
    """One built-in device kind: how a map selects it, on which bus kind, its keys, its documentation, and (for
    kinds whose segments the kind itself makes) an example device entry whose segments are listed."""

    name: str
    selector: str
    bus_kind: str
    description: str
    keys: tuple[str, ...]
    doc: str
    example: str | None = None
    segments_from: str | None = None  # where the segments come from when the kind does not make them


_SERIAL_BUS = "  uart: {kind: serial, device: /dev/ttyUSB0, baudrate: 9600}\n"
_CANOPEN_BUS = "  can0: {kind: canopen, interface: socketcan, channel: can0, bitrate: 500000}\n"

KINDS: tuple[BuiltinKind, ...] = (
    BuiltinKind("jbd", "protocol: jbd", "serial", "JBD/Xiaoxiang smart BMS over its UART protocol (requests 0x03, "
                "0x04), published as sensor_msgs/BatteryState", serial_devices.BMS_KEYS, "docs/devices/bms.md",
                example="{bus: uart, protocol: jbd, cells: 4, temperatures: 2}"),
    BuiltinKind("daly", "protocol: daly", "serial", "Daly smart BMS over its UART protocol (0x90-0x96), published as "
                "sensor_msgs/BatteryState", serial_devices.BMS_KEYS, "docs/devices/bms.md",
                example="{bus: uart, protocol: daly, cells: 4, temperatures: 2}"),
    BuiltinKind("frames", "protocol: frames", "serial", "a UART device that sends text or binary frames (NMEA-like "
                "records, fixed binary packets), fields taken by index, regex or offset", serial_devices.FRAMES_KEYS,
                "docs/devices/bms.md", segments_from="the map's `segments:` (fields from the frame)"),
    BuiltinKind("diff_drive", "profile: diff_drive", "canopen", "two CiA 402 drives as one differential drive "
                "(Twist or wheel speeds in, JointState out), deadman and quick stop", cia402.DIFF_KEYS,
                "docs/devices/canopen.md",
                example="{bus: can0, profile: diff_drive, drives: {left: {node: 2}, right: {node: 3, invert: true}}, "
                        "wheel_radius: 0.1, track_width: 0.5}"),
    BuiltinKind("cia402_drive", "profile: cia402_drive", "canopen", "one CiA 402 drive in profile velocity (or CSV) "
                "mode, deadman and quick stop", cia402.SINGLE_KEYS, "docs/devices/canopen.md",
                example="{bus: can0, profile: cia402_drive, node: 2}"),
    BuiltinKind("dbc", "dbc: FILE", "can", "raw CAN frames described by a DBC file (chargers, BMSs, sensors), "
                "signals as fields, commands sent cyclically", dbc.DEVICE_KEYS, "docs/devices/can_dbc.md",
                segments_from="the map's `segments:` (messages and signals of the DBC file)"),
)


def example_device(kind: BuiltinKind) -> Device | None:
    """The device a map with the kind's example entry gets (None for kinds without an example)."""
    if kind.example is None:
        return None
    bus = _SERIAL_BUS if kind.bus_kind == "serial" else _CANOPEN_BUS
    text = f"buses:\n{bus}devices:\n  drive: {kind.example}\n"
    config: Config = loads(text, f"<builtin {kind.name}>")
    return config.devices[0]


def describe_segment(segment: Segment, width: int = 110) -> list[str]:
    """A line for the segment (name, direction, ROS type), then its fields (name, type, unit) wrapped."""
    ros = f", ROS {segment.ros.type}" if segment.ros is not None and segment.ros.type else ""
    fields = ", ".join(f"{f.name} {type_name(f.type)}{' ' + f.unit if f.unit else ''}" for f in segment.fields)
    return [f"{segment.name} ({segment.direction.value}{ros})",
            *textwrap.wrap(fields, width, initial_indent="  ", subsequent_indent="  ")]


def kind_of(device: Device) -> BuiltinKind | None:
    """The built-in kind a device of a map is (None for register devices)."""
    name = device.protocol.kind if device.protocol is not None else None
    return next((k for k in KINDS if k.name == name), None)


def generated_comment(config: Config) -> str:
    """For `validate --expand`: what each built-in-kind device of the map generates, as YAML comments (a
    protocol device is written back as its keys; its segments are made from them when the map is read)."""
    lines: list[str] = []
    for device in config.devices:
        kind = kind_of(device)
        if kind is None or not device.segments:
            continue
        lines.append(f"# {device.name} ({kind.selector}) generates these segments (made from its keys when the map "
                     "is read; not read back from here):")
        for segment in device.segments:
            lines += [f"#   {line}" for line in describe_segment(segment)]
    return "\n".join(lines) + "\n" if lines else ""
