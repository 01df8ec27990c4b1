"""The generic 8 DI / 8 DO Modbus I/O module with a communication watchdog, as a TCP server or on an RTU line.

Register map (zero-based protocol addresses; the `modbus_io_8di8do` profile reads and writes exactly these):

    discrete 0..7   di0..di7      the inputs, one bit each
    input 0         inputs        bits 0..7 = DI0..DI7
    input 1         status        bit 0 watchdog_expired: the watchdog dropped the outputs (cleared when the
                                  outputs are next written)
    input 2         outputs       bits 0..7 = DO0..DO7, what the outputs are now
    input 8         module_type   0x0808 (8 in, 8 out)
    input 9         firmware      0x0102 (1.2)
    coil 0..7       do0..do7      the outputs, one bit each (FC5/FC15; FC1 reads them back)
    holding 0       outputs       DO0..DO7 at once as bits 0..7 (FC6/FC16; bits 8..15 are ignored)
    holding 16      watchdog_ms   communication watchdog, ms; 0 = off. Volatile: back to the module's
                                  power-up value (0 unless configured) whenever it loses power

The watchdog restarts on every valid request addressed to the module (a read as much as a write; not a
broadcast, not one answered with an exception). When none arrives for `watchdog_ms`, every output drops to
0 and watchdog_expired is set, so the outputs do not keep their last state when the master dies or the line
breaks. Outputs are off at power-up.

Hosts: `Io8Sim` is a Modbus TCP server holding one module; `ModuleLine` puts modules on the far end of a
pseudo-terminal as RTU units (several per line, each its own model, e.g. `{3: Io8Model(), 4: ZoneModel()}`).
Both are clocked every `tick` seconds (the watchdog's resolution). On the line an address outside the map
is answered with exception 2, as the module would; the TCP server answers anywhere in its 32-entry tables.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

from gatewayd.codecs.rtu_frame import BROADCAST
from gatewayd.model import ModbusRtuBus, Table
from tools.sim.rtu import RtuSlave
from tools.sim.server import SimServer

SIZE = 32  # entries per table: the map ends at holding 16; beyond the table the module answers exception 2
OUTPUTS_REGISTER = 0  # holding
WATCHDOG_REGISTER = 16  # holding
INPUTS_IMAGE, STATUS_IMAGE, OUTPUTS_IMAGE = 0, 1, 2  # input registers
IDENTITY = 8  # input registers 8, 9: module type and firmware version
MODULE_TYPE, FIRMWARE = 0x0808, 0x0102
WATCHDOG_EXPIRED_BIT = 0  # of the status register
CHANNELS = 8
TICK = 0.01

Image = tuple[tuple[Table, int, tuple[int, ...]], ...]

# Every address the module answers for; a request touching any other is refused with exception 2.
MAPPED: dict[Table, frozenset[int]] = {
    Table.COIL: frozenset(range(8)),
    Table.DISCRETE: frozenset(range(8)),
    Table.INPUT: frozenset((INPUTS_IMAGE, STATUS_IMAGE, OUTPUTS_IMAGE, IDENTITY, IDENTITY + 1)),
    Table.HOLDING: frozenset((OUTPUTS_REGISTER, WATCHDOG_REGISTER)),
}
_FUNCTION_TABLE = {1: Table.COIL, 2: Table.DISCRETE, 3: Table.HOLDING, 4: Table.INPUT, 5: Table.COIL,
                   6: Table.HOLDING, 15: Table.COIL, 16: Table.HOLDING}  # fmt: skip


def _bits(word: int) -> tuple[int, ...]:
    return tuple((word >> i) & 1 for i in range(CHANNELS))


@dataclass
class Io8Model:
    """The module's logic, clocked from outside (`step(now)`), with no IO: what the tables must hold follows
    from `image()`. Subclasses model what is wired to the module by overriding `refresh()`."""

    inputs: int = 0  # DI0..DI7 as bits 0..7: what is wired to the inputs (tests set them)
    outputs: int = 0
    power_up_watchdog_ms: int = 0  # the watchdog setting the module starts with
    watchdog_ms: int = 0
    expired: bool = False
    last_contact: float = 0.0  # loop time of the last request addressed to the module
    watchdog_writes: list[int] = field(default_factory=list)  # values masters wrote to holding 16, in order
    output_history: list[int] = field(default_factory=list)  # the outputs after each master write to them

    @property
    def status(self) -> int:
        """The status register (input 1) as the master reads it."""
        return int(self.expired) << WATCHDOG_EXPIRED_BIT

    def set_input(self, channel: int, on: bool) -> None:
        """Drive one input (0..7) high or low, as the wiring would."""
        mask = 1 << channel
        self.inputs = (self.inputs | mask) if on else (self.inputs & ~mask)

    def output(self, channel: int) -> bool:
        """Whether output `channel` (0..7) is on: what the wired load sees."""
        return bool(self.outputs >> channel & 1)

    def power_up(self, now: float) -> None:
        """Power applied: outputs off, the watchdog at its power-up setting and counting from now."""
        self.outputs, self.expired = 0, False
        self.watchdog_ms = self.power_up_watchdog_ms
        self.last_contact = now
        self.refresh()

    def contact(self, now: float) -> None:
        """A request addressed to this module arrived: the watchdog starts over."""
        self.last_contact = now

    def write(self, table: Table, address: int, values: tuple[int, ...]) -> None:
        """A master's write, after it reached the table: outputs (coils or holding 0) or the watchdog."""
        if table is Table.COIL:
            touched = [(address + i, v) for i, v in enumerate(values) if address + i < CHANNELS]
            if touched:
                for channel, on in touched:
                    mask = 1 << channel
                    self.outputs = (self.outputs | mask) if on else (self.outputs & ~mask)
                self._outputs_written()
        elif table is Table.HOLDING:
            for i, value in enumerate(values):
                if address + i == OUTPUTS_REGISTER:
                    self.outputs = value & 0xFF
                    self._outputs_written()
                elif address + i == WATCHDOG_REGISTER:
                    self.watchdog_ms = value
                    self.watchdog_writes.append(value)
        self.refresh()

    def step(self, now: float) -> None:
        """Run the watchdog and the wiring at time `now`."""
        if self.watchdog_ms > 0 and not self.expired and now - self.last_contact >= self.watchdog_ms / 1000:
            self.outputs, self.expired = 0, True
        self.refresh()

    def refresh(self) -> None:
        """Bring what is wired to the module up to date with the outputs (nothing is, here)."""

    def image(self) -> Image:
        """(table, address, values) the tables hold for this state."""
        return (
            (Table.DISCRETE, 0, _bits(self.inputs)),
            (Table.INPUT, INPUTS_IMAGE, (self.inputs & 0xFF, self.status, self.outputs)),
            (Table.INPUT, IDENTITY, (MODULE_TYPE, FIRMWARE)),
            (Table.COIL, 0, _bits(self.outputs)),
            (Table.HOLDING, OUTPUTS_REGISTER, (self.outputs,)),
            (Table.HOLDING, WATCHDOG_REGISTER, (self.watchdog_ms,)),
        )

    def _outputs_written(self) -> None:
        self.output_history.append(self.outputs)
        self.expired = False


