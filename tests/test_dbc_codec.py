"""The generated DBC codec against cantools: the same values for any frame, on the test DBC and on random DBCs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cantools
import pytest
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gatewayd.codecs.dbc import MessageCodec, compile_message, point_key
from gatewayd.errors import EncodeError, FrameError

DBC = Path(__file__).parent / "data" / "charger.dbc"
DB = cantools.database.load_file(str(DBC), database_format="dbc")
MESSAGES = {m.name: m for m in DB.messages}
CODECS = {name: compile_message(m) for name, m in MESSAGES.items()}


def same(a: object, b: object) -> bool:
    """Equal values, NaN equal to NaN (a float signal may carry any bit pattern)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b and type(a) is type(b)


def cantools_decode(message: Any, data: bytes) -> dict[str, Any] | None:
    """cantools' values by point key, or None where it refuses the frame."""
    try:
        values = message.decode(data, decode_choices=False, scaling=True)
    except cantools.database.DecodeError:
        return None
    return {point_key(message.name, k): v for k, v in values.items()}


def ours(codec: MessageCodec, data: bytes) -> dict[str, Any] | None:
    try:
        return codec.decode(data)
    except FrameError:
        return None


def agree(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)


def test_every_message_of_the_test_dbc_is_generated() -> None:
    """The test DBC (plain, big-endian, multiplexed, float, extended-id) needs no cantools fallback."""
    assert all(c.generated for c in CODECS.values())
    assert CODECS["ElconStatus"].extended and CODECS["ElconStatus"].frame_id == 0x18FF50E5
    assert CODECS["ChargerInfo"].multiplexed


@pytest.mark.parametrize("name", sorted(MESSAGES))
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_decode_equals_cantools_on_the_test_dbc(name: str, data: st.DataObject) -> None:
    """For random payloads, the generated decoder gives exactly cantools' values (or refuses the same frames)."""
    message = MESSAGES[name]
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    assert agree(ours(CODECS[name], payload), cantools_decode(message, payload))


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_a_wrong_length_is_a_frame_error(name: str) -> None:
    """Shorter or longer than the DBC says is refused (cantools would pad or cut it)."""
    length = MESSAGES[name].length
    for wrong in (0, length - 1, length + 1):
        if 0 <= wrong <= 8 and wrong != length:
            with pytest.raises(FrameError, match="data bytes"):
                CODECS[name].decode(bytes(wrong))


def test_an_unknown_multiplexer_value_is_a_frame_error() -> None:
    """ChargerInfo page 7 does not exist: refused, as cantools refuses it."""
    with pytest.raises(FrameError, match="multiplexer value 7"):
        CODECS["ChargerInfo"].decode(bytes([7, 0, 0, 0, 0, 0, 0, 0]))


@pytest.mark.parametrize("name", ["ChargerStatus", "ChargerControl", "ElconStatus"])
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_encode_equals_cantools_and_round_trips(name: str, data: st.DataObject) -> None:
    """Encoding decoded values gives cantools' bytes, which decode to the same values again."""
    message, codec = MESSAGES[name], CODECS[name]
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    values = codec.decode(payload)
    frame = codec.encode(values)
    plain = {k.split(".", 1)[1]: v for k, v in values.items()}
    assert frame == message.encode(plain, scaling=True, padding=False, strict=False)
    assert agree(codec.decode(frame), values)


def test_encode_refuses_a_value_beyond_the_signal_bits() -> None:
    """6553.6 V does not fit ChargerControl.VoltageLimit's 16 bits at 0.1 V."""
    values = {"ChargerControl.Enable": 1, "ChargerControl.Mode": 1, "ChargerControl.VoltageLimit": 6553.6,
              "ChargerControl.CurrentLimit": 10.0}
    with pytest.raises(EncodeError, match="VoltageLimit"):
        CODECS["ChargerControl"].encode(values)


