"""The Modbus register codec: raw encodings, spans, read/write plans, decode and encode of field values."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gatewayd.codecs.modbus import (
    MAX_READ_BITS,
    MAX_READ_REGISTERS,
    ReadRequest,
    WriteRequest,
    decode,
    encode,
    encoding_range,
    pack_raw,
    plan_reads,
    plan_writes,
    span,
    unpack_raw,
)
from gatewayd.errors import EncodeError
from gatewayd.model import (
    Array,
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
    WriteFc,
)

H, IR, C, D = Table.HOLDING, Table.INPUT, Table.COIL, Table.DISCRETE
INTEGER_ENCODINGS = [
    Encoding.INT16,
    Encoding.UINT16,
    Encoding.INT32,
    Encoding.UINT32,
    Encoding.INT64,
    Encoding.UINT64,
]
orders = st.sampled_from(list(Order))


def reg(table: Table, address: int, encoding: Encoding, **kw: object) -> Register:
    return Register(table, address, encoding, **kw)  # type: ignore[arg-type]


def image_of(register: Register, words: tuple[int, ...]) -> dict[tuple[Table, int], int]:
    return {(register.table, register.address + i): w for i, w in enumerate(words)}


# -- raw encodings -------------------------------------------------------------------------------------------


@given(st.data(), st.sampled_from(INTEGER_ENCODINGS), orders, orders)
def test_integer_round_trip(data: st.DataObject, encoding: Encoding, byte_order: Order, word_order: Order) -> None:
    """Every integer in an encoding's range survives pack_raw/unpack_raw in every byte and word order."""
    low, high = encoding_range(encoding)
    value = data.draw(st.integers(low, high))
    r = reg(H, 0, encoding, byte_order=byte_order, word_order=word_order)
    words = pack_raw(r, value)
    assert len(words) == encoding.words and all(0 <= w <= 0xFFFF for w in words)
    assert unpack_raw(r, words) == value


@given(st.floats(width=32), orders, orders)
def test_float32_round_trip(value: float, byte_order: Order, word_order: Order) -> None:
    """Every float32 (NaN and infinities included) survives pack/unpack in every byte and word order."""
    r = reg(H, 0, Encoding.FLOAT32, byte_order=byte_order, word_order=word_order)
    back = unpack_raw(r, pack_raw(r, value))
    assert back == value or (math.isnan(value) and math.isnan(float(back)))


@given(st.floats(), orders, orders)
def test_float64_round_trip(value: float, byte_order: Order, word_order: Order) -> None:
    """Every float64 survives pack/unpack in every byte and word order."""
    r = reg(H, 0, Encoding.FLOAT64, byte_order=byte_order, word_order=word_order)
    back = unpack_raw(r, pack_raw(r, value))
    assert back == value or (math.isnan(value) and math.isnan(float(back)))


latin1 = st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20)


@given(latin1, st.integers(1, 12), orders)
def test_string_round_trip(text: str, count: int, byte_order: Order) -> None:
    """A Latin-1 string comes back as written, cut to two characters per register, trailing NULs gone."""
    r = reg(H, 0, Encoding.STRING, count=count, byte_order=byte_order)
    words = pack_raw(r, text)
    assert len(words) == count
    assert unpack_raw(r, words) == text[: 2 * count]


@given(st.booleans(), st.integers(0, 15))
def test_bit_round_trip(flag: bool, bit: int) -> None:
    """A bit survives as a coil, as a register without `bit` and as one bit of a register."""
    for r in (reg(C, 0, Encoding.BIT), reg(H, 0, Encoding.BIT), reg(H, 0, Encoding.BIT, bit=bit)):
        assert unpack_raw(r, pack_raw(r, flag)) is flag


@pytest.mark.parametrize(
    ("byte_order", "word_order", "words"),
    [
        (Order.BIG, Order.BIG, (0x3F80, 0x0000)),
        (Order.BIG, Order.LITTLE, (0x0000, 0x3F80)),
        (Order.LITTLE, Order.BIG, (0x803F, 0x0000)),
        (Order.LITTLE, Order.LITTLE, (0x0000, 0x803F)),
    ],
)
def test_float32_known_vectors(byte_order: Order, word_order: Order, words: tuple[int, ...]) -> None:
    """float32 1.0 is 0x3F800000: ABCD, CDAB, BADC and DCBA for the four orders."""
    assert pack_raw(reg(H, 0, Encoding.FLOAT32, byte_order=byte_order, word_order=word_order), 1.0) == words


