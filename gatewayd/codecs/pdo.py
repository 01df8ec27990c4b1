"""CANopen PDO payloads, precompiled: one `struct.Struct` per PDO mapping, built once at boot.

A PDO carries the mapped objects back to back, little-endian, with no gaps (CiA 301 7.2.2); its mapping
parameter (0x1600.., 0x1A00..) lists them as 32-bit words `0xIIIISSLL`: index, subindex, length in bits.
Decoding a received PDO is then one `unpack` of the whole frame, not one object lookup per variable.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

# CiA 301 data type codes (object dictionary 0x0001..) -> struct format character; only whole-byte types
# can be mapped by gatewayd (drives map 8, 16 and 32-bit objects).
DATA_TYPES: dict[int, str] = {
    0x01: "?",  # BOOLEAN (one byte when mapped whole)
    0x02: "b",  # INTEGER8
    0x03: "h",  # INTEGER16
    0x04: "i",  # INTEGER32
    0x05: "B",  # UNSIGNED8
    0x06: "H",  # UNSIGNED16
    0x07: "I",  # UNSIGNED32
    0x08: "f",  # REAL32
    0x11: "d",  # REAL64
    0x15: "q",  # INTEGER64
    0x1B: "Q",  # UNSIGNED64
}


@dataclass(frozen=True, slots=True)
class Entry:
    """One mapped object: where it lives in the object dictionary and its struct format character."""

    index: int
    subindex: int
    fmt: str

    @property
    def bits(self) -> int:
        return struct.calcsize("<" + self.fmt) * 8

    @property
    def word(self) -> int:
        """The mapping parameter's word for this entry (0xIIIISSLL)."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


def entry(index: int, subindex: int, data_type: int) -> Entry:
    """The Entry of an object of CiA 301 `data_type`; ValueError for a type that cannot be mapped whole."""
    fmt = DATA_TYPES.get(data_type)
    if fmt is None:
        raise ValueError(f"0x{index:04X}.{subindex} has data type 0x{data_type:02X}, which cannot be mapped")
    return Entry(index, subindex, fmt)


class Layout:
    """A PDO's mapping with its precompiled struct; `decode` and `encode` are the hot path."""

    __slots__ = ("_struct", "entries", "size")

    def __init__(self, entries: Sequence[Entry]) -> None:
        self.entries = tuple(entries)
        self._struct = struct.Struct("<" + "".join(e.fmt for e in self.entries))
        self.size = self._struct.size
        if self.size > 8:
            raise ValueError(f"a PDO of {self.size} bytes does not fit a classic CAN frame (8 bytes)")

    @property
    def words(self) -> tuple[int, ...]:
        """The mapping parameter's entries, as written to sub 1..n of 0x1600+n / 0x1A00+n."""
        return tuple(e.word for e in self.entries)

    def decode(self, data: bytes | bytearray) -> tuple[int | float | bool, ...]:
        """The mapped values of one PDO; ValueError when the frame's length is not the mapping's."""
        if len(data) != self.size:
            raise ValueError(f"PDO of {len(data)} bytes, mapping needs {self.size}")
        return self._struct.unpack(data)

    def encode(self, *values: int | float | bool) -> bytes:
        """One PDO's payload from the values in mapping order (struct.error when one does not fit)."""
        return self._struct.pack(*values)


def unpack_word(word: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a mapping parameter word."""
    return word >> 16, (word >> 8) & 0xFF, word & 0xFF
