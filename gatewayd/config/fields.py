"""One field of a segment: its type, where it is read from or written to, scaling, limits and safe value."""

from __future__ import annotations

from collections.abc import Mapping
from fractions import Fraction

from gatewayd.config.compat import Finding, element, numeric_prim, read_problems, write_problems
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_bool,
    get_choice,
    get_number,
    get_str,
    join,
    value_of,
)
from gatewayd.config.structs import get_type
from gatewayd.config.values import bounds, safe_value
from gatewayd.config.wire import parse_wire
from gatewayd.config.yamlmarks import MapNode, Node
from gatewayd.model import (
    CType,
    Direction,
    Encoding,
    Field,
    OnRange,
    Prim,
    Register,
    Scalar,
    StructType,
    Value,
    type_name,
)

FIELD_KEYS = (
    "type", "from", "to", "scale", "offset", "unit", "min", "max", "on_range", "once", "safe", "value",
    "restores_outputs",
)

# Keys that belong to one direction only, and why, as said when they appear on the other.
ONLY_TO_ROS = {
    "from": "'from' is where a to_ros field is read; a to_device field is written: use 'to'",
    "restores_outputs": "'restores_outputs' watches a status bit the device reports, so it applies to to_ros "
    "fields only",
}
ONLY_TO_DEVICE = {
    "to": "'to' is where a to_device field is written; a to_ros field is read: use 'from'",
    "min": "'min' limits commands, so it applies to to_device fields only",
    "max": "'max' limits commands, so it applies to to_device fields only",
    "on_range": "'on_range' says what an out-of-range command does, so it applies to to_device fields only",
    "once": "'once' marks a command that is never replayed, so it applies to to_device fields only",
    "safe": "'safe' is written to the device when commands stop, so it applies to to_device fields only",
    "value": "'value' makes a field a constant setting written to the device, so it applies to to_device fields "
    "only",
}


def parse_field(
    report: Report,
    name: str,
    node: Node,
    path: str,
    direction: Direction | None,
    structs: Mapping[str, StructType],
) -> Field | None:
    """The Field, or None when it is wrong (every mistake recorded)."""
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    elsewhere: Mapping[str, str] = {}
    if direction is Direction.TO_ROS:
        elsewhere = ONLY_TO_DEVICE
    elif direction is Direction.TO_DEVICE:
        elsewhere = ONLY_TO_ROS
    check_keys(report, mapping, path, [k for k in FIELD_KEYS if k not in elsewhere], elsewhere)
    ctype = get_type(report, mapping, path, structs)
    wires = _wires(report, mapping, path, direction, ctype)
    scale, offset = _scaling(report, mapping, path, ctype)
    lo, hi = bounds(report, mapping, path, ctype)
    source, target = wires if wires is not None else (None, None)
    _check_encodings(report, mapping, path, ctype, (source, target), (scale, offset, lo, hi))
    on_range = get_choice(report, mapping, "on_range", path, OnRange) or OnRange.CLAMP
    once = get_bool(report, mapping, "once", path) or False
    safe_node = value_of(report, mapping, "safe", path)
    safe = None
    if safe_node is not None and ctype is not None:
        safe = safe_value(report, safe_node, join(path, "safe"), ctype, target, (scale, offset, lo, hi))
    constant_ok, constant = _constant(report, mapping, path, (direction, ctype), wires, (scale, offset, lo, hi))
    unit = get_str(report, mapping, "unit", path)
    restores = get_bool(report, mapping, "restores_outputs", path) or False
    if restores and ctype is not None and ctype != Scalar(Prim.BOOL):
        entry = mapping.entry("restores_outputs")
        if entry is not None:
            report.error(entry.key, join(path, "restores_outputs"), "'restores_outputs' needs a BOOL field",
                         "it watches one status bit, e.g. a module's watchdog-expired flag")
        restores = False
    if ctype is None or wires is None or not constant_ok:
        return None
    return Field(
        name=name,
        type=ctype,
        source=source,
        target=target,
        scale=float(scale),
        offset=float(offset),
        unit=unit,
        minimum=None if lo is None else float(lo),
        maximum=None if hi is None else float(hi),
        on_range=on_range,
        once=once,
        safe=safe,
        constant=constant,
        restores_outputs=restores,
    )


