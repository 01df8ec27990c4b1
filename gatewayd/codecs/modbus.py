"""Modbus register codec: plan coalesced reads/writes, decode registers to field values, encode commands.

Pure functions only. Registers are 16-bit unsigned ints; bits (coils, discrete inputs) are 0/1 ints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from gatewayd.model import Field, Register, Result, Table, Value, WriteFc

# Protocol limits (Modbus Application Protocol v1.1b3).
MAX_READ_REGISTERS = 125
MAX_READ_BITS = 2000
MAX_WRITE_REGISTERS = 123
MAX_WRITE_BITS = 1968


@dataclass(frozen=True, slots=True)
class ReadRequest:
    """One read function call: `count` registers or bits from `address` of `table`."""

    table: Table
    address: int
    count: int


@dataclass(frozen=True, slots=True)
class WriteRequest:
    """One write function call. `single` selects FC5/FC6 (one value) instead of FC15/FC16."""

    table: Table
    address: int
    values: tuple[int, ...]
    single: bool = False


# What a poll read: (table, address) -> register word or bit (0/1).
RegisterImage = Mapping[tuple[Table, int], int]


@dataclass(frozen=True, slots=True)
class Encoded:
    """A command value made ready for the wire.

    `words` maps (table, address) to what must be written; empty when `result` is REFUSED. `value` is the
    engineering value that will actually reach the device (the clamped one when CLAMPED).
    """

    words: Mapping[tuple[Table, int], int]
    result: Result
    value: Value | None
    reason: str | None = None


def span(field: Field) -> int:
    """Wire units (registers or bits) the field's `source`/`target` covers, arrays and structs included."""
    raise NotImplementedError


def plan_reads(
    fields: Sequence[Field],
    *,
    max_gap: int,
    max_registers: int = MAX_READ_REGISTERS,
    max_bits: int = MAX_READ_BITS,
) -> tuple[ReadRequest, ...]:
    """Fewest read requests covering every field's `source`, bridging gaps of at most `max_gap` units."""
    raise NotImplementedError


def decode(field: Field, image: RegisterImage) -> Value:
    """The field's engineering value from a register image (`raw * scale + offset`, per element)."""
    raise NotImplementedError


def encode(field: Field, value: Value) -> Encoded:
    """Invert scale/offset, round, range-check (min/max with on_range, then the encoding) a command value."""
    raise NotImplementedError


def plan_writes(
    words: Mapping[tuple[Table, int], int],
    *,
    write_fc: WriteFc,
    max_registers: int = MAX_WRITE_REGISTERS,
    max_bits: int = MAX_WRITE_BITS,
) -> tuple[WriteRequest, ...]:
    """Fewest write requests for these words: contiguous runs coalesced, FC chosen per `write_fc`."""
    raise NotImplementedError


def pack_raw(register: Register, raw: int | float | str | bool) -> tuple[int, ...]:
    """One raw (unscaled) value as register words per the register's encoding and byte/word order."""
    raise NotImplementedError


def unpack_raw(register: Register, words: Sequence[int]) -> int | float | str | bool:
    """The raw (unscaled) value in these words, the inverse of `pack_raw`."""
    raise NotImplementedError
