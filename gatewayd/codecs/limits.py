"""Range checks of command values in engineering units, for devices whose drivers take values, not registers.

The Modbus codec does the same inside `encode` (where the wire encoding adds its own limits); devices that
speak CANopen, DBC frames or a serial protocol get their commands from the runtime as values, checked here
first: NaN/inf and non-numbers are refused; outside `minimum`/`maximum` a value is clamped, or refused with
`on_range: refuse`; integer types round halves away from zero and must fit the C type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gatewayd.codecs.modbus import field_bounds, round_half_away
from gatewayd.model import Array, CType, Field, OnRange, Prim, Result, Scalar, String, Value


class _Refused(Exception):
    pass


@dataclass(frozen=True, slots=True)
class Checked:
    """A command value after the range check: what goes to the device, the outcome and why."""

    value: Value | None
    result: Result
    reason: str | None = None


def check(field: Field, value: Value) -> Checked:
    """`value` as the device may receive it for `field` (APPLIED or CLAMPED), or REFUSED with the reason."""
    try:
        actual, reason = _check(field.type, field, value)
    except _Refused as exc:
        return Checked(None, Result.REFUSED, f"{field.name}: {exc}")
    if reason is not None:
        return Checked(actual, Result.CLAMPED, f"{field.name}: {reason}")
    return Checked(actual, Result.APPLIED)


def _check(ctype: CType, field: Field, value: Value) -> tuple[Value, str | None]:
    if isinstance(ctype, Scalar):
        return _scalar(ctype.prim, field, value)
    if isinstance(ctype, String):
        if not isinstance(value, str):
            raise _Refused(f"{value!r} is not text")
        return (value[: ctype.length], "text truncated") if len(value) > ctype.length else (value, None)
    if isinstance(ctype, Array):
        if not isinstance(value, tuple):
            raise _Refused(f"{value!r} is not an array")
        out: list[Value] = []
        why: str | None = None
        for item in value:
            got, reason = _check(ctype.element, field, item)
            out.append(got)
            why = why or reason
        return tuple(out), why
    raise _Refused(f"commands of type {ctype} are not supported")


def _scalar(prim: Prim, field: Field, value: Value) -> tuple[Value, str | None]:
    if prim is Prim.BOOL:
        if isinstance(value, bool | int) or (isinstance(value, float) and math.isfinite(value)):
            return bool(value), None
        raise _Refused(f"{value!r} is not a boolean")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Refused(f"{value!r} is not a number")
    if isinstance(value, float) and not math.isfinite(value):
        raise _Refused(f"{value!r} is not a finite number")
    x: int | float = value
    reason = None
    low, high = field_bounds(prim, field)
    if (low is not None and x < low) or (high is not None and x > high):
        shown_low = "-inf" if field.minimum is None else field.minimum
        bounds = f"[{shown_low}, {'inf' if field.maximum is None else field.maximum}]"
        if field.on_range is OnRange.REFUSE:
            raise _Refused(f"{value!r} is outside {bounds}")
        x = min(max(x, low if low is not None else x), high if high is not None else x)
        reason = f"{value!r} clamped to {x!r} (range {bounds})"
    if prim.is_float:
        return float(x), reason
    n = round_half_away(x) if isinstance(x, float) else x
    lo, hi = prim.int_range
    if not lo <= n <= hi:
        raise _Refused(f"{value!r} does not fit {prim.value} ({lo}..{hi})")
    return n, reason