def _constant(
    report: Report,
    mapping: MapNode,
    path: str,
    kind: tuple[Direction | None, CType | None],
    wires: tuple[Register | None, Register | None] | None,
    scaling: tuple[Fraction, Fraction, Fraction | None, Fraction | None],
) -> tuple[bool, Value | None]:
    """(True, the field's constant `value` or None), or (False, None) when it is wrong (recorded).

    A constant is a setting of the device (a watchdog timeout, a mode), written whenever outputs are restored
    and never taken from the segment, so it needs `to:` and takes neither `once` nor `safe`.
    """
    direction, ctype = kind
    node = value_of(report, mapping, "value", path)
    if node is None or direction is Direction.TO_ROS:  # on a to_ros field it is already reported as misplaced
        return True, None
    target = wires[1] if wires is not None else None
    ok = True
    if wires is not None and target is None:
        report.error(node, join(path, "value"), "a constant 'value' is written to the device, so the field needs 'to:'")
        ok = False
    for key, why in (("once", "it is written at startup and after every reconnect"),
                     ("safe", "it is all the device ever gets from this field")):  # fmt: skip
        entry = mapping.entry(key)
        if entry is not None:
            report.error(entry.key, join(path, key), f"'{key}' does not apply to a constant 'value': {why}")
            ok = False
    if ctype is None:
        return False, None
    constant = safe_value(report, node, join(path, "value"), ctype, target, scaling, "value")
    return (False, None) if constant is None or not ok else (True, constant)

def _wires(
    report: Report, mapping: MapNode, path: str, direction: Direction | None, ctype: CType | None
) -> tuple[Register | None, Register | None] | None:
    """(source, target) as the direction allows; None when a given one is wrong or a to_ros `from` is missing."""
    reads = direction is not Direction.TO_DEVICE
    from_node = value_of(report, mapping, "from", path, required=direction is Direction.TO_ROS) if reads else None
    to_node = None if direction is Direction.TO_ROS else value_of(report, mapping, "to", path)
    source = None if from_node is None else parse_wire(report, from_node, join(path, "from"), ctype, False)
    target = None if to_node is None else parse_wire(report, to_node, join(path, "to"), ctype, True)
    if (from_node is not None and source is None) or (to_node is not None and target is None):
        return None
    if direction is Direction.TO_ROS and source is None:
        return None
    return source, target


def _check_encodings(
    report: Report,
    mapping: MapNode,
    path: str,
    ctype: CType | None,
    wires: tuple[Register | None, Register | None],
    scaling: tuple[Fraction, Fraction, Fraction | None, Fraction | None],
) -> None:
    """Reads must fit the type after scaling; writes must fit the encoding (see gatewayd.config.compat)."""
    prim = numeric_prim(ctype)
    source, target = wires
    scale, offset, lo, hi = scaling
    if prim is not None and source is not None and source.encoding is not Encoding.BIT:
        _locate(report, mapping, path, "from", read_problems(prim, source.encoding, scale, offset))
    if prim is not None and target is not None and target.encoding is not Encoding.BIT:
        _locate(report, mapping, path, "to", write_problems(prim, target.encoding, scale, offset, lo, hi))


def _scaling(report: Report, mapping: MapNode, path: str, ctype: CType | None) -> tuple[Fraction, Fraction]:
    """(scale, offset), exact; only numeric fields may have them, and scale may not be zero."""
    scale = get_number(report, mapping, "scale", path)
    offset = get_number(report, mapping, "offset", path)
    if ctype is not None and numeric_prim(ctype) is None:
        for key, got in (("scale", scale), ("offset", offset)):
            at = value_of(report, mapping, key, path)
            if got is not None and at is not None:
                why = "; a BOOL is true when its raw value is nonzero" if is_bool(ctype) else ""
                report.error(at, join(path, key), f"{key} applies to numeric fields, not {type_name(ctype)}{why}")
        return Fraction(1), Fraction(0)
    if scale == 0:
        at = value_of(report, mapping, "scale", path)
        if at is not None:
            report.error(at, join(path, "scale"), "scale must not be 0")
        scale = 1
    return Fraction(1 if scale is None else scale), Fraction(0 if offset is None else offset)


def _locate(report: Report, mapping: MapNode, path: str, wire_key: str, findings: list[Finding]) -> None:
    """Report findings at the key they are about: the encoding (else the wire mapping), scale or offset."""
    for key, message in findings:
        if key == "encoding":
            wire = value_of(report, mapping, wire_key, path)
            wire_map = wire if isinstance(wire, MapNode) else None
            at = (value_of(report, wire_map, "encoding", path) if wire_map else None) or wire or mapping
            report.error(at, join(join(path, wire_key), "encoding"), message)
        else:
            at = value_of(report, mapping, key, path) or mapping
            report.error(at, join(path, key), message)


def is_bool(ctype: CType) -> bool:
    """True for BOOL and arrays of BOOL."""
    return element(ctype) == Scalar(Prim.BOOL)
