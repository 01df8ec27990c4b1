"""The serial codecs: JBD, Daly and text records round trip; deframers resync on garbage and never raise."""

from __future__ import annotations

import contextlib
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatewayd.codecs import checksums, daly, jbd
from gatewayd.codecs.frames import (
    BinaryDeframer,
    BinaryField,
    BinaryFormat,
    Deframer,
    FieldSpec,
    Kind,
    Malformed,
    TextDeframer,
    TextFormat,
    decode_binary,
    decode_record,
    encode_binary,
    encode_record,
)

XOR = TextFormat(b"#", b"\r\n", b",", checksums.CHECKSUMS["xor8"])
INFO = jbd.BasicInfo(52.1, -3.5, 80.0, 100.0, 12, (2023, 5, 7), 0b101, 1 << 10, 0x20, 80, True, False, 16,
                     (25.0, 26.1, -4.9))


def test_checksums_match_published_check_values() -> None:
    """sum8, xor8 and CRC-16/MODBUS give the catalogue's check values for "123456789"; JBD's request sum."""
    data = b"123456789"
    assert checksums.sum8(data) == 0xDD
    assert checksums.xor8(data) == 0x31
    assert checksums.crc16_modbus(data) == 0x4B37
    assert jbd.encode_request(jbd.BASIC_INFO) == bytes.fromhex("dd a5 03 00 ff fd 77")
    assert daly.encode_request(daly.SOC) == bytes.fromhex("a5 40 90 08 00 00 00 00 00 00 00 00 7d")


def test_jbd_basic_info_round_trips_and_names_bits() -> None:
    """Basic info decodes to what was encoded; protection and balance bits come out as names and per-cell flags."""
    frame = jbd.encode_response(jbd.BASIC_INFO, jbd.encode_basic(INFO))
    assert jbd.JbdDeframer().feed(frame) == [frame]
    response = jbd.decode_response(frame)
    assert (response.register, response.status) == (jbd.BASIC_INFO, jbd.OK)
    assert jbd.decode_basic(response.data) == INFO
    assert jbd.protection_names(INFO.protection) == ["short_circuit"]
    assert jbd.protection_names(1 | 1 << 15) == ["cell_overvoltage", "bit15"]
    assert jbd.balance_cells(INFO.balance, 4) == (True, False, True, False)


def test_jbd_newer_firmware_bytes_are_ignored_and_short_data_refused() -> None:
    """Extra trailing bytes (newer firmware) do not matter; data shorter than its NTC count is Malformed."""
    data = jbd.encode_basic(INFO)
    assert jbd.decode_basic(data + b"\x00" * 8) == INFO
    with pytest.raises(Malformed):
        jbd.decode_basic(data[:-1])
    with pytest.raises(Malformed):
        jbd.decode_cells(b"\x0c\xe4\x0c")
    assert jbd.decode_cells(jbd.encode_cells([3.3, 3.301])) == (3.3, 3.301)
    assert jbd.decode_name(b"JBD-SP04S034\x00\xff") == "JBD-SP04S034\xff"


def test_daly_frames_round_trip() -> None:
    """Daly's status commands decode to what the simulator's encoders put in."""
    soc = daly.decode_soc(daly.encode_soc(52.4, -12.3, 67.8))
    assert (soc.voltage, soc.current, soc.soc) == (52.4, -12.3, 67.8)
    mos = daly.decode_mos(daly.encode_mos(daly.Mos(2, True, False, 41.5)))
    assert mos == daly.Mos(2, True, False, 41.5)
    status = daly.decode_status(daly.encode_status(daly.Status(16, 3, True, False, 321)))
    assert status == daly.Status(16, 3, True, False, 321)
    cells = [3.301, 3.302, 3.303, 3.304, 3.305]
    frames = daly.encode_cells(cells)
    assert len(frames) == 2
    assert daly.decode_cells_frame(frames[1]) == (2, (3.304, 3.305, 0.0))
    assert daly.decode_temps_frame(daly.encode_temps([25.0, -10.0])[0])[1][:2] == (25.0, -10.0)
    assert daly.decode_balance(daly.encode_balance(1 << 40 | 1)) == 1 << 40 | 1
    flags = daly.decode_failures(daly.encode_failures(frozenset({"short_circuit", "cell_voltage_high_1", "rtc_error"})))
    assert daly.failure_names(flags) == ["cell_voltage_high_1", "rtc_error", "short_circuit"]
    assert jbd.protection_names(daly.protection_of(flags)) == ["short_circuit", "other_fault"]
    assert daly.protection_of(daly.flags_of(1 << 2 | 1 << 9)) == 1 << 2 | 1 << 9


