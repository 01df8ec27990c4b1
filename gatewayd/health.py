"""The health segment: every device's and bus's state and counters in one to_ros segment laid out from the map.

The daemon writes it every `gateway.health.period` (gatewayd/runtime/health.py); the generated ROS 1 and ROS 2
nodes and the zenoh publisher turn it into one diagnostic_msgs/DiagnosticStatus per device (`gatewayd/<device>`)
and per bus (`gatewayd/bus/<bus>`) on /diagnostics (docs/ros.md says why a segment, not the control socket).

The map decides which devices and buses there are, so the layout is known when the nodes are generated: one
struct member per device (`device_<name>`) and per bus (`bus_<name>`; the prefixes keep a device and a bus of
the same name apart), each a struct type of its kind (`gatewayd_health_<kind>`). Every member of those structs
is either carried in the DiagnosticStatus itself (`level`, `message`) or shown as one key-value, keyed by its
member name (`left.emcy` inside a drive), spelled by its FORMATS entry. This module is the one definition of
those names, levels and spellings: the C++ the ROS 1 generator writes, the ROS 2 node, the zenoh publisher and
the tests all take them from here. Pure: no IO.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from gatewayd.model import (
    Bus,
    CanBus,
    CanopenBus,
    Config,
    CType,
    Device,
    Direction,
    Field,
    Member,
    ModbusRtuBus,
    ModbusRtuOverTcpBus,
    ModbusTcpBus,
    ModbusUdpBus,
    Prim,
    Quality,
    Scalar,
    Segment,
    SerialBus,
    String,
    StructType,
    Value,
)

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_OF_STATE = {Quality.GOOD: OK, Quality.NOT_YET: WARN, Quality.STALE: STALE, Quality.COMM_LOST: ERROR,
                  Quality.DEVICE_ERROR: ERROR}

DEVICE_PREFIX = "device_"
BUS_PREFIX = "bus_"

# Numbers the segment carries for words /diagnostics shows (an out-of-range number shows as UNKNOWN).
ENUMS: dict[str, tuple[str, ...]] = {
    "quality": tuple(q.name for q in Quality),
    "deadman": ("none", "unarmed", "armed", "fired"),  # runtime/commands.py Deadman, the most advanced of a device
    "link": ("unknown", "up", "down"),  # a bus not opened yet, open, failed
}
# How a member's value is spelled as a key-value: int, float (C's %g), bool, string, hex, or an ENUMS name.
FORMATS = {"state": "quality", "deadman": "deadman", "link": "link", "protection_bits": "hex", "fault": "hex"}
HIDDEN = frozenset({"level", "message", "hardware_id"})  # the DiagnosticStatus's own fields
TEXT = 100  # characters of a message or last error

_U8, _U16, _U64, _F32 = Scalar(Prim.USINT), Scalar(Prim.UINT), Scalar(Prim.ULINT), Scalar(Prim.REAL)
_BOOL = Scalar(Prim.BOOL)
_U64_MAX = (1 << 64) - 1
_F32_MAX = 3.4028234663852886e38


def _members(*specs: tuple[str, CType]) -> tuple[Member, ...]:
    return tuple(Member(name, ctype) for name, ctype in specs)


def _counters(*names: str) -> tuple[tuple[str, CType], ...]:
    return tuple((n, _U64) for n in names)


_DEVICE_HEAD = (("level", _U8), ("state", _U8), ("deadman", _U8), ("segments_failed", _U8),
                ("poll_ms", _F32), ("period_ms", _F32), ("latency_ms", _F32),
                *_counters("polls", "errors", "timeouts", "device_errors", "overruns", "commands", "clamped",
                           "refused", "reconnects", "deadman_firings"))
# The running map's hardware_id, not the one the node was generated from (a port may change, not the layout).
_DEVICE_TAIL = (("last_error", String(TEXT)), ("message", String(TEXT)), ("hardware_id", String(TEXT)))
_SERIAL_DEVICE = _counters("requests", "corrupt_replies", "bad_frames", "stray_frames")
_DEVICE_KINDS: dict[str, tuple[tuple[str, CType], ...]] = {
    "modbus": _counters("unit_timeouts", "unit_exceptions"),
    "bms": (*_SERIAL_DEVICE, ("protection_bits", _U16), ("protection", String(TEXT))),
    "frames": (*_SERIAL_DEVICE, *_counters("records", "records_refused")),
    "cia402": _counters("sdo_errors", "incomplete_sync_cycles"),
    "dbc": _counters("frames_received", "wrong_length", "undecodable", "sent", "send_errors"),
    "other": (),  # a plugin's kind (gatewayd.kinds): the counters every device has
}
DRIVE = StructType("gatewayd_health_drive", _members(
    ("node", _U8), ("alive", _BOOL), ("fault", _U16), *_counters("boots", "emcy", "bad_frames"),
    ("state", String(24))))

_BUS_HEAD = (("level", _U8), ("link", _U8), *_counters("connects", "reconnects", "failures"))
_BUS_KINDS: dict[str, tuple[tuple[str, CType], ...]] = {
    "modbus": (("utilisation", _F32), *_counters("transactions", "crc_errors", "frame_errors", "junk_bytes",
                                                 "late_replies", "timeouts", "exceptions")),
    "serial": (("utilisation", _F32), *_counters("rx_bytes", "tx_bytes", "opens"), ("last_error", String(TEXT))),
    "can": _counters("frames_in", "frames_out", "error_frames", "send_errors", "read_errors", "bad_lines",
                     "syncs_sent", "unknown_frames"),
    "other": (),  # a plugin's kind (gatewayd.kinds): the counters every bus has
}


@dataclass(frozen=True, slots=True)
class Entry:
    """One DiagnosticStatus: a device (or a bus, `bus`) of the map, its health struct's kind and hardware_id."""

    source: str  # the device's or the bus's name
    kind: str
    hardware_id: str
    bus: bool = False
    roles: tuple[str, ...] = ()  # a CiA 402 device's drives
    unit: int = 0  # a register device's unit id (its bus counts timeouts and exceptions per unit)
    char_time: float = 0.0  # a serial bus's seconds per character (for its utilisation)

    @property
    def name(self) -> str:
        """The DiagnosticStatus name: `gatewayd/<device>` or `gatewayd/bus/<bus>`."""
        return f"gatewayd/bus/{self.source}" if self.bus else f"gatewayd/{self.source}"

    @property
    def field(self) -> str:
        """The health segment's member holding this entry."""
        return f"{BUS_PREFIX if self.bus else DEVICE_PREFIX}{self.source}"

    def struct(self) -> StructType:
        """The struct type of this entry's member (one per kind, and per set of drives)."""
        if self.bus:
            return StructType(f"gatewayd_health_bus_{self.kind}", _members(
                *_BUS_HEAD, *_BUS_KINDS[self.kind], ("message", String(TEXT)), ("hardware_id", String(TEXT))))
        drives = tuple((role, DRIVE) for role in self.roles)
        suffix = "".join(f"_{role}" for role in self.roles)
        return StructType(f"gatewayd_health_{self.kind}{suffix}",
                          _members(*_DEVICE_HEAD, *_DEVICE_KINDS[self.kind], *drives, *_DEVICE_TAIL))


