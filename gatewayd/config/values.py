"""Command limits, safe values and constants of to_device fields: `min`, `max`, `safe` and `value`.

A safe value (or a constant `value`) must be of the field's type, inside min..max, and (when the field has
`to:`) representable in its wire encoding after inverting scale and offset — a safe value the runtime would
refuse is no safe value.
"""

from __future__ import annotations

from fractions import Fraction

from gatewayd.config.compat import FLT_MAX, encoding_range, numeric_prim, round_half_away
from gatewayd.config.reading import Report, describe, join, scalar_number, value_of
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode, SeqNode
from gatewayd.model import Array, CType, Prim, Register, String, StructType, Time, Value, type_name

UINT32_MAX = (1 << 32) - 1


def bounds(report: Report, node: MapNode, path: str, ctype: CType | None) -> tuple[Fraction | None, ...]:
    """(min, max) of a field's commands, exact; errors for non-numeric fields, type mismatches, min > max."""
    nodes = [value_of(report, node, key, path) for key in ("min", "max")]
    prim = numeric_prim(ctype)
    if ctype is not None and prim is None:
        for key, at in zip(("min", "max"), nodes, strict=True):
            if at is not None:
                report.error(at, join(path, key), f"{key} applies to numeric fields, not {type_name(ctype)}")
        return None, None
    found = [
        None if at is None or prim is None else _number_of(report, at, join(path, key), key, prim)
        for key, at in zip(("min", "max"), nodes, strict=True)
    ]
    lo, hi = found
    if lo is not None and hi is not None and lo > hi and nodes[1] is not None:
        report.error(nodes[1], join(path, "max"), f"min {_show(lo)} is greater than max {_show(hi)}")
        return None, None
    return lo, hi


def _show(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{float(x):g}"


def _number_of(report: Report, at: Node, path: str, label: str, prim: Prim) -> Fraction | None:
    """A number of the Prim's kind and range (integers for integer types)."""
    number = scalar_number(report, at, path)
    if number is None:
        return None
    if not prim.is_float:
        lo, hi = prim.int_range
        if not isinstance(number, int):
            report.error(at, path, f"{label} {number} is not an integer; {prim.value} holds integers")
            return None
        if not lo <= number <= hi:
            report.error(at, path, f"{label} {number} is out of {prim.value}'s range {lo}..{hi}")
            return None
    elif prim is Prim.REAL and abs(Fraction(number)) > FLT_MAX:
        report.error(at, path, f"{label} {number} is out of REAL's range")
        return None
    return Fraction(number)


def safe_value(
    report: Report,
    node: Node,
    path: str,
    ctype: CType,
    register: Register | None,
    scaling: tuple[Fraction, Fraction, Fraction | None, Fraction | None],
    label: str = "safe",
) -> Value | None:
    """The safe value (or constant: `label` "value") as the model holds it; `scaling` is (scale, offset, min,
    max) of the field."""
    if isinstance(ctype, Array):
        return _safe_array(report, node, path, ctype, register, scaling, label)
    if isinstance(ctype, StructType):
        report.error(node, path, f"struct fields cannot be written yet, so they have no {label} value")
        return None
    if isinstance(ctype, String):
        return _safe_string(report, node, path, ctype, register, label)
    if isinstance(ctype, Time):
        return _safe_time(report, node, path)
    return _safe_scalar(report, node, path, ctype.prim, register, scaling, label)


def _safe_array(
    report: Report,
    node: Node,
    path: str,
    ctype: Array,
    register: Register | None,
    scaling: tuple[Fraction, Fraction, Fraction | None, Fraction | None],
    label: str,
) -> Value | None:
    if not isinstance(node, SeqNode):  # one value for every element
        one = safe_value(report, node, path, ctype.element, register, scaling, label)
        return None if one is None else (one,) * ctype.count
    if len(node.items) != ctype.count:
        report.error(node, path, f"needs {ctype.count} values for {type_name(ctype)}, got {len(node.items)}")
        return None
    values = [
        safe_value(report, item, f"{path}[{i}]", ctype.element, register, scaling, label)
        for i, item in enumerate(node.items)
    ]
    if any(v is None for v in values):
        return None
    return tuple(v for v in values if v is not None)


def _safe_string(
    report: Report, node: Node, path: str, ctype: String, register: Register | None, label: str
) -> Value | None:
    """Text the wire carries whole: Latin-1 (one byte per character), within STRING[n] and the registers."""
    if not (isinstance(node, ScalarNode) and isinstance(node.value, str)):
        report.error(node, path, f"expected text, got {describe(node)}")
        return None
    try:
        size = len(node.value.encode("latin-1"))
    except UnicodeEncodeError:
        report.error(node, path, f"{label} text must be Latin-1 (one byte per character on the wire)")
        return None
    room = ctype.length if register is None else min(ctype.length, 2 * register.count)
    if size > room:
        report.error(node, path, f"{label} text is {size} characters; this field holds {room}")
        return None
    return node.value


def _safe_time(report: Report, node: Node, path: str) -> Value | None:
    if not (isinstance(node, SeqNode) and len(node.items) == 2):
        report.error(node, path, f"expected [secs, nsecs], got {describe(node)}")
        return None
    secs_node, nsecs_node = node.items
    secs = _int_in(report, secs_node, f"{path}[0]", "secs", UINT32_MAX)
    nsecs = _int_in(report, nsecs_node, f"{path}[1]", "nsecs", 999_999_999)
    return None if secs is None or nsecs is None else (secs, nsecs)


def _int_in(report: Report, node: Node, path: str, label: str, hi: int) -> int | None:
    if isinstance(node, ScalarNode) and isinstance(node.value, int) and not isinstance(node.value, bool):
        if 0 <= node.value <= hi:
            return node.value
        report.error(node, path, f"{label} {node.value} is out of range 0..{hi}")
        return None
    report.error(node, path, f"expected an integer, got {describe(node)}")
    return None


def _safe_scalar(
    report: Report,
    node: Node,
    path: str,
    prim: Prim,
    register: Register | None,
    scaling: tuple[Fraction, Fraction, Fraction | None, Fraction | None],
    label: str,
) -> Value | None:
    if prim is Prim.BOOL:
        if isinstance(node, ScalarNode) and isinstance(node.value, bool):
            return node.value
        report.error(node, path, f"expected true or false for BOOL, got {describe(node)}")
        return None
    number = _number_of(report, node, path, label, prim)
    if number is None:
        return None
    scale, offset, lo, hi = scaling
    if (lo is not None and number < lo) or (hi is not None and number > hi):
        shown = f"{_show(lo) if lo is not None else '-inf'}..{_show(hi) if hi is not None else 'inf'}"
        report.error(node, path, f"{label} {_show(number)} is outside min..max {shown}")
        return None
    raw_range = encoding_range(register.encoding) if register is not None else None
    if raw_range is not None:
        raw = round_half_away((number - offset) / scale)
        if not raw_range[0] <= raw <= raw_range[1]:
            report.error(
                node,
                path,
                f"{label} {_show(number)} needs raw {raw}, which {register.encoding.value if register else ''} "
                f"({raw_range[0]}..{raw_range[1]}) cannot hold",
            )
            return None
    return float(number) if prim.is_float else int(number)