def test_jbd_deframer_resyncs_on_junk_truncation_and_corruption() -> None:
    """Junk, a truncated frame and a corrupt one are dropped and counted; the good frames come out whole."""
    good = jbd.encode_response(jbd.CELL_VOLTAGES, jbd.encode_cells([3.3] * 4))
    corrupt = bytearray(good)
    corrupt[6] ^= 0x01
    stream = b"\x00\xddnoise" + good[:9] + bytes(corrupt) + b"\x77\x77" + good
    deframer = jbd.JbdDeframer()
    out = [f for i in range(0, len(stream), 5) for f in deframer.feed(stream[i : i + 5])]
    assert out == [good]
    assert deframer.bad >= 2 and deframer.junk > 0 and deframer.pending == 0


def test_daly_deframer_takes_back_to_back_frames_split_anywhere() -> None:
    """Several frames in one read, and one frame over several reads."""
    frames = [daly.encode_frame(daly.BMS, daly.CELLS, d) for d in daly.encode_cells([3.3] * 9)]
    stream = b"".join(frames)
    deframer = daly.DalyDeframer()
    assert deframer.feed(stream[:20]) == frames[:1]
    assert deframer.feed(stream[20:]) == frames[1:]
    assert deframer.bad == 0 and deframer.junk == 0


def test_text_records_by_index_regex_and_checksum() -> None:
    """The issue's record: fields by index and by regex; a wrong checksum or a cut record is refused."""
    record = encode_record(XOR, ["1234", "-56", "SOC=87"])
    deframer = TextDeframer(XOR)
    wrong = record.replace(b"-56", b"-57")
    out = deframer.feed(b"#12,3" + wrong + record)
    assert out == [record] and deframer.bad == 2
    specs = [FieldSpec("v", Kind.NUMBER, index=0), FieldSpec("i", Kind.NUMBER, index=1),
             FieldSpec("soc", Kind.NUMBER, regex=re.compile(r"SOC=(\d+)"))]
    assert decode_record(XOR, specs, deframer.body(record)) == {"v": 1234, "i": -56, "soc": 87}
    with pytest.raises(Malformed, match="index 5"):
        decode_record(XOR, [FieldSpec("x", Kind.NUMBER, index=5)], b"1,2")
    with pytest.raises(Malformed, match="not a number"):
        decode_record(XOR, [FieldSpec("x", Kind.NUMBER, index=0)], b"abc")
    assert decode_record(XOR, [FieldSpec("b", Kind.BOOL, index=0), FieldSpec("t", Kind.TEXT, index=1)],
                         b" on , idle ") == {"b": True, "t": "idle"}


def test_text_records_without_start_or_separator_checksum() -> None:
    """No start marker: a record runs from the previous end; NMEA-style `*hh` checksum after its own separator."""
    nmea = TextFormat(b"$", b"\r\n", b",", checksums.CHECKSUMS["xor8"], checksum_separator=b"*")
    record = encode_record(nmea, ["GPGGA", "1", "2"])
    assert record.startswith(b"$GPGGA,1,2*") and TextDeframer(nmea).feed(record) == [record]
    bare = TextFormat(b"", b"\n", b";", checksums.CHECKSUMS["crc16_modbus"])
    lines = encode_record(bare, ["a", "b"]) * 2
    assert TextDeframer(bare).feed(b"noise" + lines)[1:] == [encode_record(bare, ["a", "b"])]