def test_control_frame_layout() -> None:
    """Enable=1, Mode=2 (CV), 400.0 V, 12.5 A: bits as the DBC places them, little-endian."""
    frame = CODECS["ChargerControl"].encode({"ChargerControl.Enable": 1, "ChargerControl.Mode": 2,
                                             "ChargerControl.VoltageLimit": 400.0,
                                             "ChargerControl.CurrentLimit": 12.5})
    assert frame == bytes([0b101, 0xA0, 0x0F, 0x7D, 0x00])


# ---------------------------------------------------------------------------------------------------------------
# random DBC messages: any start bit, length, byte order, sign, scale and offset


@st.composite
def signals(draw: st.DrawFn, length: int, index: int) -> Signal:
    is_float = draw(st.booleans()) and draw(st.booleans())
    bits = draw(st.sampled_from([32, 64])) if is_float else draw(st.integers(1, 64))
    assume(bits <= 8 * length)
    order = draw(st.sampled_from(["little_endian", "big_endian"]))
    first = draw(st.integers(0, 8 * length - bits))  # little: LSB bit; big: MSB in network order
    start = first if order == "little_endian" else 8 * (first // 8) + 7 - first % 8
    scale = draw(st.sampled_from([1, 2, 10, 0.1, 0.01, 0.5, -1, 0.001, 1.5]))
    offset = draw(st.sampled_from([0, -40, 100, 0.5, -273.15, 1000]))
    conversion = BaseConversion.factory(scale=scale, offset=offset, choices=None, is_float=is_float)
    return Signal(f"S{index}", start, bits, order, draw(st.booleans()), conversion=conversion)


@st.composite
def messages(draw: st.DrawFn) -> Message:
    length = draw(st.integers(1, 8))
    sigs = [draw(signals(length, i)) for i in range(draw(st.integers(1, 4)))]
    try:
        return Message(0x123, "M", length, sigs, strict=True)
    except cantools.database.Error:
        assume(False)  # overlapping signals: not a valid DBC
        raise


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                  HealthCheck.too_slow])
@given(message=messages(), data=st.data())
def test_decode_and_encode_equal_cantools_on_random_messages(message: Message, data: st.DataObject) -> None:
    """Any layout cantools accepts decodes to its values; encoding them gives its bytes."""
    codec = compile_message(message)
    assert codec.generated
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    values = ours(codec, payload)
    assert agree(values, cantools_decode(message, payload))
    assert values is not None
    if any(isinstance(v, float) and not math.isfinite(v) for v in values.values()):
        return  # NaN/inf bit patterns of float signals: not a command anyone sends
    plain = {k.split(".", 1)[1]: v for k, v in values.items()}
    assert codec.encode(values) == message.encode(plain, scaling=True, padding=False, strict=False)


NESTED = """\
VERSION ""
NS_ :
BS_:
BU_: A
BO_ 300 Nested: 4 A
 SG_ Outer M : 0|4@1+ (1,0) [0|15] "" A
 SG_ Inner m0M : 4|4@1+ (1,0) [0|15] "" A
 SG_ Deep m1 : 8|16@1- (0.5,0) [0|0] "" A
 SG_ Plain m1 : 24|8@1+ (1,0) [0|0] "" A
SG_MUL_VAL_ 300 Inner Outer 0-0;
SG_MUL_VAL_ 300 Deep Inner 1-1;
SG_MUL_VAL_ 300 Plain Outer 1-1;
"""
NESTED_MESSAGE = cantools.database.load_string(NESTED, database_format="dbc").get_message_by_name("Nested")
NESTED_CODEC = compile_message(NESTED_MESSAGE)


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(min_size=4, max_size=4))
def test_nested_multiplexing_falls_back_to_cantools(payload: bytes) -> None:
    """Extended (nested) multiplexing is left to cantools, behind the same interface and strict length."""
    message, codec = NESTED_MESSAGE, NESTED_CODEC
    assert not codec.generated
    assert agree(ours(codec, payload), cantools_decode(message, payload))
    with pytest.raises(FrameError):
        codec.decode(payload[:3])
