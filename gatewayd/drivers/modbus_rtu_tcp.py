"""Modbus RTU over TCP driver: RTU frames (unit, PDU, CRC; no MBAP header) on a TCP stream to a converter.

Cheap serial-to-Ethernet converters pass the bytes of a TCP connection to their RS-485 port and back, so
the master speaks RTU through them: the same transactions as on a serial line (`rtu_master`), without
the inter-frame silence (the converter keeps the serial timing) but with the broadcast turnaround (the
slaves behind it still need it).

Unlike the Modbus TCP driver, a timeout does not close the connection: behind one converter sit many units
of one RS-485 line, and one mute unit must not cost the others a reconnect (many converters accept a single
connection and free it slowly). A late reply is dropped before the next request or skipped as not matching
(see `rtu_master`). Outcomes otherwise as for RTU: exception -> DeviceError(code), silence -> DeviceTimeout,
corrupt reply -> FrameError; refused, unreachable or lost connection -> TransportError (`connected` False).
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable, Sequence
from typing import cast

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.drivers.rtu_master import LineTiming, RtuMaster
from gatewayd.drivers.stats import BusStats
from gatewayd.errors import TransportError
from gatewayd.model import ModbusRtuOverTcpBus

BROADCAST_TURNAROUND = 0.1  # seconds of quiet after a broadcast (the spec's typical 100-200 ms)

_OnLost = Callable[[str], None]  # the driver's reaction to a lost connection


class ModbusRtuOverTcpDriver:
    """The master of the RTU line behind one TCP connection, shared by every unit id on it."""

    def __init__(self, bus: ModbusRtuOverTcpBus) -> None:
        self._bus = bus
        self._where = f"{bus.name} ({bus.host}:{bus.port}, RTU over TCP)"
        self.stats = BusStats()
        timing = LineTiming(char_time=0.0, gap=0.0, turnaround=BROADCAST_TURNAROUND, timeout=bus.timeout)
        self._master = RtuMaster(self._where, timing, self.stats)
        self._stream: _Stream | None = None

    @property
    def bus(self) -> ModbusRtuOverTcpBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the TCP connection is up (False once the peer closed it)."""
        return self._stream is not None

    async def connect(self) -> None:
        """Connect (a no-op when up); TransportError when refused, unreachable or not up within the timeout."""
        async with self._master.lock:
            if self._stream is not None:
                return
            loop = asyncio.get_running_loop()
            stream = _Stream(self._where, self._master, self._lost)
            try:
                async with asyncio.timeout(self._bus.timeout):
                    await loop.create_connection(lambda: stream, self._bus.host, self._bus.port)
            except TimeoutError:
                stream.close()
                raise TransportError(f"{self._where}: no connection within {self._bus.timeout * 1000:.0f} ms"
                                     ) from None
            except OSError as exc:
                raise TransportError(f"{self._where}: cannot connect: {exc.strerror or exc}") from None
            self._stream = stream
            self._master.attach(stream)

    async def close(self) -> None:
        """Close the connection; a request in flight fails at once with TransportError."""
        self._lost("connection closed")

    async def __aenter__(self) -> ModbusRtuOverTcpDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def read(self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None) -> RegisterImage:
        """Run every request of a read plan in order; the image holds each word or bit (0/1) read."""
        return await self._master.read(unit, plan, timeout)

    async def write(self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None) -> None:
        """Run every write request in order (unit 0: broadcast, unanswered); stops at the first failure."""
        await self._master.write(unit, batch, timeout)

    def _lost(self, reason: str) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            stream.close()
        self._master.detach(reason)


class _Stream(asyncio.Protocol):
    """The TCP connection: received bytes go to the master, frames are written as they are."""

    def __init__(self, where: str, master: RtuMaster, on_lost: _OnLost) -> None:
        self._where = where
        self._master = master
        self._on_lost = on_lost
        self._transport: asyncio.Transport | None = None
        self._loop = asyncio.get_running_loop()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # uvloop's transports are not asyncio.Transport subclasses, but offer the same calls: cast, not assert.
        self._transport = cast(asyncio.Transport, transport)
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # a frame goes out at once

    def data_received(self, data: bytes) -> None:
        self._master.received(data, self._loop.time())

    def connection_lost(self, exc: Exception | None) -> None:
        was_open, self._transport = self._transport is not None, None
        if was_open:
            self._on_lost(f"connection lost: {exc}" if exc else "connection closed by the peer")

    async def transmit(self, adu: bytes) -> None:
        if self._transport is None or self._transport.is_closing():
            raise TransportError(f"{self._where}: connection lost")
        self._transport.write(adu)

    def close(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()
