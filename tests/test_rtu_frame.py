"""The RTU frame codec and the master's PDU codec: CRC, framing, lengths, splitting and resync (hypothesis),
checked against pymodbus's own encoders where it has them."""

from __future__ import annotations

import random
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymodbus.framer import FramerRTU
from pymodbus.pdu import DecodePDU, ModbusPDU
from pymodbus.pdu.bit_message import (
    ReadCoilsRequest,
    ReadCoilsResponse,
    ReadDiscreteInputsRequest,
    WriteMultipleCoilsRequest,
    WriteSingleCoilRequest,
)
from pymodbus.pdu.register_message import (
    ReadHoldingRegistersRequest,
    ReadHoldingRegistersResponse,
    ReadInputRegistersRequest,
    WriteMultipleRegistersRequest,
    WriteSingleRegisterRequest,
)

from gatewayd.codecs.modbus import ReadRequest, WriteRequest
from gatewayd.codecs.modbus_pdu import BadReply, check_write, read_pdu, read_values, write_pdu
from gatewayd.codecs.rtu_frame import (
    BadFrame,
    RequestSplitter,
    crc16,
    crc_ok,
    decode_adu,
    encode_adu,
    reply_length,
    request_length,
    scan_reply,
)
from gatewayd.model import Table
from tools.sim.rtu_tables import Tables

pytestmark = pytest.mark.timeout(60)

UNITS = frozenset({1, 2, 17, 247})
PYMODBUS_RTU = FramerRTU(DecodePDU(is_server=False))

units = st.integers(1, 247)
pdus = st.binary(min_size=1, max_size=253)


@st.composite
def read_requests(draw: st.DrawFn) -> ReadRequest:
    table = draw(st.sampled_from(list(Table)))
    count = draw(st.integers(1, 2000 if table.is_bits else 125))
    return ReadRequest(table, draw(st.integers(0, 0xFFFF - count + 1)), count)


@st.composite
def write_requests(draw: st.DrawFn) -> WriteRequest:
    table = draw(st.sampled_from([Table.COIL, Table.HOLDING]))
    single = draw(st.booleans())
    count = 1 if single else draw(st.integers(1, 1968 if table is Table.COIL else 123))
    value = st.integers(0, 1) if table is Table.COIL else st.integers(0, 0xFFFF)
    values = tuple(draw(st.lists(value, min_size=count, max_size=count)))
    return WriteRequest(table, draw(st.integers(0, 0xFFFF - count + 1)), values, single)


def request_frames(unit_ids: frozenset[int] = UNITS) -> st.SearchStrategy[bytes]:
    """Whole request frames of every function the master sends."""
    pdu = st.one_of(read_requests().map(read_pdu), write_requests().map(write_pdu))
    return st.builds(encode_adu, st.sampled_from(sorted(unit_ids)), pdu)


# -- CRC and framing -------------------------------------------------------------------------------------------


def test_crc_check_value_and_the_spec_example() -> None:
    """CRC-16/MODBUS of "123456789" is 0x4B37; reading 10 registers of unit 1 ends in C5 CD on the wire."""
    assert crc16(b"123456789") == 0x4B37
    assert encode_adu(1, bytes.fromhex("030000000a")) == bytes.fromhex("01030000000ac5cd")


@given(st.binary(max_size=300))
def test_crc_matches_pymodbus(data: bytes) -> None:
    """Our CRC is pymodbus's (which keeps it byte-swapped: high byte of its number = first byte on the wire)."""
    assert crc16(data).to_bytes(2, "little") == PYMODBUS_RTU.compute_CRC(data).to_bytes(2, "big")


@given(st.integers(0, 255), pdus)
def test_frame_round_trip(unit: int, pdu: bytes) -> None:
    """decode(encode(unit, pdu)) gives back unit and PDU, and the CRC checks."""
    adu = encode_adu(unit, pdu)
    assert len(adu) == len(pdu) + 3
    assert crc_ok(adu)
    assert decode_adu(adu) == (unit, pdu)


