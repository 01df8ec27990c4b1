"""The typed settings of a CiA 402 device (diff_drive or cia402_drive), from its DeviceProtocol options.

`gatewayd/config/can_devices.py` checks every option and writes them as plain values; this module turns them
into frozen objects once, when the driver is made. The option names and defaults are documented in
docs/devices/canopen.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from gatewayd.model import Device, Value

SHIPPED_EDS = Path(__file__).resolve().parent.parent / "data" / "drives" / "servo.eds"


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """One drive of the device: its role (`left`, `right`, or `drive`), node id, EDS file and direction."""

    role: str
    node: int
    eds: Path
    invert: bool = False


@dataclass(frozen=True, slots=True)
class SdoPoll:
    """A slow value read by SDO every poll: field point key `sdo.<name>`, value = raw * scale."""

    name: str
    role: str
    index: int
    subindex: int
    scale: float = 1.0


@dataclass(frozen=True, slots=True)
class DriveSettings:
    """Everything the CiA 402 driver needs beyond the bus: drives, mechanics, PDO timing, heartbeats."""

    kind: str
    drives: tuple[NodeSpec, ...]
    gear_ratio: float = 1.0
    encoder_cpr: int = 4096
    mode: int = 3
    wheel_radius: float = 0.1
    track_width: float = 0.5
    command: str = "twist"  # diff_drive: twist (linear/angular) or wheels (left/right)
    max_wheel_speed: float | None = None
    heartbeat: float = 0.1  # each drive's own heartbeat period (0x1017)
    heartbeat_timeout: float = 0.35  # gatewayd's loss time for a drive's heartbeat
    consumer_timeout: float = 0.5  # each drive's loss time for gatewayd's heartbeat (0x1016)
    event_timer: float = 0.02  # TPDO event timer without SYNC (0x1800.5)
    inhibit: float = 0.001  # TPDO inhibit time (0x1800.3)
    boot_timeout: float = 2.0
    sdo: tuple[SdoPoll, ...] = ()

    @classmethod
    def of(cls, device: Device) -> DriveSettings:
        """The settings of a device whose protocol kind is diff_drive or cia402_drive."""
        protocol = device.protocol
        if protocol is None:
            raise ValueError(f"device {device.name} has no protocol settings")
        opts = dict(protocol.options)
        defaults = cls(protocol.kind, ())
        return cls(
            kind=protocol.kind,
            drives=tuple(_node(role, spec) for role, spec in _mapping(opts.get("drives")).items()),
            gear_ratio=_float(opts, "gear_ratio", defaults.gear_ratio),
            encoder_cpr=int(_float(opts, "encoder_cpr", defaults.encoder_cpr)),
            mode=int(_float(opts, "mode", defaults.mode)),
            wheel_radius=_float(opts, "wheel_radius", defaults.wheel_radius),
            track_width=_float(opts, "track_width", defaults.track_width),
            command=str(opts.get("command", defaults.command)),
            max_wheel_speed=_float(opts, "max_wheel_speed", None) if "max_wheel_speed" in opts else None,
            heartbeat=_float(opts, "heartbeat", defaults.heartbeat),
            heartbeat_timeout=_float(opts, "heartbeat_timeout", defaults.heartbeat_timeout),
            consumer_timeout=_float(opts, "consumer_timeout", defaults.consumer_timeout),
            event_timer=_float(opts, "event_timer", defaults.event_timer),
            inhibit=_float(opts, "inhibit", defaults.inhibit),
            boot_timeout=_float(opts, "boot_timeout", defaults.boot_timeout),
            sdo=tuple(_sdo(name, spec) for name, spec in _mapping(opts.get("sdo")).items()),
        )


def _mapping(value: Value | None) -> Mapping[str, Value]:
    return value if isinstance(value, Mapping) else {}


def _float(opts: Mapping[str, Value], key: str, default: float | None) -> float:
    value = opts.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"option {key} must be a number")
    return float(value)


def _node(role: str, spec: Value) -> NodeSpec:
    fields = _mapping(spec)
    eds = fields.get("eds")
    node = fields.get("node")
    if not isinstance(node, int):
        raise ValueError(f"drive {role} has no node id")
    return NodeSpec(role, node, Path(eds) if isinstance(eds, str) and eds else SHIPPED_EDS,
                    bool(fields.get("invert", False)))


def _sdo(name: str, spec: Value) -> SdoPoll:
    fields = _mapping(spec)
    index, subindex, scale = fields.get("index"), fields.get("subindex", 0), fields.get("scale", 1.0)
    if not isinstance(index, int) or not isinstance(subindex, int) or not isinstance(scale, int | float):
        raise ValueError(f"sdo field {name} needs an integer index and subindex")
    return SdoPoll(name, str(fields.get("drive", "")), index, subindex, float(scale))
