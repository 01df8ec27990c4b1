"""Where a field lives on the wire: a `from:`/`to:` mapping to a Register, default encodings, and spans.

Addresses are Modbus protocol addresses: zero-based, as they travel in the PDU (a manual's "40001" is
holding 0). A field's Register describes one element: an array's elements follow each other from `address`,
each `span(element)` units long. For a struct (or array of structs) field the Register carries only the table
and start address; its encoding is the placeholder UINT16 and is ignored, because every member brings its own.
"""

from __future__ import annotations

from math import ceil

from gatewayd.config.compat import element, kind_problem
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_choice,
    get_int,
    join,
    scalar_int,
    value_of,
)
from gatewayd.config.yamlmarks import MapNode, Node
from gatewayd.model import (
    Array,
    CType,
    Encoding,
    Order,
    Prim,
    Register,
    Scalar,
    String,
    StructType,
    Table,
    Time,
    type_name,
)

TABLE_KEYS = ("coil", "discrete", "input", "holding")
LAYOUT_KEYS = ("encoding", "byte_order", "word_order", "count", "bit")
WIRE_KEYS = (*TABLE_KEYS, *LAYOUT_KEYS)
MAX_ADDRESS = 65535
MAX_COUNT = 512  # registers of one string: 1024 characters, the longest STRING

_PLURAL = {Table.COIL: "coils", Table.DISCRETE: "discrete inputs", Table.INPUT: "input registers"}

_DEFAULT: dict[Prim, Encoding] = {
    Prim.BOOL: Encoding.UINT16,  # nonzero is true
    Prim.BYTE: Encoding.UINT16,
    Prim.SINT: Encoding.INT16,
    Prim.USINT: Encoding.UINT16,
    Prim.INT: Encoding.INT16,
    Prim.UINT: Encoding.UINT16,
    Prim.CHAR: Encoding.UINT16,
    Prim.DINT: Encoding.INT32,
    Prim.UDINT: Encoding.UINT32,
    Prim.LINT: Encoding.INT64,
    Prim.ULINT: Encoding.UINT64,
    Prim.REAL: Encoding.FLOAT32,
    Prim.LREAL: Encoding.FLOAT64,
}


def default_encoding(ctype: CType) -> Encoding:
    """The encoding a register-table field of this type gets when `encoding:` is omitted."""
    inner = element(ctype)
    if isinstance(inner, Scalar):
        return _DEFAULT[inner.prim]
    if isinstance(inner, String):
        return Encoding.STRING
    if isinstance(inner, Time):
        return Encoding.UINT32  # two of them: secs, then nsecs
    return Encoding.UINT16  # struct: placeholder, the members carry their own


def span(ctype: CType, register: Register) -> int:
    """Wire units (registers, or bits on coil/discrete tables) a value of `ctype` occupies at `register`."""
    if isinstance(ctype, Array):
        return ctype.count * span(ctype.element, register)
    if isinstance(ctype, StructType):
        return ctype.span
    if register.table.is_bits:
        return 1
    if isinstance(ctype, String):
        return register.count
    if isinstance(ctype, Time):
        return 2 * Encoding.UINT32.words
    return register.encoding.words


def parse_wire(report: Report, node: Node, path: str, ctype: CType | None, writing: bool) -> Register | None:
    """The Register of a `from:` (writing False) or `to:` (writing True) mapping; None if it is wrong."""
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    check_keys(report, mapping, path, WIRE_KEYS)
    tables = [e for e in mapping.entries if e.name in TABLE_KEYS]
    if not tables:
        report.error(mapping, path, "needs one of coil, discrete, input, holding with its zero-based address")
        return None
    first = tables[0]
    for extra in tables[1:]:
        message = f"'{extra.name}' and '{first.name}' both given; a field has one table"
        report.error(extra.key, join(path, extra.name), message)
    table = Table(first.name)
    address = scalar_int(report, first.value, join(path, first.name), first.name, 0, MAX_ADDRESS)
    if writing and not table.writable:
        message = f"{_PLURAL[table]} are read-only; 'to' takes coil or holding"
        report.error(first.key, join(path, first.name), message)
        return None
    if address is None:
        return None
    if table.is_bits:
        register = _bits(report, mapping, path, table, address, ctype)
    else:
        register = register_layout(report, mapping, path, ctype, table, address)
    if writing and register is not None and not _writable(report, mapping, path, ctype, register):
        return None
    if register is not None and ctype is not None:
        units = span(ctype, register)
        if address + units - 1 > MAX_ADDRESS:
            report.error(
                first.value,
                join(path, first.name),
                f"{first.name} {address}..{address + units - 1} runs past the last address {MAX_ADDRESS}",
            )
            return None
    return register


