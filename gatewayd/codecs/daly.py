"""The Daly BMS UART protocol: 13-byte frames and the status commands 0x90-0x98.

Every frame, either way, at 9600 8N1:

    +------+------+---------+------+------------------+---------+
    | 0xA5 | addr | command | 0x08 | data (8 bytes)   | sum8    |
    +------+------+---------+------+------------------+---------+
    addr: 0x40 from the host (gatewayd), 0x01 from the BMS; sum8 = low byte of the sum of the first 12 bytes

A request carries 8 zero data bytes. All numbers are big-endian. The commands read here:

    0x90  u16 pack voltage 0.1 V, u16 gathered voltage 0.1 V, u16 current 0.1 A offset 30000 (+ charging),
          u16 state of charge 0.1 %
    0x91  u16 highest cell mV, u8 its cell number, u16 lowest cell mV, u8 its cell number
    0x92  u8 highest temperature degC + 40, u8 its sensor, u8 lowest + 40, u8 its sensor
    0x93  u8 state (0 idle, 1 charging, 2 discharging), u8 charge FET, u8 discharge FET, u8 life, u32 remaining mAh
    0x94  u8 cell count, u8 temperature sensor count, u8 charger, u8 load, u8 DI/DO bits, u16 cycles
    0x95  cell voltages, several frames: u8 frame number (from 1), 3 x u16 mV, 1 spare byte
    0x96  temperatures, several frames: u8 frame number (from 1), 7 x u8 degC + 40
    0x97  balance bits: bit i of the 48-bit field (byte 0 first, bit 0 first) is cell i + 1
    0x98  failure bits: 7 bytes of flags, then a fault code (mapped onto `jbd.PROTECTION_BITS` below)
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

from gatewayd.codecs.checksums import sum8
from gatewayd.codecs.frames import Check, Deframer, Malformed
from gatewayd.codecs.jbd import PROTECTION_BITS

__all__ = [
    "BALANCE",
    "CELLS",
    "FAILURES",
    "LENGTH",
    "MINMAX_CELL",
    "MINMAX_TEMP",
    "MOS",
    "SOC",
    "STATUS",
    "TEMPERATURES",
    "DalyDeframer",
    "Frame",
    "Mos",
    "Soc",
    "Status",
    "decode_balance",
    "decode_cells_frame",
    "decode_failures",
    "decode_frame",
    "decode_minmax_cell",
    "decode_mos",
    "decode_soc",
    "decode_status",
    "decode_temps_frame",
    "encode_frame",
    "encode_request",
    "failure_names",
    "protection_of",
]

START = 0xA5
HOST = 0x40
BMS = 0x01
LENGTH = 13
DATA_LENGTH = 8
TEMP_OFFSET = 40
CURRENT_OFFSET = 30000

SOC = 0x90
MINMAX_CELL = 0x91
MINMAX_TEMP = 0x92
MOS = 0x93
STATUS = 0x94
CELLS = 0x95
TEMPERATURES = 0x96
BALANCE = 0x97
FAILURES = 0x98

CELLS_PER_FRAME = 3
TEMPS_PER_FRAME = 7

# 0x98's flags, (byte, bit) -> name, as Daly's documentation lists them; level 2 is the protection itself.
FAILURES_BITS: dict[tuple[int, int], str] = {
    (0, 0): "cell_voltage_high_1", (0, 1): "cell_voltage_high_2", (0, 2): "cell_voltage_low_1",
    (0, 3): "cell_voltage_low_2", (0, 4): "pack_voltage_high_1", (0, 5): "pack_voltage_high_2",
    (0, 6): "pack_voltage_low_1", (0, 7): "pack_voltage_low_2",
    (1, 0): "charge_temperature_high_1", (1, 1): "charge_temperature_high_2", (1, 2): "charge_temperature_low_1",
    (1, 3): "charge_temperature_low_2", (1, 4): "discharge_temperature_high_1",
    (1, 5): "discharge_temperature_high_2", (1, 6): "discharge_temperature_low_1",
    (1, 7): "discharge_temperature_low_2",
    (2, 0): "charge_overcurrent_1", (2, 1): "charge_overcurrent_2", (2, 2): "discharge_overcurrent_1",
    (2, 3): "discharge_overcurrent_2", (2, 4): "soc_high_1", (2, 5): "soc_high_2", (2, 6): "soc_low_1",
    (2, 7): "soc_low_2",
    (3, 0): "cell_difference_1", (3, 1): "cell_difference_2", (3, 2): "temperature_difference_1",
    (3, 3): "temperature_difference_2",
    (4, 0): "charge_fet_overtemperature", (4, 1): "discharge_fet_overtemperature",
    (4, 2): "charge_fet_sensor_error", (4, 3): "discharge_fet_sensor_error", (4, 4): "charge_fet_stuck",
    (4, 5): "discharge_fet_stuck", (4, 6): "charge_fet_open", (4, 7): "discharge_fet_open",
    (5, 0): "afe_error", (5, 1): "cell_sense_lost", (5, 2): "temperature_sensor_error", (5, 3): "eeprom_error",
    (5, 4): "rtc_error", (5, 5): "precharge_failed", (5, 6): "communication_failed",
    (5, 7): "internal_communication_failed",
    (6, 0): "current_module_fault", (6, 1): "pack_voltage_sense_fault", (6, 2): "short_circuit",
    (6, 3): "low_voltage_charge_forbidden",
}

# Level-2 flags (the BMS acted) and hard faults -> the shared protection bit names.
_TO_PROTECTION = {
    "cell_voltage_high_2": "cell_overvoltage", "cell_voltage_low_2": "cell_undervoltage",
    "pack_voltage_high_2": "pack_overvoltage", "pack_voltage_low_2": "pack_undervoltage",
    "charge_temperature_high_2": "charge_overtemperature", "charge_temperature_low_2": "charge_undertemperature",
    "discharge_temperature_high_2": "discharge_overtemperature",
    "discharge_temperature_low_2": "discharge_undertemperature",
    "charge_overcurrent_2": "charge_overcurrent", "discharge_overcurrent_2": "discharge_overcurrent",
    "short_circuit": "short_circuit", "afe_error": "frontend_ic_error",
}
_OTHER = {name for (byte, _), name in FAILURES_BITS.items() if byte >= 4} - set(_TO_PROTECTION)


class Frame(NamedTuple):
    """One frame's address, command and 8 data bytes."""

    address: int
    command: int
    data: bytes