def test_known_vectors_integers_and_strings() -> None:
    """Known words: int16 -1, uint32 0x12345678 big/little words, "AB" high byte first or low byte first."""
    assert pack_raw(reg(H, 0, Encoding.INT16), -1) == (0xFFFF,)
    assert pack_raw(reg(H, 0, Encoding.UINT32), 0x12345678) == (0x1234, 0x5678)
    assert pack_raw(reg(H, 0, Encoding.UINT32, word_order=Order.LITTLE), 0x12345678) == (0x5678, 0x1234)
    assert pack_raw(reg(H, 0, Encoding.INT64), 1) == (0, 0, 0, 1)
    assert pack_raw(reg(H, 0, Encoding.STRING, count=2), "ABC") == (0x4142, 0x4300)
    assert pack_raw(reg(H, 0, Encoding.STRING, count=2, byte_order=Order.LITTLE), "AB") == (0x4241, 0x0000)
    assert unpack_raw(reg(H, 0, Encoding.BIT, bit=3), (0b1000,)) is True
    assert pack_raw(reg(H, 0, Encoding.BIT, bit=3), True) == (0b1000,)


@pytest.mark.parametrize(
    ("encoding", "value"),
    [
        (Encoding.INT16, 32768),
        (Encoding.INT16, -32769),
        (Encoding.UINT16, -1),
        (Encoding.UINT32, 1 << 32),
        (Encoding.UINT64, -1),
        (Encoding.INT16, 1.5),
        (Encoding.FLOAT32, 1e39),
        (Encoding.STRING, 5),
        (Encoding.INT32, "text"),
    ],
)
def test_pack_raw_refuses_what_does_not_fit(encoding: Encoding, value: object) -> None:
    """pack_raw raises EncodeError for values outside the encoding's range or of the wrong kind."""
    with pytest.raises(EncodeError):
        pack_raw(reg(H, 0, encoding, count=2), value)  # type: ignore[arg-type]


def test_string_not_latin1_is_refused() -> None:
    """Text outside Latin-1 cannot be put into registers."""
    with pytest.raises(EncodeError):
        pack_raw(reg(H, 0, Encoding.STRING, count=4), "snow ☃")


# -- spans -------------------------------------------------------------------------------------------------


POSE = StructType(
    "POSE",
    (
        Member("x", Scalar(Prim.REAL), Register(H, 0, Encoding.FLOAT32)),
        Member("y", Scalar(Prim.REAL), Register(IR, 2, Encoding.FLOAT32)),  # table ignored: relative to field
        Member("flags", Scalar(Prim.UINT), Register(H, 5, Encoding.UINT16)),
    ),
    span=6,
)


def test_span_of_every_kind() -> None:
    """Spans: scalars by encoding, strings by count, Time 4, arrays n x element, structs their span, bits 1."""
    assert span(Field("a", Scalar(Prim.DINT), source=reg(H, 0, Encoding.INT32))) == 2
    assert span(Field("b", String(16), source=reg(H, 0, Encoding.STRING, count=8))) == 8
    assert span(Field("c", Time(), source=reg(H, 0, Encoding.UINT32))) == 4
    assert span(Field("d", Array(Scalar(Prim.REAL), 0, 5), source=reg(IR, 0, Encoding.FLOAT32))) == 12
    assert span(Field("e", Array(Scalar(Prim.BOOL), 1, 10), source=reg(C, 0, Encoding.BIT))) == 10
    assert span(Field("f", Array(POSE, 0, 2), source=reg(H, 100, Encoding.UINT16))) == 18
    assert span(Field("g", Scalar(Prim.BOOL), target=reg(C, 3, Encoding.BIT))) == 1
    unsized = StructType("U", POSE.members)
    assert span(Field("h", unsized, source=reg(H, 0, Encoding.UINT16))) == 6


# -- read plans ----------------------------------------------------------------------------------------------