def _writable(report: Report, mapping: MapNode, path: str, ctype: CType | None, register: Register) -> bool:
    """What the codec cannot write is refused here, at load time, instead of on every command."""
    bit_entry = mapping.entry("bit")
    if register.bit is not None and bit_entry is not None:
        report.error(
            bit_entry.key,
            join(path, "bit"),
            "one bit of a register cannot be written: FC6/FC16 write whole registers",
            "map the command to a coil, or to a whole holding register, which a BOOL sets to 0 or 1",
        )
        return False
    if ctype is not None and isinstance(element(ctype), StructType):
        report.error(mapping, path, "struct fields cannot be written yet", "give each member its own field")
        return False
    return True


def _bits(
    report: Report, mapping: MapNode, path: str, table: Table, address: int, ctype: CType | None
) -> Register | None:
    for key in LAYOUT_KEYS:
        entry = mapping.entry(key)
        if entry is not None:
            report.error(entry.key, join(path, key), f"{_PLURAL[table]} hold single bits; '{key}' does not apply")
    if ctype is not None and element(ctype) != Scalar(Prim.BOOL):
        report.error(
            mapping,
            path,
            f"{_PLURAL[table]} hold single bits; a field of type {type_name(ctype)} needs input or holding "
            "registers",
        )
        return None
    return Register(table, address, Encoding.BIT)


def register_layout(
    report: Report, mapping: MapNode, path: str, ctype: CType | None, table: Table, address: int
) -> Register | None:
    """The Register for a register-table value (also a struct member, `address` being its offset)."""
    byte_order = get_choice(report, mapping, "byte_order", path, Order) or Order.BIG
    word_order = get_choice(report, mapping, "word_order", path, Order) or Order.BIG
    encoding = get_choice(report, mapping, "encoding", path, Encoding)
    bit = get_int(report, mapping, "bit", path, 0, 15)
    count = get_int(report, mapping, "count", path, 1, MAX_COUNT)
    if ctype is None:
        return None
    inner = element(ctype)
    if isinstance(inner, StructType | Time):
        why = (
            f"a struct field takes its encodings from its members (types.{inner.name})"
            if isinstance(inner, StructType)
            else "TIME is two uint32 registers (secs, then nsecs)"
        )
        allowed = () if isinstance(inner, StructType) else ("byte_order", "word_order")
        bad = [e for e in mapping.entries if e.name in LAYOUT_KEYS and e.name not in allowed]
        for entry in bad:
            report.error(entry.key, join(path, entry.name), f"{why}; '{entry.name}' does not apply")
        if bad:
            return None
        return Register(table, address, default_encoding(inner), byte_order, word_order)
    orders = (byte_order, word_order)
    return _scalar_layout(report, mapping, path, ctype, (table, address), orders, encoding, bit, count)


def _scalar_layout(
    report: Report,
    mapping: MapNode,
    path: str,
    ctype: CType,
    where: tuple[Table, int],
    orders: tuple[Order, Order],
    encoding: Encoding | None,
    bit: int | None,
    count: int | None,
) -> Register | None:
    resolved = _encoding(report, mapping, path, ctype, encoding)
    if resolved is None or (bit is None and mapping.entry("bit") is not None):
        return None
    count_entry = mapping.entry("count")
    if count_entry is not None and resolved is not Encoding.STRING:
        report.error(count_entry.key, join(path, "count"), "count applies to encoding string only")
        return None
    inner = element(ctype)
    if resolved is Encoding.STRING and count is None:
        count = ceil(inner.length / 2) if isinstance(inner, String) else 1
    return Register(*where, resolved, *orders, count or 1, bit)


def _encoding(
    report: Report, mapping: MapNode, path: str, ctype: CType, encoding: Encoding | None
) -> Encoding | None:
    """The encoding given, implied by `bit:`, or the type's default; None (recorded) if it cannot carry ctype."""
    encoding_at: Node = value_of(report, mapping, "encoding", path) or mapping
    bit_entry = mapping.entry("bit")
    if bit_entry is not None:
        if isinstance(ctype, Array):
            report.error(
                bit_entry.key,
                join(path, "bit"),
                "bit selects one bit of one register; an ARRAY cannot use it",
                "map the bits to coils or discrete inputs, or give each bit its own BOOL field",
            )
            return None
        if encoding not in (None, Encoding.BIT):
            report.error(encoding_at, join(path, "encoding"), f"bit: implies encoding bit, not {encoding.value}")
            return None
        encoding = Encoding.BIT
    elif encoding is Encoding.BIT:
        report.error(encoding_at, join(path, "encoding"), "encoding bit needs bit: 0..15 to choose the bit")
        return None
    encoding = encoding or default_encoding(ctype)
    problem = kind_problem(ctype, encoding)
    if problem is None:
        return encoding
    if bit_entry is not None and encoding_at is mapping:
        report.error(bit_entry.value, join(path, "bit"), f"bit: needs a BOOL field, not {type_name(ctype)}")
    else:
        report.error(encoding_at, join(path, "encoding"), problem)
    return None