class Soc(NamedTuple):
    """0x90: pack voltage (V), current (A, positive while charging), state of charge (%)."""

    voltage: float
    current: float
    soc: float


class Mos(NamedTuple):
    """0x93: state (0 idle, 1 charging, 2 discharging), FETs, remaining charge (Ah)."""

    state: int
    charge_fet: bool
    discharge_fet: bool
    remaining: float


class Status(NamedTuple):
    """0x94: cell count, temperature sensor count, charger and load present, cycles."""

    cells: int
    temperatures: int
    charger: bool
    load: bool
    cycles: int


def encode_frame(address: int, command: int, data: bytes = bytes(DATA_LENGTH)) -> bytes:
    """A whole frame; `data` is padded with zeros to 8 bytes (ValueError when longer)."""
    if len(data) > DATA_LENGTH:
        raise ValueError(f"a Daly frame carries 8 data bytes, not {len(data)}")
    body = bytes((START, address, command, DATA_LENGTH)) + data.ljust(DATA_LENGTH, b"\0")
    return body + bytes((sum8(body),))


def encode_request(command: int) -> bytes:
    """What the host sends to read `command`."""
    return encode_frame(HOST, command)


def decode_frame(frame: bytes) -> Frame:
    """The parts of one whole frame as `DalyDeframer` hands it out."""
    return Frame(frame[1], frame[2], frame[4:12])


class DalyDeframer(Deframer):
    """Whole 13-byte Daly frames (start, length byte and checksum checked) out of a byte stream."""

    def __init__(self) -> None:
        super().__init__(max_buffer=16 * LENGTH)

    def find(self, buf: bytearray, pos: int) -> int:
        return buf.find(START, pos)

    def check(self, buf: bytearray, i: int) -> tuple[Check, int]:
        if len(buf) - i < LENGTH:
            return (Check.BAD if len(buf) - i > 3 and buf[i + 3] != DATA_LENGTH else Check.MORE), 0
        if buf[i + 3] != DATA_LENGTH or buf[i + LENGTH - 1] != sum8(memoryview(buf)[i : i + LENGTH - 1]):
            return Check.BAD, 0
        return Check.GOOD, LENGTH


def decode_soc(data: bytes) -> Soc:
    """0x90's data."""
    volt, _gathered, amp, soc = struct.unpack(">HHHH", data)
    return Soc(volt / 10, (amp - CURRENT_OFFSET) / 10, soc / 10)


def decode_minmax_cell(data: bytes) -> tuple[float, int, float, int]:
    """0x91's data: (highest cell V, its number, lowest cell V, its number); numbers count from 1."""
    high, high_no, low, low_no = struct.unpack_from(">HBHB", data)
    return high / 1000, high_no, low / 1000, low_no


def decode_mos(data: bytes) -> Mos:
    """0x93's data."""
    state, charge, discharge, _life, remaining = struct.unpack(">BBBBI", data)
    return Mos(state, bool(charge), bool(discharge), remaining / 1000)


def decode_status(data: bytes) -> Status:
    """0x94's data."""
    cells, temps, charger, load, _dio, cycles = struct.unpack_from(">BBBBBH", data)
    return Status(cells, temps, bool(charger), bool(load), cycles)


def decode_cells_frame(data: bytes) -> tuple[int, tuple[float, ...]]:
    """One 0x95 frame: (its number from 1, three cell voltages in V)."""
    number, *mv = struct.unpack_from(">BHHH", data)
    if number < 1:
        raise Malformed(f"cell voltage frame number {number}")
    return number, tuple(v / 1000 for v in mv)