@dataclass(frozen=True, slots=True)
class HealthPlan:
    """The health segment of a map: its model Segment (a to_ros struct of one member per entry) and entries."""

    segment: Segment
    period: float
    entries: tuple[Entry, ...]


def plan_from(name: str, period: float, entries: Sequence[Entry]) -> HealthPlan:
    """The plan of these entries (the generated ROS 2 node rebuilds it from its bindings this way)."""
    fields = tuple(Field(e.field, e.struct()) for e in entries)
    return HealthPlan(Segment(name, Direction.TO_ROS, fields), period, tuple(entries))


def plan_of(config: Config) -> HealthPlan | None:
    """The map's health segment; None when `gateway.health` turns it off."""
    settings = config.gateway.health
    if settings.segment is None:
        return None
    entries = [_device_entry(config, d) for d in config.devices]
    used = {d.bus for d in config.devices}
    entries += [Entry(b.name, _bus_kind(b), where(b), bus=True,
                      char_time=b.char_time if isinstance(b, SerialBus) else 0.0)
                for b in config.buses if b.name in used]
    return plan_from(settings.segment, settings.period, entries)


def segment_names(config: Config) -> tuple[str, ...]:
    """The shm names the daemon creates beyond the map's segments (for `gatewayctl clean` and `doctor`)."""
    name = config.gateway.health.segment
    return () if name is None else (name,)


