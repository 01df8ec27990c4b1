"""The attachment rmw_zenoh requires on every sample: sequence number, source time, publisher GID.

zenoh-ext serialization (int64 little-endian; strings and byte arrays as a LEB128 length then the bytes).
rmw_zenoh changed the layout in Jazzy 0.2.4 / Rolling 0.6.0 / Humble 0.1.2 (PRs #601, #605, #606):

    compact (33 B):  seq i64 | source_timestamp_ns i64 | 0x10 | gid[16]
    keyed   (77 B):  "sequence_number" seq | "source_timestamp" ts | "source_gid" 0x10 gid[16]
                     (each name preceded by its LEB128 length)

A reader of one format throws on the other inside a zenoh callback, which aborts the ROS process, so the
format is chosen per site (`ros2.attachment`) and never guessed on the sending side. A sample without an
attachment is dropped by rmw with an error log.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

COMPACT = "compact"
KEYED = "keyed"
FORMATS = (COMPACT, KEYED)
GID_SIZE = 16
COMPACT_SIZE = 33
KEYED_SIZE = 77

_COMPACT = struct.Struct("<qqB")
_I64 = struct.Struct("<q")
_NAMES = (b"sequence_number", b"source_timestamp", b"source_gid")


@dataclass(frozen=True, slots=True)
class Attachment:
    """One sample's attachment: the publisher's own count from 1, the source time (ns since epoch), its GID."""

    seq: int
    stamp_ns: int
    gid: bytes


def encode(att: Attachment, fmt: str = COMPACT) -> bytes:
    """The attachment bytes in `fmt` (compact or keyed)."""
    if len(att.gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(att.gid)}")
    if fmt == COMPACT:
        return _COMPACT.pack(att.seq, att.stamp_ns, GID_SIZE) + att.gid
    if fmt == KEYED:
        seq_name, ts_name, gid_name = (_lv(n) for n in _NAMES)
        return (seq_name + _I64.pack(att.seq) + ts_name + _I64.pack(att.stamp_ns) + gid_name
                + bytes([GID_SIZE]) + att.gid)
    raise ValueError(f"unknown attachment format {fmt!r} (compact or keyed)")


def decode(raw: bytes, fmt: str = COMPACT) -> Attachment:
    """The attachment of a received sample in `fmt`; ValueError when it is not that format (never guessed)."""
    if fmt == COMPACT:
        if len(raw) < COMPACT_SIZE:
            raise ValueError(f"a compact attachment has {COMPACT_SIZE} bytes, got {len(raw)}")
        seq, stamp, size = _COMPACT.unpack_from(raw)
        if size != GID_SIZE:
            raise ValueError(f"the GID length byte is {size}, expected {GID_SIZE}")
        return Attachment(seq, stamp, bytes(raw[17:33]))
    if fmt == KEYED:
        pos = 0
        numbers: list[int] = []
        for name in _NAMES[:2]:
            pos = _expect(raw, pos, name)
            if len(raw) < pos + 8:
                raise ValueError("a keyed attachment ends inside a number")
            numbers.append(_I64.unpack_from(raw, pos)[0])
            pos += 8
        pos = _expect(raw, pos, _NAMES[2])
        if len(raw) < pos + 1 + GID_SIZE or raw[pos] != GID_SIZE:
            raise ValueError("a keyed attachment's GID is not 16 bytes")
        return Attachment(numbers[0], numbers[1], bytes(raw[pos + 1 : pos + 1 + GID_SIZE]))
    raise ValueError(f"unknown attachment format {fmt!r} (compact or keyed)")


def _lv(name: bytes) -> bytes:
    assert len(name) < 0x80  # one LEB128 byte: every name here is short
    return bytes([len(name)]) + name


def _expect(raw: bytes, pos: int, name: bytes) -> int:
    want = _lv(name)
    if raw[pos : pos + len(want)] != want:
        raise ValueError(f"a keyed attachment lacks '{name.decode()}' at byte {pos}")
    return pos + len(want)
