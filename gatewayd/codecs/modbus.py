"""Modbus register codec: plan coalesced reads/writes, decode registers to field values, encode commands.

Pure functions only. Registers are 16-bit unsigned ints; bits (coils, discrete inputs) are 0/1 ints. How one
raw value sits in registers (encodings, byte and word order) is `gatewayd.codecs.modbus_raw`; this module adds
types on top: scale and offset, arrays, structs, ROS time, range checks and request planning.

ROS time is two uint32 (secs, then nsecs) = 4 registers, each with the register's byte and word order.
Struct members' Register addresses are relative to the field's address; a member's `table` is ignored (the
field's own table applies) and members are decoded with their own encoding and scale 1.

(About 450 lines, over the 400 budget on purpose: decode and encode mirror each other over the same type
walk and share its helpers; apart, each half would import the other's internals.)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

from gatewayd.codecs.modbus_raw import encoding_range, pack_raw, string_of, unpack_raw
from gatewayd.errors import EncodeError
from gatewayd.model import (
    Array,
    CType,
    Encoding,
    Field,
    Member,
    OnRange,
    Order,
    Prim,
    Register,
    Result,
    Scalar,
    String,
    StructType,
    Table,
    Time,
    Value,
    WriteFc,
)

__all__ = [
    "MAX_READ_BITS",
    "MAX_READ_REGISTERS",
    "MAX_WRITE_BITS",
    "MAX_WRITE_REGISTERS",
    "Encoded",
    "ReadRequest",
    "RegisterImage",
    "WriteRequest",
    "decode",
    "encode",
    "encoding_range",
    "member_register",
    "pack_raw",
    "plan_reads",
    "plan_writes",
    "round_half_away",
    "span",
    "to_prim",
    "type_span",
    "unpack_raw",
]

# Protocol limits (Modbus Application Protocol v1.1b3).
MAX_READ_REGISTERS = 125
MAX_READ_BITS = 2000
MAX_WRITE_REGISTERS = 123
MAX_WRITE_BITS = 1968

FLT_MAX = 3.4028234663852886e38

_TABLE_ORDER = {t: i for i, t in enumerate(Table)}


@dataclass(frozen=True, slots=True)
class ReadRequest:
    """One read function call: `count` registers or bits from `address` of `table`."""

    table: Table
    address: int
    count: int


@dataclass(frozen=True, slots=True)
class WriteRequest:
    """One write function call. `single` selects FC5/FC6 (one value) instead of FC15/FC16."""

    table: Table
    address: int
    values: tuple[int, ...]
    single: bool = False


# What a poll read: (table, address) -> register word or bit (0/1).
RegisterImage = Mapping[tuple[Table, int], int]


@dataclass(frozen=True, slots=True)
class Encoded:
    """A command value made ready for the wire.

    `words` maps (table, address) to what must be written; empty when `result` is REFUSED. `value` is the
    engineering value that will actually reach the device (the clamped one when CLAMPED).
    """

    words: Mapping[tuple[Table, int], int]
    result: Result
    value: Value | None
    reason: str | None = None


# ---------------------------------------------------------------------------------------------------------------
# Spans and read plans


def span(field: Field) -> int:
    """Wire units (registers or bits) the field's `source`/`target` covers, arrays and structs included."""
    return type_span(field.type, _wire(field))


def type_span(ctype: CType, register: Register) -> int:
    """Wire units one value of `ctype` occupies when mapped at `register` (its table and encoding)."""
    if isinstance(ctype, Array):
        return ctype.count * type_span(ctype.element, register)
    if isinstance(ctype, StructType):
        return ctype.span or _struct_extent(ctype, register)
    if register.table.is_bits:
        if isinstance(ctype, String | Time):
            kind = type(ctype).__name__
            raise ValueError(f"a {kind} cannot be mapped to bits of the {register.table.value} table")
        return 1
    if isinstance(ctype, Time):
        return 4
    if isinstance(ctype, String) or register.encoding is Encoding.STRING:
        return register.count
    return register.encoding.words