def where(bus: Bus) -> str:
    """A bus's port: host:port, the serial device, or interface:channel."""
    if isinstance(bus, ModbusRtuBus | SerialBus):
        return bus.device
    if isinstance(bus, CanopenBus | CanBus):
        return f"{bus.interface}:{bus.channel}"
    if isinstance(bus, ModbusTcpBus | ModbusRtuOverTcpBus | ModbusUdpBus):
        return f"{bus.host}:{bus.port}"
    return bus.kind  # a plugin's kind: its settings are its own


def _bus_kind(bus: Bus) -> str:
    if isinstance(bus, ModbusTcpBus | ModbusRtuBus | ModbusRtuOverTcpBus | ModbusUdpBus):
        return "modbus"
    if isinstance(bus, SerialBus):
        return "serial"
    return "can" if isinstance(bus, CanopenBus | CanBus) else "other"


def _device_entry(config: Config, device: Device) -> Entry:
    buses = {b.name: b for b in config.buses}
    bus = buses.get(device.bus)
    port = f"{bus.name} ({where(bus)})" if bus is not None else device.bus  # (a model built without its buses)
    kind = device.protocol.kind if device.protocol is not None else "modbus"
    if kind == "modbus":
        return Entry(device.name, kind, f"unit {device.unit_id} on {port}", unit=device.unit_id)
    if kind in ("diff_drive", "cia402_drive"):
        drives = _drives(device)
        nodes = ", ".join(f"{role} node {node}" for role, node in drives)
        return Entry(device.name, "cia402", f"{nodes} on {port}", roles=tuple(role for role, _ in drives))
    if kind in ("jbd", "daly"):
        return Entry(device.name, "bms", f"{kind} on {port}")
    if kind == "frames" or kind == "dbc":
        return Entry(device.name, kind, f"{kind} on {port}")
    return Entry(device.name, "other", f"{kind} on {port}")


def _drives(device: Device) -> list[tuple[str, int]]:
    """(role, node id) of a CiA 402 device's drives, from its DriveSettings (read by attribute: this module needs
    the model only, for the generated ROS 2 node that imports it)."""
    drives = getattr(device.protocol.settings if device.protocol is not None else None, "drives", ())
    return [(str(spec.role), int(spec.node)) for spec in drives]


# ---------------------------------------------------------------------------------------------------------------
# the daemon's status picture -> the segment's values


def values(plan: HealthPlan, status: Mapping[str, Any]) -> dict[str, Value]:
    """The health segment's values from Gateway.status(); whatever is missing or odd in it counts as zero."""
    devices = _map(status.get("devices"))
    buses = _map(status.get("buses"))
    uptime = _number(status.get("uptime_s"))
    out: dict[str, Value] = {}
    for e in plan.entries:
        if e.bus:
            out[e.field] = _bus_values(e, _map(buses.get(e.source)), uptime)
        else:
            d = _map(devices.get(e.source))
            out[e.field] = _device_values(e, d, _map(_map(buses.get(str(d.get("bus", "")))).get("traffic")))
    return out


def _device_values(e: Entry, d: Mapping[str, Any], traffic: Mapping[str, Any]) -> dict[str, Value]:
    state = _quality(d.get("state"))
    segments = _map(d.get("segments"))
    failed = [(n, _map(s).get("error")) for n, s in segments.items() if _map(s).get("error")]
    deadmen = [_map(s).get("deadman") for s in segments.values()]
    deadman = max((ENUMS["deadman"].index(x) for x in deadmen if x in ENUMS["deadman"]), default=0)
    last_error = _text(d.get("last_error"))
    level = LEVEL_OF_STATE[state]
    message = state.name
    if state is not Quality.GOOD and last_error:
        message += f": {last_error}"
    if failed:
        level = max(level, WARN)
        message += f"; {len(failed)} segment(s) failed: {failed[0][0]}: {_text(failed[0][1])}"
    if deadman == ENUMS["deadman"].index("fired"):
        message += "; deadman fired, safe values held"
    v: dict[str, Value] = {"level": level, "state": int(state), "deadman": deadman, "hardware_id": _text(e.hardware_id),
                           "segments_failed": min(len(failed), 255), "last_error": last_error,
                           "message": _text(message)}
    for name in ("poll_ms", "period_ms", "latency_ms"):
        v[name] = _real(d.get(name))
    driver = _map(d.get("driver"))
    v["unit_timeouts"] = _count(_map(traffic.get("timeouts")).get(str(e.unit)))
    v["unit_exceptions"] = _count(_map(traffic.get("exceptions")).get(str(e.unit)))
    v["frames_received"] = min(sum(_count(n) for n in _map(driver.get("received")).values()), _U64_MAX)
    protection = driver.get("protection")
    v["protection"] = _text(", ".join(map(str, protection)) if isinstance(protection, list) else "")
    v["protection_bits"] = _count(driver.get("protection_bits")) & 0xFFFF
    drives = _map(driver.get("drives"))
    for role in e.roles:
        v[role] = _drive(_map(drives.get(role)))
    return _fill(e.struct(), v, {**driver, **d})


