"""The `types:` section: named struct types, resolved on first use so declaration order does not matter.

A member's `offset` is in registers from the start address of the field using the struct. Its Register is
resolved once, table-independently, as for a register table: `Member.source.table` is the placeholder
Table.HOLDING and means nothing — the codec uses the table of the field's `from:`/`to:`. So struct types can
be used on input and holding registers, never on coils or discrete inputs.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from fractions import Fraction

from gatewayd.config.compat import numeric_prim, read_problems
from gatewayd.config.ctypes_parse import BUILTIN_NAMES, parse_type
from gatewayd.config.hints import Invalid
from gatewayd.config.names import check_name
from gatewayd.config.reading import Report, as_map, check_keys, describe, get_int, get_map, join, value_of
from gatewayd.config.wire import MAX_ADDRESS, register_layout, span
from gatewayd.config.yamlmarks import Entry, MapNode, Node, ScalarNode
from gatewayd.model import CType, Encoding, Member, StructType, Table

TYPE_KEYS = ("members", "span")
MEMBER_KEYS = ("type", "offset", "encoding", "byte_order", "word_order", "count", "bit")
MAX_SPAN = 65536


def get_type(report: Report, node: MapNode, path: str, structs: Mapping[str, StructType]) -> CType | None:
    """The required `type:` of a field or member, reported at its value when unknown or malformed."""
    value = value_of(report, node, "type", path, required=True)
    if value is None:
        return None
    if not (isinstance(value, ScalarNode) and isinstance(value.value, str)):
        report.error(value, join(path, "type"), f"expected a type name, got {describe(value)}")
        return None
    try:
        return parse_type(value.value, structs)
    except Invalid as exc:
        report.invalid(value, join(path, "type"), exc)
        return None


class StructTable(Mapping[str, StructType]):
    """Struct types declared under `types:`, by name; building one reports its mistakes once."""

    def __init__(self, report: Report, section: MapNode | None) -> None:
        self._report = report
        self._decls: dict[str, Entry] = {}
        self._done: dict[str, StructType] = {}
        self._resolving: list[str] = []
        for entry in section.entries if section is not None else ():
            path = join("types", entry.name)
            if entry.name in BUILTIN_NAMES:
                report.error(entry.key, path, f"type name '{entry.name}' is a built-in type")
            elif check_name(report, entry.key, path, "type"):
                self._decls[entry.name] = entry

    def __contains__(self, name: object) -> bool:
        return name in self._decls

    def __iter__(self) -> Iterator[str]:
        return iter(self._decls)

    def __len__(self) -> int:
        return len(self._decls)

    def __getitem__(self, name: str) -> StructType:
        if name in self._done:
            return self._done[name]
        if name not in self._decls:
            raise KeyError(name)
        if name in self._resolving:
            loop = " -> ".join((*self._resolving[self._resolving.index(name) :], name))
            raise Invalid(f"type '{name}' contains itself ({loop})")
        self._resolving.append(name)
        try:
            built = self._build(name, self._decls[name])
        finally:
            self._resolving.pop()
        self._done[name] = built
        return built

    def key_of(self, name: str) -> ScalarNode:
        """Where a type is declared (for messages naming it)."""
        return self._decls[name].key

    def all(self) -> tuple[StructType, ...]:
        """Every declared type, in declaration order."""
        return tuple(self[name] for name in self._decls)

    def _build(self, name: str, entry: Entry) -> StructType:
        path = join("types", name)
        node = as_map(self._report, entry.value, path)
        if node is None:
            return StructType(name, ())
        check_keys(self._report, node, path, TYPE_KEYS)
        members_node = get_map(self._report, node, "members", path, required=True)
        members: list[Member] = []
        mpath = join(path, "members")
        for member_entry in members_node.entries if members_node is not None else ():
            sub = join(mpath, member_entry.name)
            if check_name(self._report, member_entry.key, sub, "member"):
                member = self._member(member_entry.name, member_entry.value, sub)
                if member is not None:
                    members.append(member)
        if members_node is not None and not members_node.entries:
            self._report.error(members_node, mpath, f"type {name} needs at least one member")
        needed = max((m.source.address + span(m.type, m.source) for m in members if m.source), default=0)
        declared = get_int(self._report, node, "span", path, 1, MAX_SPAN)
        span_node = value_of(self._report, node, "span", path)
        if declared is not None and span_node is not None and declared < needed:
            message = f"span {declared} is smaller than the {needed} its members need"
            self._report.error(span_node, join(path, "span"), message)
        ok = declared is not None and declared >= needed
        return StructType(name, tuple(members), declared if ok and declared is not None else needed)

    def _member(self, name: str, node: Node, path: str) -> Member | None:
        mapping = as_map(self._report, node, path)
        if mapping is None:
            return None
        check_keys(self._report, mapping, path, MEMBER_KEYS)
        ctype = get_type(self._report, mapping, path, self)
        offset = get_int(self._report, mapping, "offset", path, 0, MAX_ADDRESS, required=True)
        if offset is None:
            return None
        register = register_layout(self._report, mapping, path, ctype, Table.HOLDING, offset)
        if ctype is None or register is None:
            return None
        prim = numeric_prim(ctype)
        if prim is not None and register.encoding is not Encoding.BIT:
            at = value_of(self._report, mapping, "encoding", path) or mapping
            for _, message in read_problems(prim, register.encoding, Fraction(1), Fraction(0)):
                self._report.error(at, join(path, "encoding"), message)
        return Member(name, ctype, register)
