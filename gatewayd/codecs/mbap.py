"""Modbus TCP/UDP framing: the MBAP header around a PDU, and a splitter that cuts a TCP stream into ADUs.

An ADU on TCP (a stream: ADUs back to back) or UDP (one ADU per datagram), Modbus Messaging on TCP/IP
Implementation Guide v1.0b, 3.1.3; all numbers big-endian:

    +----------------+-------------+--------------------+------+------------------------------+
    | transaction id | protocol id | length             | unit | PDU: function, data...       |
    +----------------+-------------+--------------------+------+------------------------------+
      2 bytes          2 bytes: 0    2 bytes: 1 + PDU     1 byte  1..253 bytes

The transaction id is the client's: the server copies it into its reply, which is how a client tells the
reply to its request from a late reply to an earlier one. Nothing else in the header may be trusted to
resync a stream: a header whose protocol id is not 0, or whose length is outside 2..254, means the stream
has lost its framing, and only a new connection restores it.

Pure functions and one small buffer; no IO and no clock.
"""

from __future__ import annotations

import struct

__all__ = ["HEADER", "MAX_ADU", "BadFrame", "Splitter", "decode_adu", "encode_adu", "parse_header"]

HEADER = 7  # transaction id, protocol id, length, unit
MAX_ADU = 260  # header + the longest PDU (253 bytes)
_MIN_LENGTH = 2  # unit + function code
_MAX_LENGTH = MAX_ADU - 6  # unit + 253 bytes of PDU
_HEAD = struct.Struct(">HHHB")


class BadFrame(ValueError):
    """Bytes that are not one MBAP frame: protocol id not 0, a length outside 2..254, or one that does not fit."""


def encode_adu(tid: int, unit: int, pdu: bytes) -> bytes:
    """The ADU carrying `pdu` to (or from) `unit` with transaction id `tid` (0..65535)."""
    if not 0 <= tid <= 0xFFFF:
        raise ValueError(f"transaction id {tid} is outside 0..65535")
    if not 0 <= unit <= 255:
        raise ValueError(f"unit id {unit} is outside 0..255")
    if not 1 <= len(pdu) <= _MAX_LENGTH - 1:
        raise ValueError(f"a PDU holds 1..{_MAX_LENGTH - 1} bytes, not {len(pdu)}")
    return _HEAD.pack(tid, 0, len(pdu) + 1, unit) + pdu


def parse_header(head: bytes | bytearray | memoryview) -> tuple[int, int, int]:
    """(transaction id, unit, whole ADU length) from the first 7 bytes; BadFrame if they cannot begin an ADU."""
    tid, protocol, length, unit = _HEAD.unpack_from(head)
    if protocol != 0:
        raise BadFrame(f"protocol id {protocol}, not 0 (Modbus)")
    if not _MIN_LENGTH <= length <= _MAX_LENGTH:
        raise BadFrame(f"length field {length} is outside {_MIN_LENGTH}..{_MAX_LENGTH}")
    return tid, unit, length + 6


def decode_adu(adu: bytes | bytearray) -> tuple[int, int, bytes]:
    """(transaction id, unit, PDU) of one whole ADU (a datagram); BadFrame if it is not exactly one."""
    if len(adu) < HEADER + 1:
        raise BadFrame(f"an MBAP frame has at least {HEADER + 1} bytes, not {len(adu)}")
    tid, unit, size = parse_header(adu)
    if size != len(adu):
        raise BadFrame(f"length field says {size} bytes, the frame has {len(adu)}")
    return tid, unit, bytes(adu[HEADER:])


class Splitter:
    """Cuts a byte stream into whole ADUs (as `(tid, unit, pdu)`), however TCP split or joined them.

    `feed()` raises BadFrame when the stream cannot be an MBAP stream any more (see the module docstring);
    the bytes held are then dropped, and the caller should close the connection.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held of an ADU not yet complete."""
        return len(self._buffer)

    def clear(self) -> None:
        """Forget a partial ADU (a new connection starts a new stream)."""
        self._buffer.clear()

    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]:
        """Add received bytes; every complete ADU found, in order."""
        buf = self._buffer
        if not buf and len(data) >= HEADER:  # the usual case: exactly one whole reply in one segment
            tid, protocol, length, unit = _HEAD.unpack_from(data)
            if protocol == 0 and _MIN_LENGTH <= length <= _MAX_LENGTH and length + 6 == len(data):
                return [(tid, unit, data[HEADER:])]
        buf += data
        frames: list[tuple[int, int, bytes]] = []
        while len(buf) >= HEADER:
            tid, unit, size = self._header(buf)
            if len(buf) < size:
                break
            frames.append((tid, unit, bytes(buf[HEADER:size])))
            del buf[:size]
        return frames

    def _header(self, head: bytes | bytearray) -> tuple[int, int, int]:
        try:
            return parse_header(head)
        except BadFrame:
            self._buffer.clear()
            raise