def _struct_extent(ctype: StructType, register: Register) -> int:
    base = replace(register, address=0)
    extent = 0
    for m in ctype.members:
        reg = member_register(m, base)
        extent = max(extent, reg.address + type_span(m.type, reg))
    return extent


def member_register(member: Member, base: Register) -> Register:
    """Where a struct member lives for an instance at `base`: its relative address added, the base's table."""
    if member.source is None:
        raise ValueError(f"struct member {member.name!r} has no wire mapping")
    return replace(member.source, table=base.table, address=base.address + member.source.address)


def _wire(field: Field) -> Register:
    register = field.source or field.target
    if register is None:
        raise ValueError(f"field {field.name!r} has neither `from` nor `to`")
    return register


def plan_reads(
    fields: Sequence[Field],
    *,
    max_gap: int,
    max_registers: int = MAX_READ_REGISTERS,
    max_bits: int = MAX_READ_BITS,
) -> tuple[ReadRequest, ...]:
    """Fewest read requests covering every field's `source`, bridging gaps of at most `max_gap` units.

    Requests come per table in the order coil, discrete, input, holding, each sorted by address; a field
    longer than the protocol limit is split over several requests.
    """
    spans: dict[Table, list[tuple[int, int]]] = {}
    for f in fields:
        if f.source is not None:
            start = f.source.address
            spans.setdefault(f.source.table, []).append((start, start + type_span(f.type, f.source)))
    plan: list[ReadRequest] = []
    for table in sorted(spans, key=_TABLE_ORDER.__getitem__):
        limit = max_bits if table.is_bits else max_registers
        for start, end in _coalesce(sorted(spans[table]), max_gap, limit):
            plan.append(ReadRequest(table, start, end - start))
    return tuple(plan)


def _coalesce(spans: Sequence[tuple[int, int]], max_gap: int, limit: int) -> list[tuple[int, int]]:
    # Greedy over spans sorted by start: extend the open request while the gap is small enough and the
    # request stays within the limit; a span longer than the limit is cut into limit-sized pieces first.
    pieces = sorted((a, min(a + limit, end)) for start, end in spans for a in range(start, end, limit))
    merged: list[tuple[int, int]] = []
    for start, end in pieces:
        if merged:
            open_start, open_end = merged[-1]
            if start - open_end <= max_gap and max(open_end, end) - open_start <= limit:
                merged[-1] = (open_start, max(open_end, end))
                continue
        merged.append((start, end))
    return merged


# ---------------------------------------------------------------------------------------------------------------
# Decoding


def decode(field: Field, image: RegisterImage) -> Value:
    """The field's engineering value from a register image (`raw * scale + offset`, per element).

    Integer C types get the value rounded (half away from zero) and saturated to the type's range (NaN
    reads as 0); REAL saturates to ±inf beyond float32; BOOL is "nonzero"; STRING is text cut to the
    type's length; Time is (secs, nsecs); arrays are tuples; structs are dicts.
    """
    if field.source is None:
        raise ValueError(f"field {field.name!r} has no `from`")
    return _decode(field.type, field.source, field.scale, field.offset, image)


def decoder(field: Field) -> Callable[[RegisterImage], Value]:
    """`decode` for one field, prepared once: the runtime calls it every poll, so the type walk, the register
    arithmetic and the struct formats are done here, for arrays and structs element by element too."""
    if field.source is None:
        raise ValueError(f"field {field.name!r} has no `from`")
    return _compile(field.type, field.source, field.scale, field.offset)


Decoder = Callable[[RegisterImage], Value]