class TableHost(Protocol):
    """What a module needs of the server it sits in: raw access to a unit's tables."""

    async def set_words(
        self, table: Table, address: int, values: tuple[int, ...] | list[int], *, unit: int | None = None
    ) -> None: ...


class ModuleSync:
    """Keeps module models (by unit id) and their host's tables in step: the host reports requests and
    writes, this clocks the models every `tick` and writes each changed image back (whatever changed it: the
    clock, a write, or a test setting an input).

    `heard` is for a host that cannot tell which unit a request was for (a TCP server holding one module):
    a request counter; any change counts as contact with every module.
    """

    def __init__(self, host: TableHost, models: Mapping[int, Io8Model], tick: float = TICK,
                 heard: Callable[[], int] | None = None) -> None:
        self.host = host
        self.models = models
        self.tick = tick
        self._heard = heard
        self._seen = -1
        self._published: dict[int, Image] = {}
        self._ticker: asyncio.Task[None] | None = None

    async def start(self) -> None:
        """Power the modules up, write their images, start the clock."""
        now = asyncio.get_running_loop().time()
        for unit, model in self.models.items():
            model.power_up(now)
            await self.publish(unit)
        self._ticker = asyncio.create_task(self._run(), name="io8 modules")

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None

    def contact(self, unit: int) -> None:
        """A request for `unit` arrived (called by the host as it happens)."""
        model = self.models.get(unit)
        if model is not None:
            model.contact(asyncio.get_running_loop().time())

    async def written(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        """A master's write reached `unit`'s table: the model reacts, its image goes back into the tables."""
        model = self.models.get(unit)
        if model is not None:
            model.write(table, address, values)
            await self.publish(unit)

    async def publish(self, unit: int) -> None:
        """Write the model's image into the unit's tables."""
        image = self.models[unit].image()
        self._published[unit] = image
        for table, address, values in image:
            await self.host.set_words(table, address, values, unit=unit)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            due += self.tick
            await asyncio.sleep(max(0.0, due - loop.time()))
            now = loop.time()
            if self._heard is not None:
                heard = self._heard()
                if heard != self._seen:
                    self._seen = heard
                    for model in self.models.values():
                        model.contact(now)
            for unit, model in self.models.items():
                model.step(now)
                if model.image() != self._published.get(unit):
                    await self.publish(unit)


class Io8Sim(SimServer):
    """One I/O module as a Modbus TCP server (unit `unit`); `stop()` is a power cut, `start()` powers it up.

    The SimServer's fault injection applies (a muted unit gets no requests, so its watchdog runs out)."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, unit: int = 1, model: Io8Model | None = None,
                 tick: float = TICK) -> None:
        super().__init__(host=host, port=port, units=(unit,), size=SIZE)
        self.model = model if model is not None else Io8Model()
        self.sync = ModuleSync(self, {unit: self.model}, tick, heard=lambda: self.answered)

    async def start(self) -> None:
        await super().start()
        await self.sync.start()

    async def stop(self) -> None:
        await self.sync.stop()
        await super().stop()

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        await self.sync.written(unit, table, address, values)


class ModuleLine(RtuSlave):
    """I/O modules as RTU units on one simulated line (a pty at `bus.device`; see tools/sim/rtu.py).

    `unplug()`/`plug()` pull and reconnect the cable (the modules stay powered: their watchdogs run out);
    `stop()`/`start()` switch the modules off and on. The RtuSlave's fault injection applies per unit.
    """

    def __init__(self, bus: ModbusRtuBus, modules: Mapping[int, Io8Model], *, tick: float = TICK,
                 paced: bool = False) -> None:
        super().__init__(bus, units=tuple(modules), size=SIZE, paced=paced)
        self.modules = dict(modules)
        self.sync = ModuleSync(self, self.modules, tick)
        self._broadcast = False

    async def start(self) -> None:
        await super().start()
        await self.sync.start()

    async def stop(self) -> None:
        await self.sync.stop()
        await super().stop()

    def apply(self, unit: int, pdu: bytes) -> bytes:
        reply = unmapped(pdu) or super().apply(unit, pdu)
        if not reply[0] & 0x80 and not self._broadcast:  # a valid request for this unit: the watchdog restarts
            self.sync.contact(unit)
        return reply

    def _handle(self, frame: bytes, arrival: float) -> None:
        # RtuSlave carries a broadcast out through apply() for each unit; the modules must know it was one.
        self._broadcast = frame[:1] == bytes((BROADCAST,))
        try:
            super()._handle(frame, arrival)
        finally:
            self._broadcast = False

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        await self.sync.written(unit, table, address, values)


def unmapped(pdu: bytes) -> bytes | None:
    """The exception reply (code 2) for a request that touches an address outside the module's map, else None
    (other functions and malformed requests are left to the tables' own answers)."""
    table = _FUNCTION_TABLE.get(pdu[0]) if pdu else None
    if table is None or len(pdu) < 5:
        return None
    address, second = int.from_bytes(pdu[1:3], "big"), int.from_bytes(pdu[3:5], "big")
    count = 1 if pdu[0] in (5, 6) else second
    if all(a in MAPPED[table] for a in range(address, address + count)):
        return None
    return bytes((pdu[0] | 0x80, 2))
