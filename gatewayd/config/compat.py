"""Whether a wire encoding can carry what a field's C type needs, after scale and offset.

Reads (`from:`) must turn every raw value the encoding can hold, times scale plus offset, into a value the type
holds: so an integer type takes only integer encodings with integer scale and offset, and a range that fits.
Writes (`to:`) must turn every command the field accepts (its min..max, else its type's range) into a raw
value the encoding holds; float types without min/max are left to the runtime, which refuses what does not fit.
8-bit types on a 16-bit register are exempt from range checks: a register is the narrowest wire unit.
All arithmetic is exact (Fractions), so 64-bit ranges compare correctly.
"""

from __future__ import annotations

from fractions import Fraction

from gatewayd.model import Array, CType, Encoding, Prim, Scalar, String, StructType, Time

FLT_MAX = Fraction(340282346638528859811704183484516925440)

_ENCODING_RANGE: dict[Encoding, tuple[int, int]] = {
    Encoding.INT16: (-(1 << 15), (1 << 15) - 1),
    Encoding.UINT16: (0, (1 << 16) - 1),
    Encoding.INT32: (-(1 << 31), (1 << 31) - 1),
    Encoding.UINT32: (0, (1 << 32) - 1),
    Encoding.INT64: (-(1 << 63), (1 << 63) - 1),
    Encoding.UINT64: (0, (1 << 64) - 1),
    Encoding.BIT: (0, 1),
}

# (which key the problem is about: "encoding", "scale" or "offset"; the message)
Finding = tuple[str, str]


def element(ctype: CType) -> CType:
    """An array's element type; any other type itself."""
    return ctype.element if isinstance(ctype, Array) else ctype


def numeric_prim(ctype: CType | None) -> Prim | None:
    """The Prim of a numeric field (or array element); None for BOOL, strings, TIME and structs."""
    if ctype is None:
        return None
    inner = element(ctype)
    if isinstance(inner, Scalar) and inner.prim is not Prim.BOOL:
        return inner.prim
    return None


def encoding_range(encoding: Encoding) -> tuple[int, int] | None:
    """Inclusive raw range of an integer encoding; None for float and string encodings."""
    return _ENCODING_RANGE.get(encoding)


def kind_problem(ctype: CType, encoding: Encoding) -> str | None:
    """Encodings that cannot carry a type at all, whatever the direction (a float in a string, ...)."""
    inner = element(ctype)
    if isinstance(inner, String):
        if encoding is not Encoding.STRING:
            return f"a STRING field needs encoding string, not {encoding.value}"
        return None
    if isinstance(inner, Time | StructType):
        return None
    assert isinstance(inner, Scalar)
    if inner.prim is Prim.BOOL:
        if encoding.is_float or encoding is Encoding.STRING:
            return f"a BOOL field takes encoding bit or an integer encoding, not {encoding.value}"
        return None
    if encoding is Encoding.STRING:
        return f"encoding string needs a STRING field, not {inner.prim.value}"
    if encoding is Encoding.BIT:
        return f"encoding bit needs a BOOL field, not {inner.prim.value}"
    return None


def round_half_away(x: Fraction) -> int:
    """Round to the nearest integer, halves away from zero, as the codec rounds commands."""
    whole = (abs(x) + Fraction(1, 2)).__floor__()
    return whole if x >= 0 else -whole


def _show(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{float(x):g}"


def read_problems(prim: Prim, encoding: Encoding, scale: Fraction, offset: Fraction) -> list[Finding]:
    """Why `raw * scale + offset` read in this encoding may not fit the type (empty when it always fits)."""
    if prim is Prim.BOOL or encoding in (Encoding.BIT, Encoding.STRING):
        return []
    if prim.is_float:
        if prim is Prim.REAL and encoding is Encoding.FLOAT64:
            return [("encoding", "float64 values do not fit REAL (float32); use LREAL or encoding float32")]
        return []
    if encoding.is_float:
        return [("encoding", f"{encoding.value} values have fractions; {prim.value} holds integers (use REAL)")]
    found: list[Finding] = []
    if scale.denominator != 1:
        found.append(("scale", f"scale {_show(scale)} makes fractions; {prim.value} holds integers (use REAL)"))
    if offset.denominator != 1:
        found.append(("offset", f"offset {_show(offset)} makes fractions; {prim.value} holds integers (use REAL)"))
    if found or (prim.size == 1 and encoding.words == 1):
        return found
    raw_lo, raw_hi = _ENCODING_RANGE[encoding]
    lo, hi = sorted((raw_lo * scale + offset, raw_hi * scale + offset))
    type_lo, type_hi = prim.int_range
    if type_lo <= lo and hi <= type_hi:
        return []
    values = f"{encoding.value} values {raw_lo}..{raw_hi}"
    if scale != 1 or offset != 0:
        values += f" become {_show(lo)}..{_show(hi)} after scale {_show(scale)} and offset {_show(offset)}, which"
    return [("encoding", f"{values} do not fit {prim.value} ({type_lo}..{type_hi})")]


def write_problems(
    prim: Prim,
    encoding: Encoding,
    scale: Fraction,
    offset: Fraction,
    minimum: Fraction | None,
    maximum: Fraction | None,
) -> list[Finding]:
    """Why some accepted command `(value - offset) / scale` may not fit the encoding (empty when all fit)."""
    raw_range = _ENCODING_RANGE.get(encoding)
    if raw_range is None or prim is Prim.BOOL or (prim.size == 1 and encoding.words == 1):
        return []
    if prim.is_float:
        lo, hi = minimum, maximum
    else:
        type_lo, type_hi = prim.int_range
        lo = minimum if minimum is not None else Fraction(type_lo)
        hi = maximum if maximum is not None else Fraction(type_hi)
    ends = [round_half_away((v - offset) / scale) for v in (lo, hi) if v is not None]
    enc_lo, enc_hi = raw_range
    if all(enc_lo <= r <= enc_hi for r in ends):
        return []
    shown = f"{_show(lo) if lo is not None else '-inf'}..{_show(hi) if hi is not None else 'inf'}"
    raws = "..".join(str(r) for r in sorted(ends))
    return [
        (
            "encoding",
            f"{prim.value} commands {shown} need raw values {raws}, which {encoding.value} "
            f"({enc_lo}..{enc_hi}) cannot hold; narrow them with min/max or use a wider encoding",
        )
    ]
