"""A device and its segments: bus reference, unit id, poll period, and the direction rules of segments."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

from gatewayd.config.buses import SERIAL_KINDS
from gatewayd.config.checks import Sites, parse_segments
from gatewayd.config.fields import parse_field
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_bool,
    get_choice,
    get_duration,
    get_int,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.rosmap import parse_ros
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import Device, Direction, Field, Segment, StructType, WriteFc

DEVICE_KEYS = ("bus", "unit_id", "poll", "write_fc", "max_gap", "timeout", "segments")
SETTING_KEYS = ("poll", "write_fc", "max_gap", "timeout")  # what a profile may give defaults for
PROFILE_ONLY = {
    key: f"'{key}' applies to devices with a profile: (docs/profiles.md)" for key in ("base", "prefix", "overrides")
}
SEGMENT_KEYS = ("direction", "fields", "deadman", "stale_after", "ros", "remote_write")
FAST_POLL = 0.010
DEFAULT_POLL = 1.0
DEFAULT_UNIT_ID = 1
DEFAULT_MAX_GAP = 8
MAX_SERIAL_UNIT = 247

ONLY_TO_DEVICE = {
    "deadman": "'deadman' guards commands, so it applies to to_device segments only",
    "remote_write": "'remote_write' lets the network write commands, so it applies to to_device segments only",
}
ONLY_TO_ROS = {
    "stale_after": "'stale_after' ages samples read from the device, so it applies to to_ros segments only"
}

UNGUARDED = (
    "an unmodified ROBIN writer never advances the writer sequence, so for such a writer "
    "the deadman never arms and its commands pass unguarded"
)
WRITERS = "gatewayctl write and writers built for gatewayd advance it"

# (field path, its `to:` node, the field) for each field that writes
Writes = list[tuple[str, Node, Field]]


@dataclass(frozen=True, slots=True)
class Settings:
    """A device's link and timing settings, whether written in the map or defaulted by a profile."""

    bus: str | None
    unit_id: int
    poll: float
    write_fc: WriteFc
    max_gap: int
    timeout: float | None

    def device(self, name: str, segments: tuple[Segment, ...]) -> Device | None:
        """The Device with these settings, or None when the bus is unknown."""
        if self.bus is None:
            return None
        return Device(name, self.bus, self.unit_id, self.poll, segments, self.write_fc, self.max_gap, self.timeout)


def parse_device(
    report: Report,
    name: str,
    node: Node,
    path: str,
    bus_kinds: Mapping[str, str | None],
    structs: Mapping[str, StructType],
    sites: Sites,
) -> Device | None:
    """The Device, or None when it is wrong; records its segment names and writes in `sites`."""
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    check_keys(report, mapping, path, DEVICE_KEYS, PROFILE_ONLY)
    settings = parse_settings(report, mapping, path, bus_kinds)
    segments = _segments(report, mapping, path, structs, sites, (settings.bus, settings.unit_id))
    if segments is None or not check_unit(report, mapping, path, bus_kinds, settings, segments):
        return None
    return settings.device(name, segments)


def parse_settings(report: Report, mapping: MapNode, path: str, bus_kinds: Mapping[str, str | None]) -> Settings:
    """Bus, unit id, poll, write_fc, max_gap and timeout of a device mapping (defaults where absent)."""
    bus = _bus_name(report, mapping, path, bus_kinds)
    unit_id = get_int(report, mapping, "unit_id", path, 0, 255)
    poll = get_duration(report, mapping, "poll", path) or DEFAULT_POLL
    poll_node = value_of(report, mapping, "poll", path)
    if poll < FAST_POLL and isinstance(poll_node, ScalarNode):
        report.warn(
            poll_node,
            join(path, "poll"),
            f"poll {poll_node.text} is faster than 10ms",
            "few devices and links keep up; the achieved period will be longer",
        )
    write_fc = get_choice(report, mapping, "write_fc", path, WriteFc) or WriteFc.AUTO
    max_gap = get_int(report, mapping, "max_gap", path, 0, 65535)
    timeout = get_duration(report, mapping, "timeout", path)
    return Settings(
        bus,
        DEFAULT_UNIT_ID if unit_id is None else unit_id,
        poll,
        write_fc,
        DEFAULT_MAX_GAP if max_gap is None else max_gap,
        timeout,
    )


def check_unit(
    report: Report,
    mapping: MapNode,
    path: str,
    bus_kinds: Mapping[str, str | None],
    settings: Settings,
    segments: tuple[Segment, ...],
) -> bool:
    """Serial lines address units 1..247, and 0 broadcasts: no reply comes, so it suits commands only."""
    kind = bus_kinds.get(settings.bus) if settings.bus is not None else None
    at = value_of(report, mapping, "unit_id", path)
    if kind not in SERIAL_KINDS or at is None:
        return True
    where = join(path, "unit_id")
    if settings.unit_id > MAX_SERIAL_UNIT:
        report.error(
            at,
            where,
            f"unit_id {settings.unit_id} is out of range 1..{MAX_SERIAL_UNIT} on {kind} bus '{settings.bus}'",
            "a serial line addresses units 1..247 (248..255 are reserved); 0 broadcasts commands",
        )
        return False
    read = next((s for s in segments if s.direction is Direction.TO_ROS), None)
    if settings.unit_id == 0 and read is not None:
        report.error(
            at,
            where,
            f"unit_id 0 is the broadcast address: no device answers it, so to_ros segment '{read.name}' "
            "can never be read",
            "broadcast suits devices with only to_device segments; give this device its own unit id 1..247",
        )
        return False
    return True