def _compile(ctype: CType, reg: Register, scale: float, offset: float) -> Decoder:
    """What `_decode(ctype, reg, scale, offset, image)` computes, as a closure over everything but the image."""
    if isinstance(ctype, Scalar):
        return _scalar_decoder(ctype.prim, reg, scale, offset)
    if isinstance(ctype, Array):
        step = type_span(ctype.element, reg)
        parts = tuple(_compile(ctype.element, replace(reg, address=reg.address + i * step), scale, offset)
                      for i in range(ctype.count))

        def array(image: RegisterImage) -> Value:
            return tuple([part(image) for part in parts])

        return array
    if isinstance(ctype, StructType):
        members = tuple((m.name, _compile(m.type, member_register(m, reg), 1.0, 0.0)) for m in ctype.members)

        def struct_(image: RegisterImage) -> Value:
            return {name: part(image) for name, part in members}

        return struct_
    keys = tuple((reg.table, reg.address + i) for i in range(type_span(ctype, reg)))
    if isinstance(ctype, Time):
        half = replace(reg, encoding=Encoding.UINT32)

        def time_(image: RegisterImage) -> Value:
            words = [image[k] for k in keys]
            return (int(unpack_raw(half, words[:2])), int(unpack_raw(half, words[2:])))

        return time_
    length = ctype.length

    def text(image: RegisterImage) -> Value:
        return string_of([image[k] for k in keys], reg)[:length]

    return text


def _scalar_decoder(prim: Prim, reg: Register, scale: float, offset: float) -> Decoder:
    keys = tuple((reg.table, reg.address + i) for i in range(type_span(Scalar(prim), reg)))
    fast = _numeric_fast_path(reg, prim, scale, offset, keys)
    if fast is not None:
        return fast
    if (reg.encoding is Encoding.BIT and prim is Prim.BOOL and reg.bit is not None and not reg.table.is_bits
            and scale == 1 and offset == 0):
        key, bit = keys[0], reg.bit

        def register_bit(image: RegisterImage) -> Value:
            return (image[key] >> bit) & 1 != 0

        return register_bit

    def scalar(image: RegisterImage) -> Value:
        return to_prim(prim, unpack_raw(reg, [image[k] for k in keys]), scale, offset)

    return scalar


def _numeric_fast_path(
    reg: Register, prim: Prim, scale: float, offset: float, keys: tuple[tuple[Table, int], ...]
) -> Callable[[RegisterImage], Value] | None:
    """Numeric scalars without the per-poll type walk: a coil/discrete BOOL directly; a numeric encoding
    assembled with one struct call, then unscaled integer-into-integer taken as is (the map's checks guarantee
    the encoding's range fits the type; saturation stays as a guard), everything else through to_prim."""
    if reg.encoding is Encoding.BIT and reg.table.is_bits and prim is Prim.BOOL:
        (key,) = keys

        def bit(image: RegisterImage) -> Value:
            return image[key] != 0

        return bit
    if reg.encoding not in _NUM_FORMATS:
        return None
    words_fmt = struct.Struct((">" if reg.byte_order is Order.BIG else "<") + "H" * len(keys))
    value_fmt = struct.Struct(">" + _NUM_FORMATS[reg.encoding])
    ordered = keys if reg.word_order is Order.BIG else tuple(reversed(keys))
    pack_words, unpack_value = words_fmt.pack, value_fmt.unpack
    if not reg.encoding.is_float and not prim.is_float and prim is not Prim.BOOL and scale == 1 and offset == 0:
        low, high = prim.int_range

        def integer(image: RegisterImage) -> Value:
            v: int = unpack_value(pack_words(*[image[k] for k in ordered]))[0]
            return v if low <= v <= high else min(max(v, low), high)

        return integer

    def number(image: RegisterImage) -> Value:
        return to_prim(prim, unpack_value(pack_words(*[image[k] for k in ordered]))[0], scale, offset)

    return number


# struct format of each numeric encoding, big-endian over the assembled bytes.
_NUM_FORMATS: dict[Encoding, str] = {
    Encoding.INT16: "h", Encoding.UINT16: "H", Encoding.INT32: "i", Encoding.UINT32: "I",
    Encoding.INT64: "q", Encoding.UINT64: "Q", Encoding.FLOAT32: "f", Encoding.FLOAT64: "d",
}