@given(st.integers(0, 255), pdus, st.data())
def test_every_one_and_two_bit_error_is_detected(unit: int, pdu: bytes, data: st.DataObject) -> None:
    """Flipping any one bit, or any two different bits, of a frame makes it fail its CRC."""
    adu = bytearray(encode_adu(unit, pdu))
    bits = data.draw(st.sets(st.integers(0, len(adu) * 8 - 1), min_size=1, max_size=2))
    for bit in bits:
        adu[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(BadFrame):
        decode_adu(adu)


def test_decode_refuses_bad_lengths() -> None:
    """Fewer than 4 or more than 256 bytes are no RTU frame; so is a PDU outside 1..253 bytes."""
    with pytest.raises(BadFrame):
        decode_adu(b"\x01\x03\x00")
    with pytest.raises(BadFrame):
        decode_adu(encode_adu(1, b"\x03" * 253) + b"\x00")
    with pytest.raises(ValueError):
        encode_adu(1, b"")
    with pytest.raises(ValueError):
        encode_adu(256, b"\x03")


# -- request PDUs against pymodbus -------------------------------------------------------------------------


def _pymodbus_request(unit: int, request: ReadRequest | WriteRequest) -> ModbusPDU:
    if isinstance(request, ReadRequest):
        cls = {Table.COIL: ReadCoilsRequest, Table.DISCRETE: ReadDiscreteInputsRequest,
               Table.HOLDING: ReadHoldingRegistersRequest, Table.INPUT: ReadInputRegistersRequest}[request.table]
        return cls(address=request.address, count=request.count, dev_id=unit)
    values = list(request.values)
    if request.table is Table.COIL:
        if request.single:
            return WriteSingleCoilRequest(address=request.address, bits=[bool(values[0])], dev_id=unit)
        return WriteMultipleCoilsRequest(address=request.address, bits=[bool(v) for v in values], dev_id=unit)
    if request.single:
        return WriteSingleRegisterRequest(address=request.address, registers=values, dev_id=unit)
    return WriteMultipleRegistersRequest(address=request.address, registers=values, dev_id=unit)


@given(units, st.one_of(read_requests(), write_requests()))
def test_request_frames_are_pymodbus_s(unit: int, request: ReadRequest | WriteRequest) -> None:
    """Every request frame we build is byte for byte the one pymodbus builds, and its length is predicted."""
    pdu = read_pdu(request) if isinstance(request, ReadRequest) else write_pdu(request)
    adu = encode_adu(unit, pdu)
    assert adu == PYMODBUS_RTU.buildFrame(_pymodbus_request(unit, request))
    assert request_length(adu[:7]) == len(adu)


def test_request_pdus_refuse_what_the_protocol_does_not_allow() -> None:
    """Counts beyond the limits, values out of range, a read-only table and a 2-value single write raise."""
    bad: list[Callable[[], bytes]] = [
        lambda: read_pdu(ReadRequest(Table.HOLDING, 0, 126)),
        lambda: read_pdu(ReadRequest(Table.COIL, 0, 0)),
        lambda: read_pdu(ReadRequest(Table.INPUT, 65536, 1)),
        lambda: write_pdu(WriteRequest(Table.HOLDING, 0, (65536,))),
        lambda: write_pdu(WriteRequest(Table.COIL, 0, (2,), single=True)),
        lambda: write_pdu(WriteRequest(Table.INPUT, 0, (1,))),
        lambda: write_pdu(WriteRequest(Table.HOLDING, 0, (1, 2), single=True)),
        lambda: write_pdu(WriteRequest(Table.HOLDING, 0, tuple(range(124)))),
    ]
    for make in bad:
        with pytest.raises(ValueError):
            make()


# -- replies --------------------------------------------------------------------------------------------------


@given(units, read_requests(), st.randoms(use_true_random=False))
def test_read_replies_of_pymodbus_parse_to_their_values(unit: int, request: ReadRequest, rng: random.Random) -> None:
    """A read reply as pymodbus frames it has the predicted length and parses to the values it carries."""
    if request.table.is_bits:
        values = [rng.randrange(2) for _ in range(request.count)]
        reply: ModbusPDU = ReadCoilsResponse(bits=[bool(v) for v in values], dev_id=unit)
        reply.function_code = 1 if request.table is Table.COIL else 2
    else:
        values = [rng.randrange(65536) for _ in range(request.count)]
        reply = ReadHoldingRegistersResponse(registers=values, dev_id=unit)
        reply.function_code = 3 if request.table is Table.HOLDING else 4
    adu = PYMODBUS_RTU.buildFrame(reply)
    assert len(adu) == reply_length(read_pdu(request))
    got_unit, pdu = decode_adu(adu)
    assert got_unit == unit
    assert read_values(request, pdu) == tuple(values)


def test_replies_that_do_not_answer_the_request_are_refused() -> None:
    """A wrong function, byte count or write echo raises BadReply."""
    request = ReadRequest(Table.HOLDING, 0, 2)
    with pytest.raises(BadReply):
        read_values(request, bytes.fromhex("04 04 0001 0002"))
    with pytest.raises(BadReply):
        read_values(request, bytes.fromhex("03 02 0001"))
    with pytest.raises(BadReply):
        read_values(request, bytes.fromhex("03 04 0001 00"))
    pdu = write_pdu(WriteRequest(Table.HOLDING, 7, (1, 2)))
    check_write(pdu, bytes.fromhex("10 0007 0002"))
    with pytest.raises(BadReply):
        check_write(pdu, bytes.fromhex("10 0008 0002"))


@settings(max_examples=200)
@given(st.one_of(read_requests(), write_requests()))
def test_requests_round_trip_through_a_slave(request: ReadRequest | WriteRequest) -> None:
    """What the master's PDU codec writes, the simulator's tables store, and a read gives it back."""
    size = 0x10000
    tables = Tables((1,), size)
    if isinstance(request, WriteRequest):
        pdu = write_pdu(request)
        check_write(pdu, tables.apply(1, pdu))
        back = ReadRequest(request.table, request.address, len(request.values))
        assert read_values(back, tables.apply(1, read_pdu(back))) == request.values
    else:
        reply = tables.apply(1, read_pdu(request))
        assert len(encode_adu(1, reply)) == reply_length(read_pdu(request))
        assert set(read_values(request, reply)) <= {0}


# -- the slave's splitter: requests out of a stream ------------------------------------------------------------

junk_bytes = st.binary(max_size=40).map(lambda b: bytes(x for x in b if x not in UNITS | {0}))


@given(st.lists(st.tuples(junk_bytes, request_frames()), max_size=8), junk_bytes, st.data())
def test_splitter_resyncs_on_garbage(pieces: list[tuple[bytes, bytes]], tail: bytes, data: st.DataObject) -> None:
    """Frames with garbage between them, fed in arbitrary chunks, come out whole and in order; every byte of
    garbage is counted."""
    stream = b"".join(j + f for j, f in pieces) + tail
    cuts = sorted(data.draw(st.sets(st.integers(0, len(stream)), max_size=6)))
    splitter = RequestSplitter(UNITS)
    frames: list[bytes] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        frames += splitter.feed(stream[a:b])
    frames += splitter.idle()
    assert frames == [f for _, f in pieces]
    assert splitter.junk == sum(len(j) for j, _ in pieces) + len(tail)


@given(st.lists(request_frames(), min_size=1, max_size=6), st.binary(min_size=1, max_size=12))
def test_a_frame_behind_a_false_start_comes_out_at_the_silence(frames: list[bytes], garbage: bytes) -> None:
    """Without a unit filter, garbage may look like a long frame's beginning and hold the next frame back;
    the line's silence (idle) releases it, and nothing valid is lost."""
    splitter = RequestSplitter()
    got = splitter.feed(garbage + frames[0])
    got += splitter.idle()
    for f in frames[1:]:
        got += splitter.feed(f)
    assert got[-len(frames):] == frames


def test_splitter_drops_a_truncated_frame_at_the_silence() -> None:
    """A frame cut short is dropped when the line goes quiet; the next one is read normally."""
    good = encode_adu(1, read_pdu(ReadRequest(Table.HOLDING, 0, 4)))
    splitter = RequestSplitter(UNITS)
    assert splitter.feed(good[:5]) == []
    assert splitter.idle() == []
    assert splitter.junk == 5
    assert splitter.feed(good) == [good]


# -- the master's reply scan ---------------------------------------------------------------------------------


def _reply(unit: int, count: int) -> tuple[bytes, int]:
    pdu = bytes((3, 2 * count)) + bytes(range(2 * count))
    return encode_adu(unit, pdu), reply_length(read_pdu(ReadRequest(Table.HOLDING, 0, count)))


@given(units, st.integers(1, 125), st.binary(max_size=30), st.binary(max_size=30))
def test_scan_finds_the_reply_past_garbage(unit: int, count: int, front: bytes, back: bytes) -> None:
    """A reply with garbage in front (none of it the unit's id) and behind is found whole; the front counted."""
    front = bytes(b for b in front if b != unit)
    adu, length = _reply(unit, count)
    scan = scan_reply(front + adu + back, unit, 3, length)
    assert scan.adu == adu
    assert scan.skipped == len(front)


@given(units, st.integers(1, 125), st.data())
def test_scan_waits_for_a_reply_still_arriving(unit: int, count: int, data: st.DataObject) -> None:
    """Part of a reply is no reply yet, and its first byte is kept: nothing that may begin it is dropped."""
    adu, length = _reply(unit, count)
    cut = data.draw(st.integers(1, len(adu) - 1))
    scan = scan_reply(b"\xfe" * 3 + adu[:cut], unit, 3, length)  # 0xFE (254) is no unit id
    assert scan.adu is None
    assert scan.skipped == 3


@given(units, st.integers(1, 125), st.data())
def test_scan_never_takes_a_corrupt_reply(unit: int, count: int, data: st.DataObject) -> None:
    """A reply with one bit flipped after its unit and function bytes is refused and counted as corrupt."""
    adu, length = _reply(unit, count)
    bit = data.draw(st.integers(16, len(adu) * 8 - 1))
    damaged = bytearray(adu)
    damaged[bit // 8] ^= 1 << (bit % 8)
    scan = scan_reply(bytes(damaged), unit, 3, length)
    assert scan.adu is None
    assert scan.corrupt >= 1


def test_scan_takes_exception_replies_and_skips_stray_frames() -> None:
    """An exception reply is 5 bytes; a valid late reply of the same unit with another count is skipped."""
    exception = encode_adu(5, bytes((0x83, 2)))
    assert scan_reply(exception, 5, 3, 25).adu == exception
    stray, _ = _reply(5, 2)
    adu, length = _reply(5, 10)
    scan = scan_reply(stray + adu, 5, 3, length)
    assert scan.adu == adu
    assert scan.corrupt == 0
    other_unit, _ = _reply(6, 10)
    assert scan_reply(other_unit + adu, 5, 3, length).adu == adu
