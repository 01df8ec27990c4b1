"""The checksums serial devices put on their frames: sum8, xor8, CRC-16/MODBUS and JBD's negated 16-bit sum.

Pure functions of bytes; the configurable `frames` codec picks one by name (`CHECKSUMS`), the JBD and Daly
codecs call theirs directly.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from gatewayd.codecs.rtu_frame import crc16

Data = bytes | bytearray | memoryview

__all__ = ["CHECKSUMS", "Checksum", "crc16_modbus", "jbd_sum", "sum8", "xor8"]


def sum8(data: Data) -> int:
    """The low byte of the sum of all bytes (Daly, many hobby protocols)."""
    return sum(data) & 0xFF


def xor8(data: Data) -> int:
    """All bytes XORed together (NMEA 0183's `*hh` checksum)."""
    value = 0
    for byte in data:
        value ^= byte
    return value


def crc16_modbus(data: Data) -> int:
    """CRC-16/MODBUS (poly 0xA001 reflected, init 0xFFFF): the same CRC the Modbus RTU codec uses."""
    return crc16(data)


def jbd_sum(data: Data) -> int:
    """JBD's checksum: 0x10000 minus the 16-bit sum of the bytes, sent high byte first."""
    return (0x10000 - sum(data)) & 0xFFFF


@dataclass(frozen=True, slots=True)
class Checksum:
    """A named checksum: its function and how many bytes (binary) or hex digits / 2 (text) it takes."""

    name: str
    compute: Callable[[Data], int]
    width: int

    def hex(self, data: Data) -> str:
        """The checksum of `data` as upper-case hex digits, `2 * width` of them (how text frames carry it)."""
        return f"{self.compute(data):0{2 * self.width}X}"


CHECKSUMS: Mapping[str, Checksum] = {
    "sum8": Checksum("sum8", sum8, 1),
    "xor8": Checksum("xor8", xor8, 1),
    "crc16_modbus": Checksum("crc16_modbus", crc16_modbus, 2),
}