def _decode(ctype: CType, reg: Register, scale: float, offset: float, image: RegisterImage) -> Value:
    if isinstance(ctype, Scalar):
        words = [image[(reg.table, reg.address + i)] for i in range(type_span(ctype, reg))]
        return to_prim(ctype.prim, unpack_raw(reg, words), scale, offset)
    if isinstance(ctype, Array):
        step = type_span(ctype.element, reg)
        return tuple(
            _decode(ctype.element, replace(reg, address=reg.address + i * step), scale, offset, image)
            for i in range(ctype.count)
        )
    if isinstance(ctype, StructType):
        return {m.name: _decode(m.type, member_register(m, reg), 1.0, 0.0, image) for m in ctype.members}
    words = [image[(reg.table, reg.address + i)] for i in range(type_span(ctype, reg))]
    if isinstance(ctype, Time):
        half = replace(reg, encoding=Encoding.UINT32)
        return (int(unpack_raw(half, words[:2])), int(unpack_raw(half, words[2:])))
    text = string_of(words, reg)
    return text[: ctype.length]


def to_prim(prim: Prim, raw: int | float | str | bool, scale: float = 1.0, offset: float = 0.0) -> Value:
    """A raw wire value as the Python value of C type `prim`, after `raw * scale + offset`."""
    if isinstance(raw, str):
        raise ValueError(f"a {prim.value} cannot hold the string {raw!r}")
    x = _scaled(raw, scale, offset)
    if prim is Prim.BOOL:
        return x == x and x != 0  # NaN is not "on"
    if prim.is_float:
        f = float(x)
        if prim is Prim.REAL and math.isfinite(f) and abs(f) > FLT_MAX:
            f = math.copysign(math.inf, f)
        return f
    low, high = prim.int_range
    if isinstance(x, float):
        if math.isnan(x):
            return 0
        if math.isinf(x):
            return high if x > 0 else low
        x = round_half_away(x)
    return min(max(int(x), low), high)


def _scaled(raw: int | float, scale: float, offset: float) -> int | float:
    # Integer raw values with integral scale and offset stay exact (a uint64 does not survive a float).
    if isinstance(raw, int) and float(scale).is_integer() and float(offset).is_integer():
        return int(raw) * int(scale) + int(offset)
    return raw * scale + offset


_F32 = struct.Struct("=f")


def field_bounds(prim: Prim, field: Field) -> tuple[int | float | None, int | float | None]:
    """The field's `min`/`max` in the field's own type: a REAL's as float32, so `max: 3.14` admits the 3.14 a
    REAL field holds (3.1400001 as a double) instead of refusing the map's own maximum."""
    low, high = field.minimum, field.maximum
    if prim is not Prim.REAL:
        return low, high
    return _as_f32(low), _as_f32(high)


def _as_f32(x: int | float | None) -> int | float | None:
    if x is None or not math.isfinite(x) or abs(x) > FLT_MAX:
        return x
    return float(_F32.unpack(_F32.pack(x))[0])


def round_half_away(x: float) -> int:
    """Round to the nearest integer, halves away from zero (2.5 -> 3, -2.5 -> -3), as PLC engineers expect."""
    return math.floor(x + 0.5) if x >= 0 else -math.floor(-x + 0.5)


# ---------------------------------------------------------------------------------------------------------------
# Encoding commands


def encode(field: Field, value: Value) -> Encoded:
    """Invert scale/offset, round, range-check (min/max with on_range, then the encoding) a command value.

    REFUSED (no words, `reason` says why) for: NaN/inf, a value outside min/max with `on_range: refuse`, a
    raw value the wire encoding cannot hold (whatever `on_range` says), a BOOL mapped to one `bit` of a
    register (FC6/FC16 write whole registers), text that is not Latin-1, and struct types (not supported
    yet). CLAMPED when min/max clamped the value or a string was truncated; APPLIED otherwise.
    """
    if field.target is None:
        raise ValueError(f"field {field.name!r} has no `to`")
    words: dict[tuple[Table, int], int] = {}
    try:
        actual, reason = _encode(field.type, field.target, field, value, words)
    except EncodeError as exc:
        return Encoded({}, Result.REFUSED, None, f"{field.name}: {exc}")
    if reason is not None:
        return Encoded(words, Result.CLAMPED, actual, f"{field.name}: {reason}")
    return Encoded(words, Result.APPLIED, actual)


