"""gatewayd.codecs.slcan against python-can's own slcan text: frames round-trip, the splitter resyncs."""

from __future__ import annotations

import can
import pytest
from can.interfaces.slcan import slcanBus
from hypothesis import given
from hypothesis import strategies as st

from gatewayd.codecs import slcan


class _Capture:
    """A stand-in serial port for python-can's slcanBus.send: it keeps what python-can writes."""

    def __init__(self) -> None:
        self.written = b""
        self.write_timeout: float | None = None

    def write(self, data: bytes) -> None:
        self.written += data

    def flush(self) -> None:
        pass


def python_can_line(msg: can.Message) -> bytes:
    """The exact line python-can's slcan interface writes for `msg` (its `send`, unbound from a port)."""
    bus = slcanBus.__new__(slcanBus)
    bus.serialPortOrig = _Capture()  # type: ignore[assignment]
    slcanBus.send(bus, msg)
    return bus.serialPortOrig.written  # type: ignore[attr-defined, no-any-return]


frames = st.builds(
    lambda extended, remote, ident, data: can.Message(
        arbitration_id=ident & (0x1FFFFFFF if extended else 0x7FF), is_extended_id=extended,
        is_remote_frame=remote, data=b"" if remote else data, dlc=len(data)),
    st.booleans(), st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8))


@given(frames)
def test_encode_is_python_cans_text(msg: can.Message) -> None:
    """Every classic frame encodes to the very line python-can's slcan `send` writes."""
    ours = slcan.encode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame, msg.dlc)
    assert ours == python_can_line(msg)


@given(frames)
def test_python_cans_lines_decode_to_the_frame(msg: can.Message) -> None:
    """A line python-can wrote decodes back to its frame: id, kind, length and data."""
    line = python_can_line(msg)
    back = slcan.decode(line[:-1], 12.5)
    assert back is not None
    assert (back.arbitration_id, back.is_extended_id, back.is_remote_frame, back.dlc, bytes(back.data),
            back.timestamp) == (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc,
                                bytes(msg.data), 12.5)


@given(st.lists(frames, max_size=20), st.lists(st.integers(1, 40), max_size=10))
def test_any_chunking_gives_the_same_frames(msgs: list[can.Message], cuts: list[int]) -> None:
    """The stream cut anywhere (partial lines across reads) yields every frame once, in order."""
    stream = b"".join(python_can_line(m) for m in msgs)
    splitter = slcan.Splitter()
    got: list[can.Message] = []
    at = 0
    for cut in cuts:
        got += splitter.feed(stream[at : at + cut])
        at += cut
    got += splitter.feed(stream[at:])
    assert [(m.arbitration_id, bytes(m.data), m.is_remote_frame) for m in got] == [
        (m.arbitration_id, bytes(m.data), m.is_remote_frame) for m in msgs]
    assert splitter.bad_lines == 0


def test_garbage_between_frames_resyncs() -> None:
    """Bad hex, a length over 8, short data and a long run without CR are dropped and counted; acks, OKs and
    BEL are no frames; the frames around them all arrive."""
    splitter = slcan.Splitter()
    good = slcan.encode(0x182, b"\x27\x06")
    stream = (good + b"t18G2AABB\r" + b"t1829\r" + b"t1824AB\r" + b"z\r\r\a" + b"x" * 100 + good
              + b"V1013\r" + good)
    got = splitter.feed(stream)
    assert len(got) == 2 and splitter.bad_lines == 4  # the run of x swallowed the frame it ran into
    got += splitter.feed(good)
    assert len(got) == 3 and all(bytes(m.data) == b"\x27\x06" for m in got)


def test_open_commands_are_python_cans() -> None:
    """Close, the bit rate code python-can uses, open; a rate slcan cannot set is a ValueError."""
    assert slcan.open_commands(1_000_000) == b"C\rS8\rO\r"
    assert slcan.open_commands(500_000) == b"C\rS6\rO\r"
    assert {rate: code.decode() for rate, code in slcan.BITRATES.items()} == slcanBus._BITRATES
    with pytest.raises(ValueError, match="800000"):
        slcan.open_commands(800_000)


def test_lines_that_are_not_classic_frames_are_counted_not_decoded() -> None:
    """Ids beyond 11/29 bits, junk after the data (only a 4-digit timestamp may follow) and CAN FD lines are bad
    lines, counted; an over-long line is dropped up to its CR, however the stream is cut (it used to resume
    mid-line and decode its tail as a frame)."""
    from gatewayd.codecs.slcan import Splitter

    splitter = Splitter()
    assert splitter.feed(b"tFFF0\rTFFFFFFFF0\rt12380011223344556677889\rd1230\r") == []
    assert splitter.bad_lines == 4
    with_stamp = splitter.feed(b"t1231AA1234\r")
    assert [(m.arbitration_id, bytes(m.data)) for m in with_stamp] == [(0x123, b"\xaa")]
    for cut in (60, 70, 75):
        stream = b"x" * 70 + b"t0000\r" + b"t0010\r"
        split = Splitter()
        frames = split.feed(stream[:cut]) + split.feed(stream[cut:])
        assert [m.arbitration_id for m in frames] == [0x001], cut
        assert split.bad_lines == 1, cut