def _bus_name(report: Report, mapping: MapNode, path: str, bus_kinds: Collection[str]) -> str | None:
    bus = get_str(report, mapping, "bus", path, required=True)
    if bus is None or bus in bus_kinds:
        return bus
    at = value_of(report, mapping, "bus", path) or mapping
    hint = did_you_mean(bus, bus_kinds) or (
        f"buses: {', '.join(sorted(bus_kinds))}" if bus_kinds else "declare it under buses:"
    )
    report.error(at, join(path, "bus"), f"unknown bus '{bus}'", hint)
    return None


def _segments(
    report: Report,
    mapping: MapNode,
    path: str,
    structs: Mapping[str, StructType],
    sites: Sites,
    unit: tuple[str | None, int],
) -> tuple[Segment, ...] | None:
    node = get_map(report, mapping, "segments", path, required=True)
    if node is None:
        return None
    bus, unit_id = unit

    def one(name: str, value: Node, sub: str) -> Segment | None:
        writes: Writes = []
        segment = parse_segment(report, name, value, sub, structs, writes)
        for field_path, at, written in writes:
            if bus is not None:
                sites.add_write(bus, unit_id, written, at, join(field_path, "to"))
        return segment

    segments, ok = parse_segments(report, node, join(path, "segments"), sites, one)
    return segments if ok and segments else None


def parse_segment(
    report: Report, name: str, node: Node, path: str, structs: Mapping[str, StructType], writes: Writes
) -> Segment | None:
    """The Segment, or None when it is wrong; appends each field that writes to `writes`."""
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    direction = get_choice(report, mapping, "direction", path, Direction, required=True)
    elsewhere = {Direction.TO_ROS: ONLY_TO_DEVICE, Direction.TO_DEVICE: ONLY_TO_ROS, None: {}}[direction]
    check_keys(report, mapping, path, [k for k in SEGMENT_KEYS if k not in elsewhere], elsewhere)
    deadman = None if direction is Direction.TO_ROS else get_duration(report, mapping, "deadman", path)
    stale_after = None if direction is Direction.TO_DEVICE else get_duration(report, mapping, "stale_after", path)
    fields = _fields(report, mapping, path, direction, structs, writes)
    if direction is Direction.TO_DEVICE and fields is not None:
        _command_warnings(report, mapping, path, deadman, fields)
    ros = parse_ros(report, mapping, path, fields)
    remote_write = direction is Direction.TO_DEVICE and bool(get_bool(report, mapping, "remote_write", path))
    if direction is None or fields is None:
        return None
    return Segment(name, direction, fields, deadman, stale_after, ros, remote_write=remote_write)


def _fields(
    report: Report,
    mapping: MapNode,
    path: str,
    direction: Direction | None,
    structs: Mapping[str, StructType],
    writes: Writes,
) -> tuple[Field, ...] | None:
    node = get_map(report, mapping, "fields", path, required=True)
    if node is None:
        return None
    fpath = join(path, "fields")
    if not node.entries:
        report.error(node, fpath, "a segment needs at least one field")
        return None
    fields: list[Field] = []
    ok = True
    for entry in node.entries:
        sub = join(fpath, entry.name)
        named = check_name(report, entry.key, sub, "field")
        parsed = parse_field(report, entry.name, entry.value, sub, direction, structs)
        ok = ok and named and parsed is not None
        if parsed is not None and parsed.target is not None and isinstance(entry.value, MapNode):
            to_entry = entry.value.entry("to")
            writes.append((sub, to_entry.value if to_entry else entry.value, parsed))
        if parsed is not None:
            fields.append(parsed)
    return tuple(fields) if ok else None


def _command_warnings(
    report: Report, mapping: MapNode, path: str, deadman: float | None, fields: tuple[Field, ...]
) -> None:
    """What a to_device segment does not guard: a deadman a ROBIN writer never arms, safe values without one."""
    deadman_node = value_of(report, mapping, "deadman", path)
    if deadman is not None and isinstance(deadman_node, ScalarNode):
        report.warn(
            deadman_node,
            join(path, "deadman"),
            f"deadman {deadman_node.text} arms only once the writer advances the writer sequence; {UNGUARDED}",
            WRITERS,
        )
    elif deadman is None and any(f.safe is not None for f in fields):
        report.warn(
            mapping,
            path,
            "safe values are set but the segment has no deadman, so they are not written when commands stop",
            f"the same holds with a deadman: {UNGUARDED}",
        )
    if not any(f.target is not None for f in fields):
        report.warn(mapping, path, "no field has 'to:', so nothing in this segment reaches the device")
