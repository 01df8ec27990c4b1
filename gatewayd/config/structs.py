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
from gatewayd.config.names import check_name
from gatewayd.config.reading import Report, as_map, check_keys, describe, get_int, get_map, join, value_of
from gatewayd.config.wire import MAX_ADDRESS, register_layout, span
from gatewayd.config.yamlmarks import Entry, MapNode, Node, ScalarNode
from gatewayd.hints import Invalid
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
    """Struct types by name — the map's `types:` and those of the profiles its devices use.

    Building a type reports its mistakes once, through the Report of whoever declared it. Struct names are
    global (each becomes a C struct), but each declarer sees only its own: `view(owner)` ("" is the map).
    """

    def __init__(self, report: Report, section: MapNode | None) -> None:
        self._decls: dict[str, tuple[Entry, Report, str]] = {}
        self._done: dict[str, StructType] = {}
        self._resolving: list[str] = []
        self.declare(report, section, "")

    def declare(self, report: Report, section: MapNode | None, owner: str) -> None:
        """Add the types of a `types:` section; `owner` is "" for the map, else the profile's name."""
        for entry in section.entries if section is not None else ():
            path = join("types", entry.name)
            if entry.name in BUILTIN_NAMES:
                report.error(entry.key, path, f"type name '{entry.name}' is a built-in type")
            elif entry.name in self._decls:
                first = self._decls[entry.name][0]
                report.error(
                    entry.key,
                    path,
                    f"type name '{entry.name}' is already declared at {report.where(first.key)}",
                    "struct names are global: each becomes a C struct",
                )
            elif check_name(report, entry.key, path, "type"):
                self._decls[entry.name] = (entry, report, owner)

    def view(self, owner: str) -> Mapping[str, StructType]:
        """The types `owner` declared (resolved on use), which are all its fields and members may name."""
        return _View(self, frozenset(n for n, (_, _, o) in self._decls.items() if o == owner))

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
            built = self._build(name, *self._decls[name])
        finally:
            self._resolving.pop()
        self._done[name] = built
        return built

    def key_of(self, name: str) -> ScalarNode:
        """Where a type is declared (for messages naming it)."""
        return self._decls[name][0].key

    def all(self) -> tuple[StructType, ...]:
        """Every declared type, in declaration order (the map's first, then each profile's)."""
        return tuple(self[name] for name in self._decls)

    def _build(self, name: str, entry: Entry, report: Report, owner: str) -> StructType:
        path = join("types", name)
        node = as_map(report, entry.value, path)
        if node is None:
            return StructType(name, ())
        check_keys(report, node, path, TYPE_KEYS)
        members_node = get_map(report, node, "members", path, required=True)
        members: list[Member] = []
        mpath = join(path, "members")
        types = self.view(owner)
        for member_entry in members_node.entries if members_node is not None else ():
            sub = join(mpath, member_entry.name)
            if check_name(report, member_entry.key, sub, "member"):
                member = _member(report, member_entry.name, member_entry.value, sub, types)
                if member is not None:
                    members.append(member)
        if members_node is not None and not members_node.entries:
            report.error(members_node, mpath, f"type {name} needs at least one member")
        needed = max((m.source.address + span(m.type, m.source) for m in members if m.source), default=0)
        declared = get_int(report, node, "span", path, 1, MAX_SPAN)
        span_node = value_of(report, node, "span", path)
        if declared is not None and span_node is not None and declared < needed:
            message = f"span {declared} is smaller than the {needed} its members need"
            report.error(span_node, join(path, "span"), message)
        ok = declared is not None and declared >= needed
        return StructType(name, tuple(members), declared if ok and declared is not None else needed)


class _View(Mapping[str, StructType]):
    """Some of a StructTable's names, resolved through it."""

    def __init__(self, table: StructTable, names: frozenset[str]) -> None:
        self._table = table
        self._names = names

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __iter__(self) -> Iterator[str]:
        return iter(n for n in self._table if n in self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> StructType:
        if name not in self._names:
            raise KeyError(name)
        return self._table[name]


def _member(
    report: Report, name: str, node: Node, path: str, types: Mapping[str, StructType]
) -> Member | None:
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    check_keys(report, mapping, path, MEMBER_KEYS)
    ctype = get_type(report, mapping, path, types)
    offset = get_int(report, mapping, "offset", path, 0, MAX_ADDRESS, required=True)
    if offset is None:
        return None
    register = register_layout(report, mapping, path, ctype, Table.HOLDING, offset)
    if ctype is None or register is None:
        return None
    prim = numeric_prim(ctype)
    if prim is not None and register.encoding is not Encoding.BIT:
        at = value_of(report, mapping, "encoding", path) or mapping
        for _, message in read_problems(prim, register.encoding, Fraction(1), Fraction(0)):
            report.error(at, join(path, "encoding"), message)
    return Member(name, ctype, register)
