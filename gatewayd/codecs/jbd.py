"""The JBD (Xiaoxiang, "smart BMS") UART protocol: frames, basic info (0x03), cell voltages (0x04), name (0x05).

Every frame, either way, at 9600 8N1:

    +------+-------+-------+-----+-------------+-----------+-----------+------+
    | 0xDD | b1    | b2    | len | data (len)  | chk high  | chk low   | 0x77 |
    +------+-------+-------+-----+-------------+-----------+-----------+------+
    request:  b1 = 0xA5 (read) or 0x5A (write), b2 = register
    response: b1 = register, b2 = status (0x00 ok, 0x80 error)
    chk = 0x10000 - sum(b2, len, data) (16 bits, high byte first)

A read request has no data: `DD A5 03 00 FF FD 77`. All numbers are big-endian. Basic info (0x03):

    0  u16 pack voltage, 10 mV        2  i16 current, 10 mA (+ charging)   4  u16 remaining, 10 mAh
    6  u16 nominal capacity, 10 mAh   8  u16 cycles                        10 u16 date (y-2000)<<9 | m<<5 | d
    12 u16 balance, cells 1-16        14 u16 balance, cells 17-32          16 u16 protection bits (below)
    18 u8  software version           19 u8  state of charge, %            20 u8  FETs: bit0 charge, bit1 discharge
    21 u8  cell count                 22 u8  NTC count N                   23 N x u16 temperature, 0.1 K
    (newer firmware appends more bytes, which are ignored)

Cell voltages (0x04): one u16 per cell, mV. Device name (0x05): ASCII text.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

from gatewayd.codecs.checksums import jbd_sum
from gatewayd.codecs.frames import Check, Deframer, Malformed

__all__ = [
    "BASIC_INFO", "CELL_VOLTAGES", "DEVICE_NAME", "PROTECTION_BITS", "BasicInfo", "JbdDeframer", "Response",
    "balance_cells", "decode_basic", "decode_cells", "decode_name", "decode_response", "encode_basic",
    "encode_cells", "encode_request", "encode_response", "protection_names",
]

START = 0xDD
END = 0x77
READ = 0xA5
WRITE = 0x5A
OK = 0x00
ERROR = 0x80

BASIC_INFO = 0x03
CELL_VOLTAGES = 0x04
DEVICE_NAME = 0x05

KELVIN_OFFSET = 2731  # tenths of a kelvin at 0 degC

# The protection bits gatewayd publishes, JBD's own layout (bit 0 first). Daly's faults are mapped onto the
# same bits (gatewayd.codecs.daly), so one segment layout and one dump serve both; bit 13 collects Daly's
# faults that have no JBD counterpart.
PROTECTION_BITS: tuple[str, ...] = (
    "cell_overvoltage",
    "cell_undervoltage",
    "pack_overvoltage",
    "pack_undervoltage",
    "charge_overtemperature",
    "charge_undertemperature",
    "discharge_overtemperature",
    "discharge_undertemperature",
    "charge_overcurrent",
    "discharge_overcurrent",
    "short_circuit",
    "frontend_ic_error",
    "fet_locked",
    "other_fault",
)

_BASIC_HEAD = struct.Struct(">HhHHHHHHHBBBBB")  # the 23 bytes before the temperatures


def protection_names(bits: int) -> list[str]:
    """The names of the protection bits set in `bits` (unknown bits as `bit14`, `bit15`)."""
    names = []
    for bit in range(16):
        if bits >> bit & 1:
            names.append(PROTECTION_BITS[bit] if bit < len(PROTECTION_BITS) else f"bit{bit}")
    return names


def balance_cells(bits: int, cells: int) -> tuple[bool, ...]:
    """Per cell (cell 1 first), whether its balancing resistor is on."""
    return tuple(bool(bits >> i & 1) for i in range(cells))


class BasicInfo(NamedTuple):
    """Register 0x03 in engineering units: V, A (positive while charging), Ah, degC."""

    voltage: float
    current: float
    remaining: float
    nominal: float
    cycles: int
    manufactured: tuple[int, int, int]  # (year, month, day)
    balance: int  # bit i: cell i+1 balancing
    protection: int  # PROTECTION_BITS
    version: int
    soc: int  # percent
    charge_fet: bool
    discharge_fet: bool
    cells: int
    temperatures: tuple[float, ...]


class Response(NamedTuple):
    """A response frame's register, status and data."""

    register: int
    status: int
    data: bytes