def _encode(
    ctype: CType, reg: Register, field: Field, value: Value, words: dict[tuple[Table, int], int]
) -> tuple[Value, str | None]:
    """Put `value` into `words`; returns the value that reaches the device and a clamp reason (or None)."""
    if isinstance(ctype, Scalar):
        return _encode_scalar(ctype.prim, reg, field, value, words)
    if isinstance(ctype, String):
        return _encode_string(ctype, reg, value, words)
    if isinstance(ctype, Time):
        return _encode_time(reg, value, words)
    if isinstance(ctype, Array):
        return _encode_array(ctype, reg, field, value, words)
    raise EncodeError(f"commands of struct type {ctype.name} are not supported")


def _put(words: dict[tuple[Table, int], int], reg: Register, packed: Sequence[int]) -> None:
    for i, w in enumerate(packed):
        words[(reg.table, reg.address + i)] = w


def _encode_scalar(
    prim: Prim, reg: Register, field: Field, value: Value, words: dict[tuple[Table, int], int]
) -> tuple[Value, str | None]:
    x = _number(value)
    if prim is Prim.BOOL or reg.table.is_bits or reg.encoding is Encoding.BIT:
        if not reg.table.is_bits and reg.encoding is Encoding.BIT and reg.bit is not None:
            raise EncodeError(
                f"cannot write bit {reg.bit} of holding register {reg.address} alone (FC6/FC16 write whole "
                "registers); map the command to a coil or a whole register"
            )
        flag = x != 0
        if reg.table.is_bits or reg.encoding is Encoding.BIT:
            packed: tuple[int, ...] = (int(flag),)
        else:
            packed = pack_raw(reg, float(flag) if reg.encoding.is_float else int(flag))
        _put(words, reg, packed)
        return to_prim(prim, int(flag)), None
    reason = None
    low, high = field_bounds(prim, field)
    if (low is not None and x < low) or (high is not None and x > high):
        shown_low = "-inf" if field.minimum is None else field.minimum
        bounds = f"[{shown_low}, {'inf' if field.maximum is None else field.maximum}]"
        if field.on_range is OnRange.REFUSE:
            raise EncodeError(f"{value!r} is outside {bounds}")
        clamped = min(max(x, low if low is not None else x), high if high is not None else x)
        reason = f"{value!r} clamped to {clamped!r} (range {bounds})"
        x = clamped
    raw = _unscale(x, field.scale, field.offset, reg.encoding)
    packed = pack_raw(reg, raw)
    _put(words, reg, packed)
    return to_prim(prim, unpack_raw(reg, packed), field.scale, field.offset), reason


