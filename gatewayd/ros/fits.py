"""Whether a segment field's C type can travel in a ROS message field, and if not, why (in words for the map).

To ROS the segment's value must fit the message field; to the device the message's value must fit the segment
field. Any number fits a float; an integer fits an integer whose range holds it; a float never fits an integer
or a bool; only a bool fits a BOOL command; STRING only `string`, TIME only `time`/`duration`; an ARRAY fills a
message array (a fixed one of the same length), a struct a sub-message with a field for each member.
"""

from __future__ import annotations

from gatewayd.model import Array, CType, Direction, Prim, Scalar, String, StructType, Time
from gatewayd.ros import msgdefs
from gatewayd.ros.msgdefs import MsgField


def fits(ctype: CType, f: MsgField, element: bool, direction: Direction, dialect: str) -> str | None:
    """Why a segment field of `ctype` cannot travel in message field `f` (one element of it if `element`);
    None when it can. to_ros the segment's value goes into the message, to_device the other way round."""
    if not element and f.is_array:
        if not isinstance(ctype, Array):
            return f"a single value does not fill an array (map one element, {f.name}[0], or use an ARRAY field)"
        if f.length and f.length != ctype.count:
            return f"the message has {f.length} elements, the segment {ctype.count}"
        if f.bound and ctype.count > f.bound:
            return f"the message holds at most {f.bound} elements, the segment has {ctype.count}"
        return fits(ctype.element, f, True, direction, dialect)
    if isinstance(ctype, Array):
        if element:  # the MultiArray rule: an ARRAY spreads over elements
            return fits(ctype.element, f, True, direction, dialect)
        return "an array does not fit a single value"
    if isinstance(ctype, StructType):
        return _structfits(ctype, f, direction, dialect)
    if isinstance(ctype, String):
        return None if f.base == "string" else f"a STRING does not fit {f.base}"
    if isinstance(ctype, Time):
        return None if f.base in ("time", "duration") else f"a TIME does not fit {f.base}"
    assert isinstance(ctype, Scalar)
    if f.is_message or f.base in ("string", "time", "duration"):
        subs = ", ".join(f"{f.name}.{s.name}" for s in msgdefs.fields_of(f.base, dialect) or ())
        return f"a {ctype.prim.value} does not fit {f.base}" + (f" (map one of {subs})" if subs else "")
    seg, msg = _kind_of_prim(ctype.prim), _kind_of_base(f.base, dialect)
    src, dst = (seg, msg) if direction is Direction.TO_ROS else (msg, seg)
    return _numberfits(src, dst)


def _structfits(ctype: StructType, f: MsgField, direction: Direction, dialect: str) -> str | None:
    if not f.is_message or f.base in ("time", "duration"):
        return f"a struct does not fit {f.base}"
    fields = {m.name: m for m in msgdefs.fields_of(f.base, dialect) or ()}
    for member in ctype.members:
        if member.name not in fields:
            return f"{f.base} has no field for member {member.name} of {ctype.name}"
        why = fits(member.type, fields[member.name], False, direction, dialect)
        if why:
            return f"member {member.name}: {why}"
    return None


_Kind = tuple[str, int, int]


def _kind_of_prim(prim: Prim) -> _Kind:
    if prim is Prim.BOOL:
        return ("bool", 0, 1)
    if prim.is_float:
        return ("float", 0, 0)
    lo, hi = prim.int_range
    return ("int", lo, hi)


def _kind_of_base(base: str, dialect: str) -> _Kind:
    if base == "bool":
        return ("bool", 0, 1)
    if base in msgdefs.FLOATS:
        return ("float", 0, 0)
    bounds = msgdefs.int_range(base, dialect)
    assert bounds is not None, base
    return ("int", *bounds)


def _numberfits(src: _Kind, dst: _Kind) -> str | None:
    if dst[0] == "bool":
        return None if src[0] == "bool" else "only a bool fits a BOOL"
    if dst[0] == "float":
        return None
    if src[0] == "float":
        return "a floating-point value would lose its fraction in an integer"
    if src[1] < dst[1] or src[2] > dst[2]:
        return f"{src[1]}..{src[2]} does not fit in {dst[1]}..{dst[2]}"
    return None
