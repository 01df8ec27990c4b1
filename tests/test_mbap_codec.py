"""The MBAP codec: ADUs round-trip, a stream cut anywhere splits back into the same ADUs, bad headers are refused."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gatewayd.codecs.mbap import HEADER, BadFrame, Splitter, decode_adu, encode_adu

pytestmark = pytest.mark.timeout(60)

adus = st.tuples(st.integers(0, 0xFFFF), st.integers(0, 255), st.binary(min_size=1, max_size=253))


@given(adus)
def test_adu_round_trips(adu: tuple[int, int, bytes]) -> None:
    """decode(encode(tid, unit, pdu)) gives them back; the header says 0 and 1 + the PDU's length."""
    tid, unit, pdu = adu
    frame = encode_adu(tid, unit, pdu)
    assert decode_adu(frame) == (tid, unit, pdu)
    assert frame[2:4] == b"\0\0" and int.from_bytes(frame[4:6], "big") == len(pdu) + 1
    assert len(frame) == HEADER + len(pdu)


@given(st.lists(adus, min_size=1, max_size=8), st.data())
def test_a_stream_cut_anywhere_splits_into_the_same_adus(frames: list[tuple[int, int, bytes]], data: st.DataObject
                                                         ) -> None:
    """However TCP splits or joins the bytes, the splitter yields every ADU once, in order."""
    stream = b"".join(encode_adu(*f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    splitter, out = Splitter(), []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        out += splitter.feed(stream[a:b])
    assert out == frames
    assert splitter.pending == 0


@pytest.mark.parametrize("head", [b"\x00\x01\x00\x01\x00\x03\x01", b"\x00\x01\x00\x00\x00\x01\x01",
                                  b"\x00\x01\x00\x00\x01\x00\x01"])
def test_a_header_no_adu_can_begin_with_is_refused(head: bytes) -> None:
    """A protocol id other than 0, or a length outside 2..254, is BadFrame (the stream lost its framing)."""
    with pytest.raises(BadFrame):
        Splitter().feed(head + b"\x03\x02\x00\x00")
    with pytest.raises(BadFrame):
        decode_adu(head + b"\x03\x02\x00\x00")


def test_a_datagram_longer_or_shorter_than_its_length_is_refused() -> None:
    """decode_adu takes exactly one ADU: trailing or missing bytes are BadFrame."""
    frame = encode_adu(7, 1, b"\x03\x02\x00\x2a")
    with pytest.raises(BadFrame):
        decode_adu(frame + b"\x00")
    with pytest.raises(BadFrame):
        decode_adu(frame[:-1])
    with pytest.raises(ValueError):
        encode_adu(0x10000, 1, b"\x03")