def scalar(name: str, table: Table, address: int, encoding: Encoding = Encoding.UINT16, **kw: object) -> Field:
    prim = Prim.BOOL if table.is_bits else Prim.UDINT
    return Field(name, Scalar(prim), source=reg(table, address, Encoding.BIT if table.is_bits else encoding, **kw))


def test_plan_reads_coalesces_across_small_gaps_only() -> None:
    """Fields within max_gap of each other share a request; a larger gap starts a new one."""
    fields = [scalar("a", H, 0), scalar("b", H, 5, Encoding.UINT32), scalar("c", H, 20)]
    assert plan_reads(fields, max_gap=4) == (ReadRequest(H, 0, 7), ReadRequest(H, 20, 1))  # gap 1..4 is 4
    assert plan_reads(fields, max_gap=13) == (ReadRequest(H, 0, 21),)
    assert plan_reads(fields, max_gap=3) == (ReadRequest(H, 0, 1), ReadRequest(H, 5, 2), ReadRequest(H, 20, 1))


def test_plan_reads_groups_by_table_in_fixed_order() -> None:
    """One table never shares a request with another; order is coil, discrete, input, holding."""
    fields = [scalar("h", H, 0), scalar("i", IR, 0), scalar("c", C, 0), scalar("d", D, 1), scalar("c2", C, 2)]
    assert plan_reads(fields, max_gap=8) == (
        ReadRequest(C, 0, 3),
        ReadRequest(D, 1, 1),
        ReadRequest(IR, 0, 1),
        ReadRequest(H, 0, 1),
    )


def test_plan_reads_respects_the_protocol_limits() -> None:
    """A request never exceeds 125 registers or 2000 bits; a field longer than that is split."""
    long_array = Field("a", Array(Scalar(Prim.REAL), 0, 99), source=reg(H, 0, Encoding.FLOAT32))  # 200 regs
    plan = plan_reads([long_array], max_gap=8)
    assert plan == (ReadRequest(H, 0, 125), ReadRequest(H, 125, 75))
    bits = Field("b", Array(Scalar(Prim.BOOL), 0, 2499), source=reg(C, 0, Encoding.BIT))
    assert plan_reads([bits], max_gap=8) == (ReadRequest(C, 0, 2000), ReadRequest(C, 2000, 500))
    near = [scalar("x", H, 0), scalar("y", H, 124), scalar("z", H, 125)]
    assert plan_reads(near, max_gap=200) == (ReadRequest(H, 0, 125), ReadRequest(H, 125, 1))


@given(
    st.lists(st.tuples(st.sampled_from(list(Table)), st.integers(0, 3000), st.integers(1, 300)), max_size=30),
    st.integers(0, 50),
)
def test_plan_reads_covers_every_field_within_limits(specs: list[tuple[Table, int, int]], max_gap: int) -> None:
    """Any set of fields: every unit of every field is read, and no request breaks a limit or mixes tables."""
    fields = []
    for n, (table, address, count) in enumerate(specs):
        encoding = Encoding.BIT if table.is_bits else Encoding.UINT16
        element = Scalar(Prim.BOOL if table.is_bits else Prim.UINT)
        fields.append(Field(f"f{n}", Array(element, 0, count - 1), source=reg(table, address, encoding)))
    plan = plan_reads(fields, max_gap=max_gap)
    covered = {(r.table, r.address + i) for r in plan for i in range(r.count)}
    for table, address, count in specs:
        assert all((table, address + i) in covered for i in range(count))
    for r in plan:
        assert 1 <= r.count <= (MAX_READ_BITS if r.table.is_bits else MAX_READ_REGISTERS)


# -- decode --------------------------------------------------------------------------------------------------