def _number(value: Value) -> int | float:
    if isinstance(value, bool | int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise EncodeError(f"{value!r} is not a finite number")
        return value
    raise EncodeError(f"{value!r} is not a number")


def _unscale(x: int | float, scale: float, offset: float, encoding: Encoding) -> int | float:
    """The raw wire value for engineering value `x`: (x - offset) / scale, rounded for integer encodings."""
    if encoding.is_float:
        raw = (x - offset) / scale
        if not math.isfinite(raw):
            raise EncodeError(f"{x!r} scales to {raw!r}")
        return float(raw)
    if isinstance(x, int) and float(scale).is_integer() and float(offset).is_integer():
        numerator, denominator = x - int(offset), int(scale)
        if numerator % denominator == 0:
            return numerator // denominator
    raw = (x - offset) / scale
    if not math.isfinite(raw):
        raise EncodeError(f"{x!r} scales to {raw!r}")
    return round_half_away(raw)


def _encode_string(
    ctype: String, reg: Register, value: Value, words: dict[tuple[Table, int], int]
) -> tuple[Value, str | None]:
    if not isinstance(value, str):
        raise EncodeError(f"{value!r} is not text")
    if reg.table.is_bits:
        raise EncodeError(f"text cannot be written to the {reg.table.value} table")
    sreg = replace(reg, encoding=Encoding.STRING)
    packed = pack_raw(sreg, value)
    _put(words, sreg, packed)
    actual = string_of(packed, sreg)[: ctype.length]
    if actual != value.rstrip("\0"):
        return actual, f"truncated to {len(actual)} characters ({reg.count} registers)"
    return actual, None


def _encode_time(reg: Register, value: Value, words: dict[tuple[Table, int], int]) -> tuple[Value, str | None]:
    if not (isinstance(value, tuple | list) and len(value) == 2):
        raise EncodeError(f"{value!r} is not (secs, nsecs)")
    secs, nsecs = (_number(v) for v in value)
    half = replace(reg, encoding=Encoding.UINT32)
    packed = pack_raw(half, secs) + pack_raw(half, nsecs)  # refuses fractions and values outside uint32
    secs, nsecs = int(secs), int(nsecs)
    _put(words, reg, packed)
    return (secs, nsecs), None


def _encode_array(
    ctype: Array, reg: Register, field: Field, value: Value, words: dict[tuple[Table, int], int]
) -> tuple[Value, str | None]:
    if not isinstance(value, tuple | list) or len(value) != ctype.count:
        raise EncodeError(f"{ctype.count} elements needed, got {value!r}")
    step = type_span(ctype.element, reg)
    actual: list[Value] = []
    reason = None
    for i, element in enumerate(value):
        try:
            got, why = _encode(ctype.element, replace(reg, address=reg.address + i * step), field, element, words)
        except EncodeError as exc:
            raise EncodeError(f"[{i}] {exc}") from None
        actual.append(got)
        if why is not None and reason is None:
            reason = f"[{i}] {why}"
    return tuple(actual), reason


# ---------------------------------------------------------------------------------------------------------------
# Write plans


def plan_writes(
    words: Mapping[tuple[Table, int], int],
    *,
    write_fc: WriteFc,
    max_registers: int = MAX_WRITE_REGISTERS,
    max_bits: int = MAX_WRITE_BITS,
) -> tuple[WriteRequest, ...]:
    """Fewest write requests for these words: contiguous runs coalesced, FC chosen per `write_fc`.

    `single`: one FC5/FC6 per word. `multiple`: always FC15/FC16, even for one word. `auto`: FC5/FC6 for
    a run of one, FC15/FC16 otherwise. Gaps are never bridged (that would overwrite what lies between).
    """
    by_table: dict[Table, list[int]] = {}
    for table, address in words:
        if not table.writable:
            raise ValueError(f"the {table.value} table is read-only")
        by_table.setdefault(table, []).append(address)
    plan: list[WriteRequest] = []
    for table in sorted(by_table, key=_TABLE_ORDER.__getitem__):
        limit = 1 if write_fc is WriteFc.SINGLE else (max_bits if table.is_bits else max_registers)
        for start, end in _runs(sorted(by_table[table]), limit):
            values = tuple(words[(table, a)] for a in range(start, end))
            single = write_fc is WriteFc.SINGLE or (write_fc is WriteFc.AUTO and len(values) == 1)
            plan.append(WriteRequest(table, start, values, single))
    return tuple(plan)


def _runs(addresses: Sequence[int], limit: int) -> list[tuple[int, int]]:
    runs: list[tuple[int, int]] = []
    for a in addresses:
        if runs and runs[-1][1] == a and a - runs[-1][0] < limit:
            runs[-1] = (runs[-1][0], a + 1)
        else:
            runs.append((a, a + 1))
    return runs