def _drive(d: Mapping[str, Any]) -> dict[str, Value]:
    return {"node": _count(d.get("node")) & 0xFF, "alive": d.get("alive") is True,
            "fault": _count(d.get("fault")) & 0xFFFF, "boots": _count(d.get("boots")),
            "emcy": _count(d.get("emcy")), "bad_frames": _count(d.get("bad_frames")),
            "state": _text(d.get("state"), 24)}


def _bus_values(e: Entry, b: Mapping[str, Any], uptime: float) -> dict[str, Value]:
    traffic = _map(b.get("traffic"))
    if not b:
        link, level, message = 0, WARN, "not opened yet"
    elif b.get("up") is True:
        link, level, message = 1, OK, "up"
    else:
        link, level, message = 2, ERROR, "down"
        if traffic.get("last_error"):
            message += f": {_text(traffic.get('last_error'))}"
    v: dict[str, Value] = {"level": level, "link": link, "message": _text(message), "hardware_id": _text(e.hardware_id),
                           "last_error": _text(traffic.get("last_error")),
                           "timeouts": _total(traffic.get("timeouts")), "exceptions": _total(traffic.get("exceptions"))}
    if e.kind == "serial":  # bytes on the busier wire over the time since start: the UART's utilisation
        wire = max(_count(traffic.get("rx_bytes")), _count(traffic.get("tx_bytes")))
        v["utilisation"] = min(1.0, wire * e.char_time / uptime) if uptime > 0 else 0.0
    else:
        v["utilisation"] = _real(traffic.get("utilisation"))
    return _fill(e.struct(), v, {**traffic, **b})


def _fill(struct: StructType, known: dict[str, Value], counters: Mapping[str, Any]) -> dict[str, Value]:
    """Every member of `struct`: from `known`, else a counter of that name (zero when absent or odd)."""
    out: dict[str, Value] = {}
    for m in struct.members:
        out[m.name] = known[m.name] if m.name in known else _count(counters.get(m.name))
    return out


def _total(per_unit: object) -> int:
    """The sum of a per-unit counter table (saturating)."""
    return min(sum(_count(n) for n in _map(per_unit).values()), _U64_MAX)


def _map(x: object) -> Mapping[str, Any]:
    return x if isinstance(x, Mapping) else {}


def _quality(x: object) -> Quality:
    return Quality[x] if isinstance(x, str) and x in Quality.__members__ else Quality.NOT_YET


def _count(x: object) -> int:
    """A counter: a non-negative int that fits 64 bits (saturating), else 0."""
    if isinstance(x, bool) or not isinstance(x, int):
        return 0
    return min(max(x, 0), _U64_MAX)