def test_decode_the_issue_example_fields() -> None:
    """The example map's fields decode: coil bool, float32 speed, uint32 count, scaled temperature, label."""
    image: dict[tuple[Table, int], int] = {(C, 0): 1, (H, 10): 0x3FC0, (H, 11): 0, (IR, 4): 1, (IR, 5): 2}
    image[(H, 20)] = 650
    image.update(
        image_of(reg(H, 30, Encoding.STRING, count=8), pack_raw(reg(H, 30, Encoding.STRING, count=8), "BELT-7"))
    )
    assert decode(Field("p", Scalar(Prim.BOOL), source=reg(C, 0, Encoding.BIT)), image) is True
    assert decode(Field("s", Scalar(Prim.REAL), source=reg(H, 10, Encoding.FLOAT32)), image) == 1.5
    assert decode(Field("n", Scalar(Prim.UDINT), source=reg(IR, 4, Encoding.UINT32)), image) == 65538
    temperature = Field("t", Scalar(Prim.LREAL), source=reg(H, 20, Encoding.INT16), scale=0.1, offset=-40)
    assert decode(temperature, image) == pytest.approx(25.0)
    assert decode(Field("l", String(16), source=reg(H, 30, Encoding.STRING, count=8)), image) == "BELT-7"


def test_decode_integer_types_round_and_saturate() -> None:
    """Integer C types get the rounded scaled value, saturated to the type; BOOL from a register is nonzero."""
    image = {(H, 0): 25, (H, 1): 0xFFFF, (H, 2): 0}
    assert (
        decode(Field("a", Scalar(Prim.INT), source=reg(H, 0, Encoding.UINT16), scale=0.1), image) == 3
    )  # 2.5 -> 3
    assert decode(Field("b", Scalar(Prim.SINT), source=reg(H, 1, Encoding.UINT16)), image) == 127
    assert decode(Field("c", Scalar(Prim.BOOL), source=reg(H, 1, Encoding.INT16)), image) is True
    assert decode(Field("d", Scalar(Prim.BOOL), source=reg(H, 2, Encoding.INT16)), image) is False
    assert decode(Field("e", Scalar(Prim.BOOL), source=reg(H, 1, Encoding.BIT, bit=15)), image) is True


def test_decode_uint64_stays_exact() -> None:
    """A uint64 with default scale is not squeezed through a float."""
    r = reg(H, 0, Encoding.UINT64)
    value = (1 << 64) - 1
    assert decode(Field("a", Scalar(Prim.ULINT), source=r), image_of(r, pack_raw(r, value))) == value


def test_decode_arrays_structs_and_time() -> None:
    """Arrays give tuples (scale per element), structs dicts at relative addresses, Time (secs, nsecs)."""
    joints = reg(IR, 0, Encoding.FLOAT32)
    image: dict[tuple[Table, int], int] = {}
    for i in range(3):
        image.update(image_of(reg(IR, 2 * i, Encoding.FLOAT32), pack_raw(joints, float(i))))
    arr = Field("j", Array(Scalar(Prim.LREAL), 0, 2), source=joints, scale=2.0, offset=1.0)
    assert decode(arr, image) == (1.0, 3.0, 5.0)

    base = reg(H, 100, Encoding.UINT16)
    image.update(image_of(reg(H, 100, Encoding.FLOAT32), pack_raw(reg(H, 0, Encoding.FLOAT32), 1.5)))
    image.update(image_of(reg(H, 102, Encoding.FLOAT32), pack_raw(reg(H, 0, Encoding.FLOAT32), -2.0)))
    image[(H, 104)] = 0
    image[(H, 105)] = 7
    assert decode(Field("p", POSE, source=base, scale=10.0), image) == {"x": 1.5, "y": -2.0, "flags": 7}

    stamp = reg(H, 200, Encoding.UINT32)
    image.update(image_of(stamp, pack_raw(stamp, 1_700_000_000) + pack_raw(stamp, 500)))
    assert decode(Field("t", Time(), source=stamp), image) == (1_700_000_000, 500)


def test_decode_bit_arrays() -> None:
    """An array on coils reads n consecutive bits."""
    image = {(C, 10 + i): v for i, v in enumerate((1, 0, 1, 1))}
    field = Field("a", Array(Scalar(Prim.BOOL), 0, 3), source=reg(C, 10, Encoding.BIT))
    assert decode(field, image) == (True, False, True, True)


# -- encode --------------------------------------------------------------------------------------------------


SETPOINT = Field(
    "speed_setpoint", Scalar(Prim.REAL), target=reg(H, 40, Encoding.FLOAT32), minimum=0, maximum=2.5, safe=0
)


def test_encode_in_range_is_applied() -> None:
    """A value inside min/max is written as is."""
    enc = encode(SETPOINT, 1.5)
    assert enc.result is Result.APPLIED and enc.value == 1.5
    assert enc.words == {(H, 40): 0x3FC0, (H, 41): 0}