DEFRAMERS = {
    "jbd": jbd.JbdDeframer,
    "daly": daly.DalyDeframer,
    "text": lambda: TextDeframer(XOR),
    "bare": lambda: TextDeframer(TextFormat(b"", b"\n", None, checksums.CHECKSUMS["sum8"], max_length=16)),
    "binary": lambda: BinaryDeframer(BinaryFormat(b"\xa5", 6, checksums.CHECKSUMS["sum8"])),
}


@pytest.mark.parametrize("name", sorted(DEFRAMERS))
@settings(max_examples=150, deadline=None)
@given(chunks=st.lists(st.binary(max_size=80), max_size=12), seed=st.sampled_from([b"", b"\xdd", b"\xa5", b"#"]))
def test_fuzz_deframers_never_raise_and_only_hand_out_good_frames(name: str, chunks: list[bytes],
                                                                     seed: bytes) -> None:
    """Random bytes, in random chunks: no exception, a bounded buffer, and every frame handed out passes its
    protocol's own checks again (so a decoder only ever sees whole, checked frames)."""
    deframer: Deframer = DEFRAMERS[name]()
    for chunk in chunks:
        for frame in deframer.feed(seed + chunk):
            again: Deframer = DEFRAMERS[name]()
            assert again.feed(frame) == [frame]
        assert deframer.pending <= 2 * 600


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300))
def test_fuzz_payload_decoders_raise_only_malformed(data: bytes) -> None:
    """Any payload: a value, or Malformed, never another exception (the drivers turn Malformed into a miss)."""
    for decode in (jbd.decode_basic, jbd.decode_cells, jbd.decode_name):
        with contextlib.suppress(Malformed):
            decode(data)
    eight = data[:8].ljust(8, b"\0")  # the deframer only hands out 8 data bytes
    for daly_decode in (daly.decode_soc, daly.decode_minmax_cell, daly.decode_mos, daly.decode_status,
                        daly.decode_balance, daly.decode_failures, daly.decode_cells_frame, daly.decode_temps_frame):
        with contextlib.suppress(Malformed):
            daly_decode(eight)
    specs = [FieldSpec("n", Kind.NUMBER, index=1), FieldSpec("b", Kind.BOOL, index=0),
             FieldSpec("r", Kind.NUMBER, regex=re.compile(r"=(\S*)"))]
    with contextlib.suppress(Malformed):
        decode_record(XOR, specs, data)
    record = encode_binary(BIN, data[:5])  # the deframer hands out only records of the format's length
    with contextlib.suppress(Malformed):
        decode_binary([BinaryField("f", 2, "float32"), BinaryField("d", 2, "int8", count=5)], record)


BIN = BinaryFormat(b"\xaa\x55", 9, checksums.CHECKSUMS["crc16_modbus"], checksum_order="little")


def test_binary_records_round_trip_and_resync() -> None:
    """A fixed-length record: start bytes, fields at offsets in both byte orders, CRC low byte first; a corrupt
    or cut record is dropped and the next one found."""
    payload = struct.pack(">Hh", 5274, -1000) + bytes((80,))
    record = encode_binary(BIN, payload)
    assert len(record) == 9 and record[-2:] == checksums.crc16_modbus(payload).to_bytes(2, "little")
    fields = [BinaryField("v", 2, "uint16"), BinaryField("i", 4, "int16"), BinaryField("soc", 6, "uint8"),
              BinaryField("pair", 2, "uint8", count=2), BinaryField("le", 2, "uint16", byte_order="little")]
    assert decode_binary(fields, record) == {"v": 5274, "i": -1000, "soc": 80, "pair": (0x14, 0x9A),
                                             "le": 0x9A14}
    corrupt = bytearray(record)
    corrupt[3] ^= 1
    deframer = BinaryDeframer(BIN)
    assert deframer.feed(b"\xaa" + record[:5] + bytes(corrupt) + b"\x55" + record) == [record]
    assert deframer.bad >= 2
    with pytest.raises(Malformed):
        decode_binary([BinaryField("f", 2, "float32")], encode_binary(BIN, struct.pack(">f", float("nan"))))