def decode_temps_frame(data: bytes) -> tuple[int, tuple[float, ...]]:
    """One 0x96 frame: (its number from 1, seven temperatures in degC)."""
    if data[0] < 1:
        raise Malformed(f"temperature frame number {data[0]}")
    return data[0], tuple(float(t - TEMP_OFFSET) for t in data[1:8])


def decode_balance(data: bytes) -> int:
    """0x97's data: bit i set while cell i + 1 balances."""
    return int.from_bytes(data[:6], "little")


def decode_failures(data: bytes) -> frozenset[str]:
    """0x98's data: the names of the flags set."""
    return frozenset(name for (byte, bit), name in FAILURES_BITS.items() if data[byte] >> bit & 1)


def failure_names(flags: frozenset[str]) -> list[str]:
    """Flags in the order Daly lists them."""
    return [name for name in FAILURES_BITS.values() if name in flags]


def protection_of(flags: frozenset[str]) -> int:
    """The shared protection bits (`jbd.PROTECTION_BITS`) for a set of Daly failure flags."""
    bits = 0
    for name in flags:
        if name in _TO_PROTECTION:
            bits |= 1 << PROTECTION_BITS.index(_TO_PROTECTION[name])
        elif name in _OTHER:
            bits |= 1 << PROTECTION_BITS.index("other_fault")
    return bits


# -- what a BMS sends (the simulator) ------------------------------------------------------------------------


def encode_soc(voltage: float, current: float, soc: float) -> bytes:
    """0x90's data."""
    amp = max(0, min(0xFFFF, round(current * 10) + CURRENT_OFFSET))
    return struct.pack(">HHHH", _u16(voltage * 10), _u16(voltage * 10), amp, _u16(soc * 10))


def encode_minmax_cell(high: float, high_no: int, low: float, low_no: int) -> bytes:
    """0x91's data."""
    return struct.pack(">HBHB", _u16(high * 1000), high_no, _u16(low * 1000), low_no).ljust(DATA_LENGTH, b"\0")


def encode_minmax_temp(high: float, high_no: int, low: float, low_no: int) -> bytes:
    """0x92's data."""
    return bytes((_u8(high + TEMP_OFFSET), high_no, _u8(low + TEMP_OFFSET), low_no)).ljust(DATA_LENGTH, b"\0")


def encode_mos(mos: Mos, life: int = 0) -> bytes:
    """0x93's data."""
    remaining = max(0, min(0xFFFFFFFF, round(mos.remaining * 1000)))
    return struct.pack(">BBBBI", mos.state, int(mos.charge_fet), int(mos.discharge_fet), life & 0xFF, remaining)


def encode_status(status: Status) -> bytes:
    """0x94's data."""
    return struct.pack(">BBBBBH", status.cells, status.temperatures, int(status.charger), int(status.load), 0,
                       _u16(status.cycles)).ljust(DATA_LENGTH, b"\0")


def encode_cells(volts: Sequence[float]) -> list[bytes]:
    """0x95's frames' data for these cell voltages (V): three per frame, the last padded with zeros."""
    out = []
    for n, i in enumerate(range(0, len(volts), CELLS_PER_FRAME), start=1):
        chunk = [_u16(v * 1000) for v in volts[i : i + CELLS_PER_FRAME]]
        chunk += [0] * (CELLS_PER_FRAME - len(chunk))
        out.append(struct.pack(">BHHH", n, *chunk) + b"\0")
    return out


def encode_temps(temps: Sequence[float]) -> list[bytes]:
    """0x96's frames' data for these temperatures (degC): seven per frame."""
    out = []
    for n, i in enumerate(range(0, len(temps), TEMPS_PER_FRAME), start=1):
        chunk = bytes(_u8(t + TEMP_OFFSET) for t in temps[i : i + TEMPS_PER_FRAME])
        out.append((bytes((n,)) + chunk).ljust(DATA_LENGTH, b"\0"))
    return out


def encode_balance(bits: int) -> bytes:
    """0x97's data."""
    return (bits & (1 << 48) - 1).to_bytes(6, "little").ljust(DATA_LENGTH, b"\0")


def encode_failures(flags: frozenset[str]) -> bytes:
    """0x98's data."""
    data = bytearray(DATA_LENGTH)
    for (byte, bit), name in FAILURES_BITS.items():
        if name in flags:
            data[byte] |= 1 << bit
    return bytes(data)


def _u16(x: float) -> int:
    return max(0, min(0xFFFF, round(x)))


def _u8(x: float) -> int:
    return max(0, min(0xFF, round(x)))


def flags_of(protection: int) -> frozenset[str]:
    """The Daly failure flags a BMS raises for the shared protection bits (what the simulator sends)."""
    names = {name for i, name in enumerate(PROTECTION_BITS) if protection >> i & 1}
    flags = {flag for flag, bit_name in _TO_PROTECTION.items() if bit_name in names}
    if "other_fault" in names:
        flags.add("eeprom_error")
    return frozenset(flags)
