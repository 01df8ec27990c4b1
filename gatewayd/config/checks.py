"""Checks across the whole map: segment names unique on the machine, no register written twice, RTU lines that
can carry their devices' polls."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from gatewayd.config.busload import NOTE_ABOVE, WARN_ABOVE, BusLoad, estimate
from gatewayd.config.names import check_name
from gatewayd.config.reading import Report, join
from gatewayd.config.structs import StructTable
from gatewayd.config.wire import span
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.model import Bus, Device, Field, ModbusRtuBus, Table
from gatewayd.model import Segment as ModelSegment


@dataclass(frozen=True, slots=True)
class Write:
    """The wire units one field's `to:` writes: registers (or bits) start..end of one table of one unit.

    Writes of one `group` (a profile device, whose own overlaps are reported inside its profile) are not
    compared with each other.
    """

    bus: str
    unit_id: int
    table: Table
    start: int
    end: int
    at: Node
    path: str
    group: str | None = None

    def overlaps(self, other: Write) -> bool:
        """True if the two writes share a wire unit."""
        return self.start <= other.end and other.start <= self.end

    def describe(self) -> str:
        """The range as messages show it: `holding 40..41`."""
        where = f"{self.start}" if self.start == self.end else f"{self.start}..{self.end}"
        return f"{self.table.value} {where}"


@dataclass(slots=True)
class Sites:
    """Where the parser saw each segment name and each write, for the checks that span devices."""

    segments: list[tuple[ScalarNode, str]] = field(default_factory=list)
    writes: list[Write] = field(default_factory=list)
    from_profiles: set[str] = field(default_factory=set)  # segment paths a device's profile gave it

    def add_write(
        self, bus: str, unit_id: int, target_field: Field, at: Node, path: str, group: str | None = None
    ) -> None:
        """Record the units a parsed field writes on (bus, unit_id)."""
        target = target_field.target
        if target is None:
            return
        units = span(target_field.type, target)
        end = target.address + units - 1
        self.writes.append(Write(bus, unit_id, target.table, target.address, end, at, path, group))


def parse_segments(report: Report, node: MapNode, path: str, sites: Sites,
                   parse: Callable[[str, Node, str], ModelSegment | None]) -> tuple[tuple[ModelSegment, ...], bool]:
    """A device's `segments:` mapping at `path`: each name checked and entered for the map-wide duplicate check,
    each value parsed by `parse(name, node, path)`; (the good segments, whether every one was good). An empty
    mapping is an error."""
    if not node.entries:
        report.error(node, path, "a device needs at least one segment")
    parsed: list[ModelSegment] = []
    ok = True
    for entry in node.entries:
        sub = join(path, entry.name)
        named = check_name(report, entry.key, sub, "segment")
        if named:
            sites.segments.append((entry.key, sub))
        segment = parse(entry.name, entry.value, sub)
        ok = ok and named and segment is not None
        if segment is not None:
            parsed.append(segment)
    return tuple(parsed), ok


def check_all(report: Report, sites: Sites, types: StructTable) -> None:
    """Record every cross-device problem, each at its second occurrence, naming the first."""
    _segment_names(report, sites, types)
    overlapping_writes(report, sites)


def _segment_names(report: Report, sites: Sites, types: StructTable) -> None:
    first: dict[str, tuple[ScalarNode, str]] = {}
    for key, path in sites.segments:
        name = key.text
        if name in types:
            decl = types.key_of(name)
            report.error(
                key,
                path,
                f"segment name '{name}' is also a type name (types.{name} at {report.where(decl)})",
                "both become C struct names, which must differ",
            )
        if name in first:
            other, other_path = first[name]
            hint = "a segment name is a shm, semaphore and topic name: unique across all devices"
            if path in sites.from_profiles:
                hint += "; give the device a prefix:"
            report.error(key, path, f"segment name '{name}' is already used by {other_path} at {report.where(other)}",
                         hint)  # fmt: skip
        else:
            first[name] = (key, path)


def overlapping_writes(report: Report, sites: Sites) -> None:
    """Two writes to one register of one unit, at the second (also used within one profile device).

    A broadcast (unit 0) write reaches every unit of its bus, so it overlaps the same register of any unit."""
    groups: defaultdict[tuple[str, Table], list[Write]] = defaultdict(list)
    for write in sites.writes:
        groups[(write.bus, write.table)].append(write)
    for (bus, _), writes in groups.items():
        ordered = sorted(writes, key=lambda w: (w.at.line, w.at.column))
        for i, write in enumerate(ordered):
            earlier = next(
                (w for w in ordered[:i]
                 if (w.unit_id == write.unit_id or 0 in (w.unit_id, write.unit_id))
                 and w.overlaps(write) and (w.group is None or w.group != write.group)),
                None,
            )
            if earlier is None:
                continue
            unit = f"unit {write.unit_id}" if write.unit_id else "unit 0 (broadcast: every unit)"
            report.error(
                write.at,
                write.path,
                f"writes {write.describe()} of {bus} {unit}, which {earlier.path} "
                f"at {report.where(earlier.at)} also writes ({earlier.describe()})",
                "two commands to one register would overwrite each other",
            )


def check_bus_load(
    report: Report, buses: Sequence[Bus], nodes: Mapping[str, Node], devices: Sequence[Device]
) -> None:
    """Warn when an RTU line cannot carry its devices' polls (see gatewayd.config.busload), note when it is
    nearly full."""
    for bus in buses:
        if not isinstance(bus, ModbusRtuBus) or bus.name not in nodes:
            continue
        load = estimate(bus, devices)
        if load.utilisation <= NOTE_ABOVE:
            continue
        need = (
            f"at {bus.baudrate} baud, {bus.bits_per_char} bits per character, its devices need "
            f"{load.utilisation:.0%} of the line when every command changes in every poll (reads alone: "
            f"{load.read_utilisation:.0%}): {_shares(load)}"
        )
        if load.utilisation > WARN_ABOVE:
            hint = "poll less often, raise the baud rate or share the devices out over more lines"
            report.warn(nodes[bus.name], join("buses", bus.name), f"{need}; their polls cannot all be met", hint)
        else:
            message = f"{need}; little room is left for retries and slow replies"
            report.warn(nodes[bus.name], join("buses", bus.name), message)


def _shares(load: BusLoad) -> str:
    ranked = sorted(load.devices, key=lambda d: d.share, reverse=True)
    return ", ".join(
        f"{d.device} {d.share:.0%} ({d.transactions} transaction(s) every {d.poll * 1000:g}ms)" for d in ranked
    )


def check_topics(report: Report, sites: Sites, devices: Sequence[Device]) -> None:
    """Two segments on one ROS topic (an explicit `ros: {topic}`, or a segment's own name, ROBIN's rule), at the
    second: the generated nodes would publish both on it. Leading slashes do not make topics differ here."""
    where = {key.text: (key, path) for key, path in sites.segments}
    first: dict[str, str] = {}
    for device in devices:
        for segment in device.segments:
            explicit = segment.ros.topic if segment.ros is not None else None
            topic = (explicit or segment.name).strip("/")
            if topic in first and first[topic] != segment.name:  # a repeated segment name is its own error
                key, path = where.get(segment.name, (None, ""))
                if key is not None:
                    report.error(key, path, f"segment '{segment.name}' is on ROS topic '/{topic}', which segment "
                                 f"'{first[topic]}' already uses", "give one of them its own `ros: {topic: ...}`")
            else:
                first[topic] = segment.name
