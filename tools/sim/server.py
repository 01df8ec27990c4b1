"""A Modbus TCP device simulator: a pymodbus 3.16 server on loopback with typed table access and fault injection.

The four tables of every unit id live in pymodbus's SimDevice datastore (the API 3.16 keeps for 4.0; the
old ModbusServerContext/ModbusSequentialDataBlock classes are deprecated). The simulator and the tests
reach them through the server's own async get/set calls, with values packed by gatewayd's codec, so the
simulator speaks exactly what the daemon parses.

Fault injection, for tests (all of it only affects requests from clients, never `get`/`set`):
- `exception_code = 2`: every request is answered with that Modbus exception.
- `delay = 0.3`: every request is answered that many seconds late. pymodbus's server stamps a late reply
  with the transaction id of the last request received on that connection, so a client that sends again
  after a timeout on the same connection can take the late reply for its new request.
- `reply_delay = 0.3`: every reply is sent that many seconds after it was made, with its own transaction id
  (unlike `delay`): a well-behaved device that is slow, whose late replies a client can recognise. Works
  for every pymodbus server class a subclass serves (TCP, UDP, RTU framers): the delay is put on each
  connection's send as the connection first carries a request.
- `refused_functions = {5, 6}`: those function codes are answered with ILLEGAL_FUNCTION (a device that
  accepts only FC15/FC16).
- `set_half_open(True)`: TCP connections are accepted (and kept) but requests are never answered, as with
  a peer whose application hung or a link that died without a FIN.
- `stop()` then `start()`: the server goes away (clients see the connection close, new connects are
  refused) and comes back on the same port; table contents survive, like retentive PLC memory.
"""

from __future__ import annotations

import asyncio
import contextlib
from functools import partial
from typing import Any, Self, cast

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from gatewayd.codecs.modbus import pack_raw, unpack_raw
from gatewayd.model import Encoding, Register, Table

# Function codes the simulator uses to reach each table itself (pymodbus routes by function code).
_GET_FC = {Table.COIL: 1, Table.DISCRETE: 2, Table.HOLDING: 3, Table.INPUT: 4}
_SET_FC = {Table.COIL: 15, Table.DISCRETE: 2, Table.HOLDING: 16, Table.INPUT: 4}
# Client function codes that write, and the table they write.
_WRITE_TABLE = {
    5: Table.COIL,
    15: Table.COIL,
    6: Table.HOLDING,
    16: Table.HOLDING,
    22: Table.HOLDING,
    23: Table.HOLDING,
}

Write = tuple[int, Table, int, tuple[int, ...]]


MUTE_FOR = 30.0  # how long a muted unit's request is held (longer than any client timeout)


