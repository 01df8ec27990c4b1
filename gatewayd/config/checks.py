"""Checks across the whole map: segment names unique on the machine, and no register written twice."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from gatewayd.config.reading import Report
from gatewayd.config.structs import StructTable
from gatewayd.config.wire import span
from gatewayd.config.yamlmarks import Node, ScalarNode
from gatewayd.model import Field, Table


@dataclass(frozen=True, slots=True)
class Write:
    """The wire units one field's `to:` writes: registers (or bits) start..end of one table of one unit."""

    bus: str
    unit_id: int
    table: Table
    start: int
    end: int
    at: Node
    path: str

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

    def add_write(self, bus: str, unit_id: int, target_field: Field, at: Node, path: str) -> None:
        """Record the units a parsed field writes on (bus, unit_id)."""
        target = target_field.target
        if target is None:
            return
        units = span(target_field.type, target)
        end = target.address + units - 1
        self.writes.append(Write(bus, unit_id, target.table, target.address, end, at, path))


def check_all(report: Report, sites: Sites, types: StructTable) -> None:
    """Record every cross-device problem, each at its second occurrence, naming the first."""
    _segment_names(report, sites, types)
    _overlapping_writes(report, sites)


def _segment_names(report: Report, sites: Sites, types: StructTable) -> None:
    first: dict[str, tuple[ScalarNode, str]] = {}
    for key, path in sites.segments:
        name = key.text
        if name in types:
            decl = types.key_of(name)
            report.error(
                key,
                path,
                f"segment name '{name}' is also a type name (types.{name} at {decl.line}:{decl.column})",
                "both become C struct names, which must differ",
            )
        if name in first:
            other, other_path = first[name]
            report.error(
                key,
                path,
                f"segment name '{name}' is already used by {other_path} at {other.line}:{other.column}",
                "a segment name is a shm, semaphore and topic name: unique across all devices",
            )
        else:
            first[name] = (key, path)


def _overlapping_writes(report: Report, sites: Sites) -> None:
    groups: defaultdict[tuple[str, int, Table], list[Write]] = defaultdict(list)
    for write in sites.writes:
        groups[(write.bus, write.unit_id, write.table)].append(write)
    for (bus, unit_id, _), writes in groups.items():
        ordered = sorted(writes, key=lambda w: (w.at.line, w.at.column))
        for i, write in enumerate(ordered):
            earlier = next((w for w in ordered[:i] if w.overlaps(write)), None)
            if earlier is None:
                continue
            report.error(
                write.at,
                write.path,
                f"writes {write.describe()} of {bus} unit {unit_id}, which {earlier.path} "
                f"at {earlier.at.line}:{earlier.at.column} also writes ({earlier.describe()})",
                "two commands to one register would overwrite each other",
            )
