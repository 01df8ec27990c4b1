"""pymodbus's own servers for the RTU-family drivers: serial RTU behind a pty cable, RTU over TCP, and UDP.

Each is a `tools.sim.server.SimServer` (the same tables, `get`/`set`, `mute_units`, `exception_code`,
`on_write`), served by another pymodbus 3.16 server class, so the drivers are tested against an
implementation that is not ours.

pymodbus's serial server must open a device path itself, and a pty has a path on one side only, so
`PtyCable` joins two ptys back to back: pymodbus opens one, the driver the other (through `bus.device`, a
symlink), and the cable forwards bytes between their master sides. On the way from the server to the
driver it can flip a bit (`corrupt_next(n)`) or put garbage in front of a reply (`junk_before_next`), and
`unplug()`/`plug()` pull and reconnect the driver's side as `tools.sim.rtu.RtuSlave` does.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
from functools import partial
from pathlib import Path
from typing import Any, cast

from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer, ModbusUdpServer
from pymodbus.simulator import SimDevice

from gatewayd.model import ModbusRtuBus
from tools.sim.rtu import PtyPort
from tools.sim.server import SimServer


class PtyCable:
    """Two ptys back to back; the driver opens `outer`'s link, the server `inner`'s."""

    def __init__(self, outer: Path, inner: Path, seed: int = 0) -> None:
        self.outer = PtyPort(outer)
        self.inner = PtyPort(inner)
        self.junk_before_next = b""
        self.corrupted = 0
        self._corrupt_next = 0
        self._rng = random.Random(seed)
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def plugged(self) -> bool:
        return self.outer.master >= 0

    def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.inner.open()
        self._loop.add_reader(self.inner.master, self._from_server)
        self.plug()

    def close(self) -> None:
        self.unplug()
        if self._loop is not None and self.inner.master >= 0:
            self._loop.remove_reader(self.inner.master)
        self.inner.close()

    def plug(self) -> None:
        """A new pty for the driver at the same path."""
        if self.plugged:
            return
        assert self._loop is not None
        self._loop.add_reader(self.outer.open(), self._from_driver)

    def unplug(self) -> None:
        """Close the driver's pty: its descriptor reads end-of-file; the server's side stays up."""
        if self.plugged and self._loop is not None:
            self._loop.remove_reader(self.outer.master)
            self.outer.close()

    def corrupt_next(self, count: int = 1) -> None:
        """Flip one bit in each of the next `count` chunks the server sends (a reply is written in one)."""
        self._corrupt_next += count

    def _from_driver(self) -> None:
        data = _read(self.outer.master)
        if data:
            _write(self.inner.master, data)

    def _from_server(self) -> None:
        data = _read(self.inner.master)
        if not data or not self.plugged:
            return
        if self._corrupt_next > 0:
            self._corrupt_next -= 1
            self.corrupted += 1
            bit = self._rng.randrange(len(data) * 8)
            damaged = bytearray(data)
            damaged[bit // 8] ^= 1 << (bit % 8)
            data = bytes(damaged)
        if self.junk_before_next:
            data, self.junk_before_next = self.junk_before_next + data, b""
        _write(self.outer.master, data)


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 4096)
    except OSError:  # EAGAIN, or EIO while no one holds the other side
        return b""


def _write(fd: int, data: bytes) -> None:
    with contextlib.suppress(OSError):
        os.write(fd, data)


class _PymodbusSim(SimServer):
    """A SimServer whose pymodbus server class is chosen by a subclass (`_listen`)."""

    async def start(self) -> None:
        # SimServer.start() with another server class: the same state set up around it.
        if self._server is not None:
            return
        devices = [SimDevice(id=u, simdata=self._simdata(u), action=partial(self._action, u)) for u in self.units]
        self._server = cast(Any, await self._listen(devices))
        self._stopping.clear()
        self._writes = asyncio.Queue()
        if self._half_open:
            self._answer.clear()
        else:
            self._answer.set()
        self._consumer = asyncio.create_task(self._consume(), name=f"sim writes {type(self).__name__}")

    async def _listen(self, devices: list[SimDevice]) -> Any:
        raise NotImplementedError


class PymodbusRtuServer(_PymodbusSim):
    """pymodbus's serial RTU server on a `PtyCable`; the driver opens `bus.device`.

    Unit 0 is broadcast (written to every unit, unanswered). `cable` injects faults on the line.
    """

    def __init__(self, bus: ModbusRtuBus, *, units: tuple[int, ...] = (1,), size: int = 1024) -> None:
        super().__init__(units=units, size=size)
        self.bus = bus
        outer = Path(bus.device)
        self.cable = PtyCable(outer, outer.with_name(outer.name + ".server"))

    async def _listen(self, devices: list[SimDevice]) -> Any:
        self.cable.open()
        server = ModbusSerialServer(
            devices, port=str(self.cable.inner.link), baudrate=self.bus.baudrate, parity=self.bus.parity.value,
            stopbits=self.bus.stopbits, bytesize=self.bus.bytesize, broadcast_enable=True,
        )
        await server.serve_forever(background=True)
        return server

    async def stop(self) -> None:
        await super().stop()
        self.cable.close()


class RtuOverTcpServer(_PymodbusSim):
    """pymodbus's TCP server with its RTU framer (frames with CRC, no MBAP), as serial-to-Ethernet converters;
    unit 0 is broadcast, as on the line behind a converter."""

    async def _listen(self, devices: list[SimDevice]) -> Any:
        server = ModbusTcpServer(devices, address=(self.host, self.port), framer=FramerType.RTU,
                                 broadcast_enable=True)
        await server.serve_forever(background=True)
        self.port = cast(asyncio.Server, server.transport).sockets[0].getsockname()[1]
        return server


class UdpServer(_PymodbusSim):
    """pymodbus's UDP server: MBAP-framed requests and replies in datagrams."""

    async def _listen(self, devices: list[SimDevice]) -> Any:
        server = ModbusUdpServer(devices, address=(self.host, self.port))
        await server.serve_forever(background=True)
        transport = cast(asyncio.DatagramTransport, server.transport)
        self.port = transport.get_extra_info("sockname")[1]
        return server