def _number(x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return 0.0
    return float(x) if math.isfinite(x) else 0.0


def _real(x: object) -> float:
    """A REAL: NaN and infinities kept, a number beyond float32 as an infinity, anything else 0."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return 0.0
    v = float(x)
    return math.copysign(math.inf, v) if math.isfinite(v) and abs(v) > _F32_MAX else v


def _text(x: object, length: int = TEXT) -> str:
    """Printable ASCII (anything else as ?), cut to `length`: what a C char array and a ROS string both hold."""
    if x is None:
        return ""
    return "".join(c if " " <= c <= "~" else "?" for c in str(x)[:length])


# ---------------------------------------------------------------------------------------------------------------
# the segment's values -> DiagnosticStatus records


def leaves(struct: StructType, prefix: str = "") -> Iterator[tuple[str, CType, str]]:
    """(key, type, format) of every key-value member of a health struct, in member order (nested drives as
    `left.emcy`); the C++ generator walks the same list."""
    for m in struct.members:
        if isinstance(m.type, StructType):
            yield from leaves(m.type, f"{prefix}{m.name}.")
        elif m.name not in HIDDEN or prefix:
            yield f"{prefix}{m.name}", m.type, format_of(m.name, m.type)


def format_of(name: str, ctype: CType) -> str:
    """How a member is spelled as a key-value (see FORMATS)."""
    if name in FORMATS and isinstance(ctype, Scalar):  # a drive's `state` is its CiA 402 state's name
        return FORMATS[name]
    if isinstance(ctype, String):
        return "string"
    assert isinstance(ctype, Scalar)
    if ctype.prim is Prim.BOOL:
        return "bool"
    return "float" if ctype.prim.is_float else "int"


def spell(value: Value, fmt: str) -> str:
    """A member's value as its key-value text, exactly as the generated C++ spells it."""
    if fmt == "string":
        return str(value)
    if fmt == "bool":
        return "true" if value else "false"
    if fmt == "float":
        assert isinstance(value, int | float)
        return f"{float(value):g}"
    assert isinstance(value, int)
    if fmt == "hex":
        return f"0x{value:04x}"
    if fmt in ENUMS:
        names = ENUMS[fmt]
        return names[value] if 0 <= value < len(names) else "UNKNOWN"
    return str(value)


def silent_after(plan: HealthPlan) -> float:
    """Seconds without a write after which the daemon counts as gone (it writes every period)."""
    return round(3 * plan.period + 1.0, 6)


def problem_of(quality: Quality, written: bool, silent_s: float, limit: float) -> str | None:
    """Why a health picture is not current (None: it is), as the generated ROS 1 node also says it: none written
    yet, the daemon stopped (COMM_LOST at its stop), or silent for longer than `limit` seconds."""
    if not written:
        return "no health picture from gatewayd yet"
    if quality is Quality.COMM_LOST:
        return "gatewayd stopped"
    if silent_s > limit:
        return f"gatewayd silent for {silent_s:.1f} s"
    return None


def _get(values: Mapping[str, Value], key: str) -> Value:
    value: Value = values
    for part in key.split("."):
        assert isinstance(value, Mapping)
        value = value[part]
    return value


def diagnostics(plan: HealthPlan, values: Mapping[str, Value] | None, problem: str | None = None,
                octet: Callable[[int], object] = int) -> list[dict[str, Any]]:
    """One DiagnosticStatus dict (gatewayd.ros.convert's shape) per entry. `values` None: the segment could not
    be read; `problem` (a daemon gone silent, no sample yet): every entry STALE with it as the message, the
    last values kept."""
    out = []
    for e in plan.entries:
        mine = values.get(e.field) if values is not None else None
        if not isinstance(mine, Mapping):
            out.append(_status(e, STALE, problem or "no health sample", [], octet))
            continue
        level = int(mine["level"]) if isinstance(mine["level"], int) else STALE
        message = str(mine["message"])
        if problem:
            level, message = STALE, problem
        kvs = [{"key": key, "value": spell(_get(mine, key), fmt)} for key, _, fmt in leaves(e.struct())]
        out.append(_status(e, min(level, STALE), message, kvs, octet, str(mine.get("hardware_id") or "")))
    return out


def _status(e: Entry, level: int, message: str, kvs: list[dict[str, str]], octet: Callable[[int], object],
            hardware_id: str = "") -> dict[str, Any]:
    """A DiagnosticStatus dict; the hardware_id the daemon wrote, else the plan's (no picture)."""
    return {"level": octet(level), "name": e.name, "message": message, "hardware_id": hardware_id or e.hardware_id,
            "values": kvs}


__all__ = ["DRIVE", "ENUMS", "ERROR", "FORMATS", "HIDDEN", "OK", "STALE", "WARN", "Entry", "HealthPlan",
           "diagnostics", "format_of", "leaves", "plan_from", "plan_of", "problem_of", "segment_names", "silent_after",
           "spell", "values", "where"]
