"""A Modbus slave's four tables per unit id and its answers to request PDUs, for the RTU simulator.

The same typed access as `tools.sim.server.SimServer` (`get`/`set` through gatewayd's codec, `get_words`/
`set_words` raw, an async `on_write` hook run in order, `settled()`), so a device model can be written once
and served over TCP or RTU. Answers follow Modbus Application Protocol v1.1b3: exception 1 for a function
it does not know, 2 for an address outside the table, 3 for a count or value the function does not allow.
"""

from __future__ import annotations

import asyncio
import contextlib

from gatewayd.codecs.modbus import (
    MAX_READ_BITS,
    MAX_READ_REGISTERS,
    MAX_WRITE_BITS,
    MAX_WRITE_REGISTERS,
    pack_raw,
    unpack_raw,
)
from gatewayd.model import Encoding, Register, Table

_READ_TABLE = {1: Table.COIL, 2: Table.DISCRETE, 3: Table.HOLDING, 4: Table.INPUT}
_WRITE_TABLE = {5: Table.COIL, 15: Table.COIL, 6: Table.HOLDING, 16: Table.HOLDING}

Write = tuple[int, Table, int, tuple[int, ...]]


class _Refused(Exception):
    def __init__(self, code: int) -> None:
        self.code = code


class Tables:
    """Coils, discrete inputs, input and holding registers of `size` entries for each unit id, zero at first."""

    def __init__(self, units: tuple[int, ...], size: int) -> None:
        if not units or any(not 1 <= u <= 247 for u in units):
            raise ValueError(f"unit ids must be 1..247, got {units}")
        self.units = units
        self.size = size
        self._tables = {(u, t): [0] * size for u in units for t in Table}
        self._writes: asyncio.Queue[Write] = asyncio.Queue()
        self._consumer: asyncio.Task[None] | None = None

    # -- the device's own view ----------------------------------------------------------------------------------

    async def get_words(self, table: Table, address: int, count: int = 1, *, unit: int | None = None
                        ) -> tuple[int, ...]:
        """Raw words (registers) or bits (0/1) of one table."""
        self._check(address, count)
        return tuple(self._tables[(self._unit(unit), table)][address : address + count])

    async def set_words(self, table: Table, address: int, values: tuple[int, ...] | list[int], *,
                        unit: int | None = None) -> None:
        """Put raw words or bits (0/1) into any table (the device's own view of its memory)."""
        self._check(address, len(values))
        store = self._tables[(self._unit(unit), table)]
        store[address : address + len(values)] = [int(bool(v)) if table.is_bits else int(v) for v in values]

    async def get(self, register: Register, *, unit: int | None = None) -> int | float | str | bool:
        """The raw value at a register, decoded with the codec (no scale or offset)."""
        count = register.count if register.encoding is Encoding.STRING else register.encoding.words
        return unpack_raw(register, await self.get_words(register.table, register.address, count, unit=unit))

    async def set(self, register: Register, raw: int | float | str | bool, *, unit: int | None = None) -> None:
        """Put a raw value at a register, encoded with the codec; a `bit` of a register is read-modify-written."""
        if register.encoding is Encoding.BIT and not register.table.is_bits and register.bit is not None:
            (word,) = await self.get_words(register.table, register.address, unit=unit)
            mask = 1 << register.bit
            word = (word | mask) if raw else (word & ~mask)
            await self.set_words(register.table, register.address, (word,), unit=unit)
            return
        await self.set_words(register.table, register.address, pack_raw(register, raw), unit=unit)

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        """Called, in order, after a master's write has reached the table; the device model reacts here."""

    async def settled(self) -> None:
        """Wait until `on_write` has handled every write received so far (instead of sleeping)."""
        await self._writes.join()
        if self._consumer is not None and self._consumer.done() and self._consumer.exception():
            raise RuntimeError("the simulator's on_write failed") from self._consumer.exception()

    def start_writes(self) -> None:
        """Start handing writes to `on_write` (on the running loop)."""
        if self._consumer is None:
            self._consumer = asyncio.get_running_loop().create_task(self._consume(), name="rtu sim writes")

    async def stop_writes(self) -> None:
        if self._consumer is not None:
            self._consumer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._consumer
            self._consumer = None

    # -- the line's view ----------------------------------------------------------------------------------------

    def apply(self, unit: int, pdu: bytes) -> bytes:
        """Carry out one request PDU for `unit`; the reply PDU (an exception reply when refused)."""
        function = pdu[0]
        try:
            if function in _READ_TABLE:
                return self._read(unit, _READ_TABLE[function], pdu)
            if function in _WRITE_TABLE:
                return self._write(unit, function, pdu)
            raise _Refused(1)
        except _Refused as refused:
            return bytes((function | 0x80, refused.code))

    def _read(self, unit: int, table: Table, pdu: bytes) -> bytes:
        address, count = _pair(pdu)
        limit = MAX_READ_BITS if table.is_bits else MAX_READ_REGISTERS
        if len(pdu) != 5 or not 1 <= count <= limit:
            raise _Refused(3)
        self._refuse_outside(address, count)
        values = self._tables[(unit, table)][address : address + count]
        if table.is_bits:
            data = bytearray((count + 7) // 8)
            for i, v in enumerate(values):
                data[i // 8] |= v << (i % 8)
        else:
            data = bytearray(b"".join(v.to_bytes(2, "big") for v in values))
        return bytes((pdu[0], len(data))) + bytes(data)

    def _write(self, unit: int, function: int, pdu: bytes) -> bytes:
        table = _WRITE_TABLE[function]
        address, second = _pair(pdu)
        if function in (5, 6):
            if len(pdu) != 5 or (function == 5 and second not in (0x0000, 0xFF00)):
                raise _Refused(3)
            values = [int(second == 0xFF00)] if function == 5 else [second]
            reply = pdu
        else:
            count, data = second, pdu[6:]
            size = (count + 7) // 8 if table.is_bits else 2 * count
            limit = MAX_WRITE_BITS if table.is_bits else MAX_WRITE_REGISTERS
            if not 1 <= count <= limit or len(pdu) < 6 or pdu[5] != size or len(data) != size:
                raise _Refused(3)
            if table.is_bits:
                values = [(data[i // 8] >> (i % 8)) & 1 for i in range(count)]
            else:
                values = [int.from_bytes(data[i : i + 2], "big") for i in range(0, size, 2)]
            reply = pdu[:5]
        self._refuse_outside(address, len(values))
        self._tables[(unit, table)][address : address + len(values)] = values
        self._writes.put_nowait((unit, table, address, tuple(values)))
        return reply

    async def _consume(self) -> None:
        while True:
            unit, table, address, values = await self._writes.get()
            try:
                await self.on_write(unit, table, address, values)
            finally:
                self._writes.task_done()

    def _refuse_outside(self, address: int, count: int) -> None:
        if address + count > self.size:
            raise _Refused(2)

    def _unit(self, unit: int | None) -> int:
        if unit is None:
            return self.units[0]
        if unit not in self.units:
            raise KeyError(f"unit {unit} is not simulated (units: {self.units})")
        return unit

    def _check(self, address: int, count: int) -> None:
        if address < 0 or count < 0 or address + count > self.size:
            raise IndexError(f"{address}..{address + count - 1} is outside 0..{self.size - 1}")


def _pair(pdu: bytes) -> tuple[int, int]:
    """The two big-endian 16-bit numbers after the function code (address, then count or value)."""
    if len(pdu) < 5:
        raise _Refused(3)
    return int.from_bytes(pdu[1:3], "big"), int.from_bytes(pdu[3:5], "big")