def test_encode_clamps_or_refuses_outside_min_max() -> None:
    """on_range clamp brings the value into min/max (CLAMPED); refuse writes nothing (REFUSED)."""
    clamped = encode(SETPOINT, 3.0)
    assert clamped.result is Result.CLAMPED and clamped.value == 2.5 and clamped.reason
    assert clamped.words == {(H, 40): 0x4020, (H, 41): 0}
    refuse = Field("s", SETPOINT.type, target=SETPOINT.target, minimum=0, maximum=2.5, on_range=OnRange.REFUSE)
    refused = encode(refuse, -1)
    assert refused.result is Result.REFUSED and refused.words == {} and refused.value is None


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_encode_refuses_non_finite_even_with_clamp(bad: float) -> None:
    """NaN and infinities are always refused, whatever on_range says."""
    enc = encode(SETPOINT, bad)
    assert enc.result is Result.REFUSED and enc.words == {}


def test_encode_refuses_what_the_encoding_cannot_hold_even_with_clamp() -> None:
    """After inverting scale/offset, a raw value outside the encoding is refused, not clamped."""
    temp = Field("t", Scalar(Prim.LREAL), target=reg(H, 20, Encoding.INT16), scale=0.1, offset=-40)
    assert encode(temp, 10_000.0).result is Result.REFUSED
    assert encode(Field("u", Scalar(Prim.DINT), target=reg(H, 0, Encoding.UINT16)), -1).result is Result.REFUSED
    assert (
        encode(Field("f", Scalar(Prim.LREAL), target=reg(H, 0, Encoding.FLOAT32)), 1e300).result is Result.REFUSED
    )


def test_encode_inverts_scale_and_offset_and_rounds() -> None:
    """raw = (value - offset) / scale, rounded half away from zero; `value` is what the device will hold."""
    temp = Field("t", Scalar(Prim.LREAL), target=reg(H, 20, Encoding.INT16), scale=0.1, offset=-40)
    enc = encode(temp, 25.04)
    assert enc.result is Result.APPLIED and enc.words == {(H, 20): 650}
    assert enc.value == pytest.approx(25.0)
    assert encode(Field("h", Scalar(Prim.INT), target=reg(H, 0, Encoding.INT16), scale=2), -5).words == {
        (H, 0): 0xFFFD
    }


def test_encode_booleans() -> None:
    """BOOL goes to a coil as 0/1 or to a whole register as 0/1; one bit of a register is refused."""
    assert encode(Field("c", Scalar(Prim.BOOL), target=reg(C, 5, Encoding.BIT)), True).words == {(C, 5): 1}
    assert encode(Field("r", Scalar(Prim.BOOL), target=reg(H, 9, Encoding.UINT16)), False).words == {(H, 9): 0}
    bit = encode(Field("b", Scalar(Prim.BOOL), target=reg(H, 9, Encoding.BIT, bit=3)), True)
    assert bit.result is Result.REFUSED and bit.reason and "bit 3" in bit.reason


def test_encode_strings_truncate_and_time() -> None:
    """Strings are cut to the register count (CLAMPED); Time writes secs then nsecs; bad Time is refused."""
    label = Field("l", String(16), target=reg(H, 30, Encoding.STRING, count=2))
    enc = encode(label, "ABCDE")
    assert enc.result is Result.CLAMPED and enc.value == "ABCD"
    assert enc.words == {(H, 30): 0x4142, (H, 31): 0x4344}
    assert encode(label, "AB").result is Result.APPLIED
    stamp = Field("t", Time(), target=reg(H, 0, Encoding.UINT32))
    assert encode(stamp, (1, 2)).words == {(H, 0): 0, (H, 1): 1, (H, 2): 0, (H, 3): 2}
    assert encode(stamp, (-1, 0)).result is Result.REFUSED