class SimServer:
    """A Modbus TCP server on `host:port` (port 0: pick one; `port` holds the real one after `start()`).

    Each unit id in `units` has its own four tables of `size` entries, all zero at first. Subclasses
    model a device: they override `on_write` to react to what clients write, and use `get`/`set` (typed,
    through the codec) or `get_words`/`set_words` (raw) on the tables.
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, units: tuple[int, ...] = (1,), size: int = 1024):
        if not units:
            raise ValueError("a simulator needs at least one unit id")
        self.host = host
        self.port = port
        self.units = units
        self.size = size
        self._exception: ExcCodes | None = None
        self.delay = 0.0  # seconds every client request is answered late
        self.reply_delay = 0.0  # seconds every reply is held before it is sent (its transaction id kept)
        self.held_sent = 0  # replies sent after being held by `reply_delay`
        self.mute_units: set[int] = set()  # unit ids that never answer (a dead unit behind a gateway)
        self.refused_functions: frozenset[int] = frozenset()  # answered ILLEGAL_FUNCTION (e.g. {5, 6})
        self.requests = 0  # client requests seen (each table access of a request counts)
        self.answered = 0  # of those, the ones let through to be answered (late ones count when released)
        self._bits = -(-size // 16) * 16  # pymodbus stores bits 16 to a register
        self._offline: dict[tuple[int, Table], list[int]] = {
            (u, t): [0] * (self._bits if t.is_bits else size) for u in units for t in Table
        }
        self._server: ModbusTcpServer | None = None
        self._internal = False
        self._half_open = False
        self._answer = asyncio.Event()  # set while requests may be answered
        self._answer.set()
        self._stopping = asyncio.Event()
        self._writes: asyncio.Queue[Write] = asyncio.Queue()
        self._consumer: asyncio.Task[None] | None = None

    @property
    def exception_code(self) -> int | None:
        """When set, every client request is answered with this Modbus exception code (1..11)."""
        return None if self._exception is None else int(self._exception)

    @exception_code.setter
    def exception_code(self, code: int | None) -> None:
        self._exception = None if code is None else ExcCodes(code)

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    # -- lifecycle ----------------------------------------------------------------------------------------

    async def start(self) -> None:
        """Listen (again, on the same port after a stop); returns once connections are accepted."""
        if self._server is not None:
            return
        devices = [SimDevice(id=u, simdata=self._simdata(u), action=partial(self._action, u)) for u in self.units]
        server = ModbusTcpServer(devices, address=(self.host, self.port))
        await server.serve_forever(background=True)
        listener = cast(asyncio.Server, server.transport)  # a listening ModbusProtocol holds the asyncio.Server
        self.port = listener.sockets[0].getsockname()[1]
        self._server = server
        self._stopping.clear()
        self._writes = asyncio.Queue()  # writes not handled before a stop are gone, as in a power cut
        if self._half_open:
            self._answer.clear()
        else:
            self._answer.set()
        self._consumer = asyncio.create_task(self._consume(), name=f"sim writes :{self.port}")

    async def stop(self) -> None:
        """Stop listening and close every client connection; table contents are kept for `start()`."""
        server = self._server
        if server is None:
            return
        self._offline = {(u, t): await self._fetch(u, t, 0, len(self._offline[(u, t)])) for u, t in self._offline}
        self._server = None
        self._stopping.set()
        self._answer.set()  # let held requests finish (their connections are closed: nothing goes out)
        await server.shutdown()  # type: ignore[no-untyped-call]  # pymodbus 3.16 leaves it unannotated
        if self._consumer is not None:
            self._consumer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._consumer
            self._consumer = None

    def set_half_open(self, enabled: bool) -> None:
        """Accept connections but never answer (True), or answer again (False; held requests go out late)."""
        self._half_open = enabled
        if enabled and self._server is not None:
            self._answer.clear()
        else:
            self._answer.set()

    async def settled(self) -> None:
        """Wait until `on_write` has handled every client write received so far (instead of sleeping)."""
        await self._writes.join()
        if self._consumer is not None and self._consumer.done() and self._consumer.exception():
            raise RuntimeError("the simulator's on_write failed") from self._consumer.exception()

    # -- tables ---------------------------------------------------------------------------------------------

    async def get_words(
        self, table: Table, address: int, count: int = 1, *, unit: int | None = None
    ) -> tuple[int, ...]:
        """Raw words (registers) or bits (0/1) of one table."""
        unit = self._unit(unit)
        self._check(table, address, count)
        if self._server is None:
            return tuple(self._offline[(unit, table)][address : address + count])
        return tuple(await self._fetch(unit, table, address, count))

    async def set_words(
        self, table: Table, address: int, values: tuple[int, ...] | list[int], *, unit: int | None = None
    ) -> None:
        """Put raw words or bits (0/1) into one table (any table: the device's own view of its memory)."""
        unit = self._unit(unit)
        self._check(table, address, len(values))
        if self._server is None:
            self._offline[(unit, table)][address : address + len(values)] = list(values)
            return
        store: list[int] | list[bool] = [bool(v) for v in values] if table.is_bits else [int(v) for v in values]
        self._internal = True
        try:
            await self._server.async_setValues(unit, _SET_FC[table], address, store)
        finally:
            self._internal = False

    async def get(self, register: Register, *, unit: int | None = None) -> int | float | str | bool:
        """The raw value at a register, decoded with the codec (no scale or offset)."""
        words = await self.get_words(register.table, register.address, _words(register), unit=unit)
        return unpack_raw(register, words)

    async def set(self, register: Register, raw: int | float | str | bool, *, unit: int | None = None) -> None:
        """Put a raw value at a register, encoded with the codec; a `bit` of a register is read-modify-written."""
        if register.encoding is Encoding.BIT and not register.table.is_bits and register.bit is not None:
            (word,) = await self.get_words(register.table, register.address, unit=unit)
            mask = 1 << register.bit
            await self.set_words(
                register.table, register.address, ((word | mask) if raw else (word & ~mask),), unit=unit
            )
            return
        await self.set_words(register.table, register.address, pack_raw(register, raw), unit=unit)

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        """Called, in order, after a client's write has reached the table; the device model reacts here."""

    # -- internals --------------------------------------------------------------------------------------------

    def _simdata(self, unit: int) -> tuple[list[SimData], list[SimData], list[SimData], list[SimData]]:
        # pymodbus's order for separate tables: coils, discrete inputs, holding registers, input registers.
        def bits(table: Table) -> list[SimData]:
            return [SimData(0, values=[bool(v) for v in self._offline[(unit, table)]], datatype=DataType.BITS)]

        def regs(table: Table) -> list[SimData]:
            return [SimData(0, values=list(self._offline[(unit, table)]), datatype=DataType.REGISTERS)]

        return bits(Table.COIL), bits(Table.DISCRETE), regs(Table.HOLDING), regs(Table.INPUT)

    async def _fetch(self, unit: int, table: Table, address: int, count: int) -> list[int]:
        assert self._server is not None
        self._internal = True
        try:
            values = await self._server.async_getValues(unit, _GET_FC[table], address, count)
        finally:
            self._internal = False
        return [int(v) for v in values]

    async def _action(
        self,
        unit: int,
        function_code: int,
        _start: int,
        address: int,
        _count: int,
        _registers: list[int],
        values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        # pymodbus calls this on every table access of a request, before a write is applied. The
        # simulator's own accesses (flagged, and never suspended in between) pass straight through.
        if self._internal:
            return None
        self.requests += 1
        if self.reply_delay > 0:
            self._delay_replies()
        if self.delay > 0 or unit in self.mute_units:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), MUTE_FOR if unit in self.mute_units else self.delay)
        await self._answer.wait()
        self.answered += 1
        if self._exception is not None:
            return self._exception
        if function_code in self.refused_functions:
            return ExcCodes.ILLEGAL_FUNCTION
        table = _WRITE_TABLE.get(function_code)
        if values is not None and table is not None:
            # Queued now, handled after this request has written the table (nothing suspends in between).
            self._writes.put_nowait((unit, table, address, tuple(int(v) for v in values)))
        return None

    def _delay_replies(self) -> None:
        # Each connection's request handler (pymodbus's ServerRequestHandler; one per TCP connection, one
        # for a UDP or serial server) gets a send that waits `reply_delay`, read when a reply goes out.
        server = cast(Any, self._server)
        for handler in list(getattr(server, "active_connections", {}).values()):
            if getattr(handler, "_sim_delayed", False):
                continue
            send = handler.server_send

            def delayed(pdu: object, addr: object, send: Any = send, handler: Any = handler) -> None:
                def later() -> None:
                    if handler.transport is not None:  # the connection may have closed meanwhile
                        send(pdu, addr)
                        self.held_sent += 1

                if self.reply_delay > 0:
                    asyncio.get_running_loop().call_later(self.reply_delay, later)
                else:
                    send(pdu, addr)

            handler.server_send = delayed
            handler._sim_delayed = True

    async def _consume(self) -> None:
        while True:
            unit, table, address, values = await self._writes.get()
            try:
                await self.on_write(unit, table, address, values)
            finally:
                self._writes.task_done()

    def _unit(self, unit: int | None) -> int:
        if unit is None:
            return self.units[0]
        if unit not in self.units:
            raise KeyError(f"unit {unit} is not simulated (units: {self.units})")
        return unit

    def _check(self, table: Table, address: int, count: int) -> None:
        limit = len(self._offline[(self.units[0], table)])
        if address < 0 or count < 0 or address + count > limit:
            raise IndexError(f"{table.value} {address}..{address + count - 1} is outside 0..{limit - 1}")


def _words(register: Register) -> int:
    if register.encoding is Encoding.STRING:
        return register.count
    return register.encoding.words