def _frame(b1: int, b2: int, data: bytes) -> bytes:
    if len(data) > 255:
        raise ValueError(f"a JBD frame carries at most 255 data bytes, not {len(data)}")
    covered = bytes((b2, len(data))) + data
    return bytes((START, b1)) + covered + jbd_sum(covered).to_bytes(2, "big") + bytes((END,))


def encode_request(register: int) -> bytes:
    """A read request for `register` (what the master sends)."""
    return _frame(READ, register, b"")


def encode_response(register: int, data: bytes, status: int = OK) -> bytes:
    """A response frame (what the BMS sends)."""
    return _frame(register, status, data)


def decode_response(frame: bytes) -> Response:
    """The parts of one whole frame as `JbdDeframer` hands it out."""
    return Response(frame[1], frame[2], frame[4:-3])


class JbdDeframer(Deframer):
    """Whole JBD frames (start, length, checksum and end byte checked) out of a byte stream."""

    def __init__(self) -> None:
        super().__init__(max_buffer=2 * (7 + 255))

    def find(self, buf: bytearray, pos: int) -> int:
        return buf.find(START, pos)

    def check(self, buf: bytearray, i: int) -> tuple[Check, int]:
        if len(buf) - i < 4:
            return Check.MORE, 0
        length = 7 + buf[i + 3]
        if len(buf) - i < length:
            return Check.MORE, 0
        if buf[i + length - 1] != END:
            return Check.BAD, 0
        given = buf[i + length - 3] << 8 | buf[i + length - 2]
        if given != jbd_sum(memoryview(buf)[i + 2 : i + length - 3]):
            return Check.BAD, 0
        return Check.GOOD, length


def decode_basic(data: bytes) -> BasicInfo:
    """Register 0x03's data; Malformed when it is shorter than its own NTC count says."""
    if len(data) < _BASIC_HEAD.size:
        raise Malformed(f"basic info has {len(data)} bytes, at least {_BASIC_HEAD.size} expected")
    (volt, amp, remaining, nominal, cycles, date, bal_lo, bal_hi, prot, version, soc, fets, cells,
     ntcs) = _BASIC_HEAD.unpack_from(data)  # fmt: skip
    if len(data) < _BASIC_HEAD.size + 2 * ntcs:
        raise Malformed(f"basic info announces {ntcs} temperatures but has {len(data)} bytes")
    temps = struct.unpack_from(f">{ntcs}H", data, _BASIC_HEAD.size)
    return BasicInfo(
        voltage=volt / 100,
        current=amp / 100,
        remaining=remaining / 100,
        nominal=nominal / 100,
        cycles=cycles,
        manufactured=(2000 + (date >> 9), date >> 5 & 0x0F, date & 0x1F),
        balance=bal_hi << 16 | bal_lo,
        protection=prot,
        version=version,
        soc=soc,
        charge_fet=bool(fets & 1),
        discharge_fet=bool(fets & 2),
        cells=cells,
        temperatures=tuple((t - KELVIN_OFFSET) / 10 for t in temps),
    )


def encode_basic(info: BasicInfo) -> bytes:
    """Register 0x03's data for `info` (values rounded to the wire's units), as a BMS sends it."""
    year, month, day = info.manufactured
    head = _BASIC_HEAD.pack(
        _u16(info.voltage * 100), max(-32768, min(32767, round(info.current * 100))), _u16(info.remaining * 100),
        _u16(info.nominal * 100), _u16(info.cycles), (year - 2000) << 9 | month << 5 | day,
        info.balance & 0xFFFF, info.balance >> 16 & 0xFFFF, info.protection & 0xFFFF, info.version & 0xFF,
        max(0, min(100, info.soc)), int(info.charge_fet) | int(info.discharge_fet) << 1, info.cells,
        len(info.temperatures),
    )
    return head + b"".join(_u16(t * 10 + KELVIN_OFFSET).to_bytes(2, "big") for t in info.temperatures)


def decode_cells(data: bytes) -> tuple[float, ...]:
    """Register 0x04's data: every cell's voltage in V; Malformed for an odd length."""
    if len(data) % 2:
        raise Malformed(f"cell voltages need an even byte count, got {len(data)}")
    return tuple([mv / 1000 for mv in struct.unpack(f">{len(data) // 2}H", data)])


def encode_cells(volts: Sequence[float]) -> bytes:
    """Register 0x04's data for these cell voltages (V)."""
    return b"".join(_u16(v * 1000).to_bytes(2, "big") for v in volts)


def decode_name(data: bytes) -> str:
    """Register 0x05's data: the device's name (non-printable bytes dropped)."""
    return "".join(ch for ch in data.decode("latin-1") if ch.isprintable()).strip()


def _u16(x: float) -> int:
    return max(0, min(0xFFFF, round(x)))