def test_encode_arrays_element_wise() -> None:
    """An array command encodes every element; one refused element refuses the whole array."""
    target = Field(
        "target", Array(Scalar(Prim.REAL), 0, 1), target=reg(H, 110, Encoding.FLOAT32), minimum=-3, maximum=3
    )
    enc = encode(target, (1.0, 5.0))
    assert enc.result is Result.CLAMPED and enc.value == (1.0, 3.0)
    assert enc.words == {(H, 110): 0x3F80, (H, 111): 0, (H, 112): 0x4040, (H, 113): 0}
    assert encode(target, (1.0, math.nan)).result is Result.REFUSED
    assert encode(target, (1.0,)).result is Result.REFUSED


@given(st.floats(-1000, 1000, allow_nan=False), st.sampled_from([0.1, 0.5, 1.0, 2.0]), st.integers(-100, 100))
def test_encode_then_decode_gives_the_reported_value(value: float, scale: float, offset: int) -> None:
    """What encode says reaches the device is exactly what decode reads back from those words."""
    target = reg(H, 0, Encoding.INT32)
    cmd = Field("c", Scalar(Prim.LREAL), target=target, scale=scale, offset=offset)
    enc = encode(cmd, value)
    assert enc.result is Result.APPLIED
    back = decode(Field("c", Scalar(Prim.LREAL), source=target, scale=scale, offset=offset), enc.words)
    assert back == enc.value
    assert isinstance(back, float) and abs(back - value) <= scale / 2 + 1e-9


# -- write plans ---------------------------------------------------------------------------------------------


WORDS = {(H, 40): 1, (H, 41): 2, (H, 43): 3, (C, 5): 1}


def test_plan_writes_auto() -> None:
    """auto: contiguous runs coalesce into FC15/FC16; a run of one uses FC5/FC6; gaps are never bridged."""
    assert plan_writes(WORDS, write_fc=WriteFc.AUTO) == (
        WriteRequest(C, 5, (1,), single=True),
        WriteRequest(H, 40, (1, 2)),
        WriteRequest(H, 43, (3,), single=True),
    )


def test_plan_writes_single_and_multiple() -> None:
    """single: one FC5/FC6 per word; multiple: FC15/FC16 always, even for one word."""
    assert plan_writes(WORDS, write_fc=WriteFc.SINGLE) == (
        WriteRequest(C, 5, (1,), single=True),
        WriteRequest(H, 40, (1,), single=True),
        WriteRequest(H, 41, (2,), single=True),
        WriteRequest(H, 43, (3,), single=True),
    )
    assert plan_writes(WORDS, write_fc=WriteFc.MULTIPLE) == (
        WriteRequest(C, 5, (1,)),
        WriteRequest(H, 40, (1, 2)),
        WriteRequest(H, 43, (3,)),
    )


def test_plan_writes_limits_and_read_only_tables() -> None:
    """Runs are cut at 123 registers / 1968 bits; input and discrete tables cannot be written."""
    regs = {(H, a): a & 0xFFFF for a in range(300)}
    plan = plan_writes(regs, write_fc=WriteFc.AUTO)
    assert [(r.address, len(r.values)) for r in plan] == [(0, 123), (123, 123), (246, 54)]
    bits = {(C, a): 1 for a in range(2000)}
    assert [len(r.values) for r in plan_writes(bits, write_fc=WriteFc.MULTIPLE)] == [1968, 32]
    with pytest.raises(ValueError, match="read-only"):
        plan_writes({(IR, 0): 1}, write_fc=WriteFc.AUTO)


@given(st.dictionaries(st.tuples(st.sampled_from([C, H]), st.integers(0, 400)), st.integers(0, 1), max_size=80))
def test_plan_writes_writes_each_word_exactly_once(words: dict[tuple[Table, int], int]) -> None:
    """Any set of words: each is written once with its value, and requests stay within the limits."""
    for fc in WriteFc:
        plan = plan_writes(words, write_fc=fc)
        written = [((r.table, r.address + i), v) for r in plan for i, v in enumerate(r.values)]
        assert len(written) == len(words) and dict(written) == words
        assert all(len(r.values) == 1 for r in plan if r.single)


def test_struct_packing_is_big_endian_like_struct() -> None:
    """The default order equals the big-endian bytes of the C value (sanity check against `struct`)."""
    words = pack_raw(reg(H, 0, Encoding.FLOAT64), math.pi)
    assert b"".join(w.to_bytes(2, "big") for w in words) == struct.pack(">d", math.pi)


