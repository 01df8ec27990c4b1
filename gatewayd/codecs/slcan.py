"""slcan (Lawicel ASCII) framing: frames <-> text lines, the adapter's set-up commands, a splitter that resyncs.

An slcan adapter (a USB-CAN dongle that presents a serial port) speaks one ASCII line per frame or command,
each ended by CR (0x0D); the adapter answers a command with CR (ok) or BEL (0x07, error):

    t iii l dd..       standard frame: 3 hex digits of id, 1 digit of length (0-8), 2 hex digits per byte
    T iiiiiiii l dd..  extended frame: 8 hex digits of id (29 bits)
    r iii l            standard remote frame (no data; l is the requested length)
    R iiiiiiii l       extended remote frame
    Sn / O / C         bit rate code n (S0 = 10 kbit/s .. S8 = 1 Mbit/s), open the channel, close it
    z / Z              the adapter's acknowledgement of a sent t / T frame

Some adapters append a 4-hex-digit timestamp to received frames (`Z1`); it is ignored here. The set-up
gatewayd sends is python-can's own (`can/interfaces/slcan.py`): close, the bit rate, open; and close at the
end. Pure functions and one small buffer: no IO, no clock.
"""

from __future__ import annotations

import binascii

import can

__all__ = ["BITRATES", "CLOSE", "MAX_LINE", "Splitter", "decode", "encode", "open_commands"]

# python-can's table (can/interfaces/slcan.py `_BITRATES`): bit/s -> the Sn command
BITRATES = {10_000: b"S0", 20_000: b"S1", 50_000: b"S2", 100_000: b"S3", 125_000: b"S4", 250_000: b"S5",
            500_000: b"S6", 750_000: b"S7", 1_000_000: b"S8", 83_300: b"S9"}  # fmt: skip
CR = b"\r"
CLOSE = b"C\r"
MAX_LINE = 64  # longest line kept without a CR (a classic frame with timestamp is 30): more is garbage
_HEX = frozenset(b"0123456789ABCDEFabcdef")


def open_commands(bitrate: int) -> bytes:
    """What opens the channel at `bitrate` (close, bit rate, open); ValueError for a rate slcan cannot set."""
    code = BITRATES.get(bitrate)
    if code is None:
        raise ValueError(f"bitrate {bitrate} is not an slcan rate: {', '.join(str(b) for b in BITRATES)}")
    return CLOSE + code + CR + b"O" + CR


def encode(arbitration_id: int, data: bytes = b"", extended: bool = False, remote: bool = False,
           dlc: int | None = None) -> bytes:
    """The line (with its CR) that sends one frame; the same text python-can's slcan `send` writes."""
    head = b"T%08X" % arbitration_id if extended else b"t%03X" % arbitration_id
    if remote:
        return (b"R" if extended else b"r") + head[1:] + b"%d\r" % (len(data) if dlc is None else dlc)
    return head + b"%d" % len(data) + binascii.hexlify(data).upper() + CR


def decode(line: bytes, timestamp: float = 0.0) -> can.Message | None:
    """The frame of one line (without its CR); None for a line that is no frame (an ack, an OK, a reply);
    ValueError for a frame line that is malformed (bad hex, a length over 8, data shorter than the length)."""
    if not line:
        return None
    kind = line[0]
    if kind == 0x74:  # t
        width, extended, remote = 3, False, False
    elif kind == 0x54:  # T
        width, extended, remote = 8, True, False
    elif kind == 0x72:  # r
        width, extended, remote = 3, False, True
    elif kind == 0x52:  # R
        width, extended, remote = 8, True, True
    elif kind in _FD:  # CAN FD frames: not ours to decode, but not silently lost either
        raise ValueError(f"CAN FD frame in {line[:32]!r}")
    else:
        return None
    ident = line[1 : 1 + width]
    if len(ident) != width or not _HEX.issuperset(ident):
        raise ValueError(f"bad id in {line[:32]!r}")
    arbitration_id = int(ident, 16)
    if arbitration_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"id {arbitration_id:#x} out of range in {line[:32]!r}")
    dlc = line[1 + width] - 0x30 if len(line) > 1 + width else -1
    if not 0 <= dlc <= 8:
        raise ValueError(f"bad length in {line[:32]!r}")
    if remote:
        data = b""
    else:
        start = 2 + width
        text = line[start : start + 2 * dlc]
        if len(text) != 2 * dlc:
            raise ValueError(f"data shorter than its length in {line[:32]!r}")
        data = binascii.unhexlify(text)  # binascii.Error (a ValueError) on a non-hex digit
    tail = line[2 + width + (0 if remote else 2 * dlc):]
    if tail and (len(tail) != 4 or not _HEX.issuperset(tail)):  # nothing, or the adapter's 4-digit timestamp
        raise ValueError(f"unexpected {tail[:16]!r} after the frame in {line[:32]!r}")
    return can.Message(timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=extended,
                       is_remote_frame=remote, dlc=dlc, data=data, check=False)


_FD = frozenset(b"dDbB")  # slcan's CAN FD frames (with and without bit-rate switch)


class Splitter:
    """Cuts the adapter's byte stream into frames: whole lines only, a partial line kept for the next chunk.

    A malformed frame line, or more than MAX_LINE bytes without a CR, is garbage: counted in `bad_lines` and
    dropped up to the next CR, where decoding resumes. BEL (an adapter's error answer) ends a line like CR."""

    __slots__ = ("_discarding", "_rest", "bad_lines")

    def __init__(self) -> None:
        self._rest = b""
        self._discarding = False  # inside an over-long line: everything up to the next CR is dropped
        self.bad_lines = 0

    def feed(self, chunk: bytes, timestamp: float = 0.0) -> list[can.Message]:
        """The frames completed by `chunk`, in order, each stamped `timestamp` (when the chunk was read)."""
        if 7 in chunk:
            chunk = chunk.replace(b"\a", CR)
        lines = (self._rest + chunk).split(CR) if self._rest else chunk.split(CR)
        rest = lines.pop()
        if self._discarding and lines:  # the over-long line ends at this chunk's first CR
            lines.pop(0)
            self._discarding = False
        if self._discarding or len(rest) > MAX_LINE:
            if not self._discarding:
                self.bad_lines += 1
            self._discarding, rest = True, b""
        self._rest = rest
        out: list[can.Message] = []
        for line in lines:
            try:
                if len(line) > MAX_LINE:
                    raise ValueError("too long")
                msg = decode(line, timestamp)
            except ValueError:
                self.bad_lines += 1
                continue
            if msg is not None:
                out.append(msg)
        return out