@pytest.mark.parametrize("path", ["etc/gatewayd.yaml", "tests/maps/good/structs.yaml",
                                  "tests/maps/good/issue_example.yaml"])
def test_prepared_decoder_matches_decode_for_every_field_of_these_maps(path: str) -> None:
    """`decoder(field)` (the runtime's per-poll path, compiled once: arrays, structs, strings and times
    included) reads exactly what `decode` reads."""
    import random

    from gatewayd.codecs.modbus import decoder
    from gatewayd.config import load

    rng = random.Random(7)
    config = load(path)
    fields = [f for _, s in config.segments() for f in s.fields if f.source is not None]
    assert fields
    for _ in range(50):
        image = {(t, a): rng.randrange(0, 2 if t.is_bits else 65536) for t in Table for a in range(0, 200)}
        for f in fields:
            assert repr(decoder(f)(image)) == repr(decode(f, image))  # repr: NaN reads equal to NaN


@given(st.data())
def test_prepared_decoder_matches_decode_for_every_encoding_and_order(data: st.DataObject) -> None:
    """The fast integer/bit paths of `decoder` agree with `decode` for every encoding, byte and word order."""
    from gatewayd.codecs.modbus import decoder

    enc = data.draw(st.sampled_from([Encoding.INT16, Encoding.UINT16, Encoding.INT32, Encoding.UINT32,
                                     Encoding.INT64, Encoding.UINT64, Encoding.FLOAT32, Encoding.FLOAT64]))
    prim = data.draw(st.sampled_from([Prim.LINT, Prim.ULINT, Prim.DINT, Prim.UDINT, Prim.INT, Prim.UINT,
                                      Prim.REAL, Prim.LREAL, Prim.BOOL]))
    scale = data.draw(st.sampled_from([1.0, 0.1, 2.0, -0.5]))
    offset = data.draw(st.sampled_from([0.0, -40.0, 3.0]))
    reg = Register(Table.HOLDING, 3, enc, byte_order=data.draw(st.sampled_from(list(Order))),
                   word_order=data.draw(st.sampled_from(list(Order))))
    field = Field("x", Scalar(prim), source=reg, scale=scale, offset=offset)
    words = data.draw(st.lists(st.integers(0, 0xFFFF), min_size=4, max_size=4))
    image = {(Table.HOLDING, 3 + i): w for i, w in enumerate(words)}
    assert repr(decoder(field)(image)) == repr(decode(field, image))  # repr: NaN equals NaN
    coil = Field("c", Scalar(Prim.BOOL), source=Register(Table.COIL, 0, Encoding.BIT))
    bit = data.draw(st.integers(0, 1))
    assert decoder(coil)({(Table.COIL, 0): bit}) == decode(coil, {(Table.COIL, 0): bit})


@given(st.data())
def test_prepared_decoder_matches_decode_for_arrays_and_register_bits(data: st.DataObject) -> None:
    """Arrays compiled element by element, and a BOOL on one bit of a register, agree with `decode`."""
    from gatewayd.codecs.modbus import decoder

    words = data.draw(st.lists(st.integers(0, 0xFFFF), min_size=16, max_size=16))
    image = {(Table.HOLDING, i): w for i, w in enumerate(words)}
    enc = data.draw(st.sampled_from([Encoding.INT16, Encoding.UINT16, Encoding.INT32, Encoding.FLOAT32]))
    prim = data.draw(st.sampled_from([Prim.INT, Prim.DINT, Prim.REAL, Prim.LREAL, Prim.BOOL]))
    scale = data.draw(st.sampled_from([1.0, 0.1, 2.0]))
    count = data.draw(st.integers(1, 4))
    array = Field("a", Array(Scalar(prim), 0, count - 1), source=Register(Table.HOLDING, 0, enc), scale=scale)
    assert repr(decoder(array)(image)) == repr(decode(array, image))
    bit = data.draw(st.integers(0, 15))
    offset = data.draw(st.sampled_from([0.0, 1.0]))
    flag = Field("f", Scalar(Prim.BOOL), source=Register(Table.HOLDING, 9, Encoding.BIT, bit=bit), offset=offset)
    assert decoder(flag)(image) == decode(flag, image)
