"""Modbus UDP driver: one MBAP-framed request per datagram, the reply matched by its transaction id.

A datagram is a whole Modbus TCP ADU (Modbus Messaging on TCP/IP v1.0b, 3.1.3), all numbers big-endian:

    transaction id (2) | protocol id = 0 (2) | length = 1 + PDU bytes (2) | unit (1) | PDU

Our own framing (the PDUs are `gatewayd.codecs.modbus_pdu`) on a connected UDP socket on the event loop.
One request at a time. A reply with another transaction id (a late reply to a request that timed out), or
that is not a well-formed MBAP datagram, is dropped and counted as junk; a lost datagram is a timeout. Unit
0 is an ordinary unit id here (no broadcast over UDP).

Outcomes: exception -> DeviceError(code); no reply in time -> DeviceTimeout (the socket stays);
a reply that does not answer the request -> FrameError; the peer's port unreachable (ICMP, reported on the
connected socket) or the socket failing -> TransportError, `connected` False until `connect()`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from typing import cast

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.drivers.pdu_runner import PduRunner
from gatewayd.drivers.stats import BusStats
from gatewayd.errors import DeviceTimeout, TransportError
from gatewayd.model import ModbusUdpBus

_MBAP = 7  # header bytes, the unit byte included


class ModbusUdpDriver:
    """The link to one Modbus UDP server, shared by every unit id behind it."""

    def __init__(self, bus: ModbusUdpBus) -> None:
        self._bus = bus
        self._where = f"{bus.name} ({bus.host}:{bus.port}, UDP)"
        self.stats = BusStats()
        self._lock = asyncio.Lock()
        self._runner = PduRunner(self._where, self.stats, self._transact, broadcast=False)
        self._endpoint: _Endpoint | None = None
        self._tid = 0

    @property
    def bus(self) -> ModbusUdpBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the socket is open and no error (port unreachable) was reported on it."""
        return self._endpoint is not None

    async def connect(self) -> None:
        """Open the socket towards the server (a no-op when open); TransportError if the host does not resolve."""
        async with self._lock:
            if self._endpoint is not None:
                return
            endpoint = _Endpoint(self.stats, self._lost)
            loop = asyncio.get_running_loop()
            try:
                async with asyncio.timeout(self._bus.timeout):
                    await loop.create_datagram_endpoint(lambda: endpoint, remote_addr=(self._bus.host, self._bus.port))
            except (OSError, TimeoutError) as exc:
                raise TransportError(f"{self._where}: cannot open the socket: {exc}") from None
            self._endpoint = endpoint

    async def close(self) -> None:
        """Close the socket; a request in flight fails at once with TransportError."""
        self._lost("socket closed")

    async def __aenter__(self) -> ModbusUdpDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def read(self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None) -> RegisterImage:
        """Run every request of a read plan in order; the image holds each word or bit (0/1) read."""
        return await self._runner.read(unit, plan, timeout)

    async def write(self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None) -> None:
        """Run every write request in order; stops at the first failure (earlier ones stay written)."""
        await self._runner.write(unit, batch, timeout)

    # -----------------------------------------------------------------------------------------------------------

    async def _transact(self, unit: int, pdu: bytes, what: str, timeout: float | None) -> bytes | None:
        limit = self._bus.timeout if timeout is None else timeout
        async with self._lock:
            endpoint = self._endpoint
            if endpoint is None:
                raise TransportError(f"{self._where}: not connected")
            self._tid = self._tid % 0xFFFF + 1
            loop = asyncio.get_running_loop()
            reply: asyncio.Future[bytes] = loop.create_future()
            endpoint.expect(self._tid, unit, reply)
            start = loop.time()
            self.stats.transactions += 1
            header = self._tid.to_bytes(2, "big") + b"\0\0" + (len(pdu) + 1).to_bytes(2, "big") + bytes((unit,))
            try:
                endpoint.send(header + pdu)
                async with asyncio.timeout(limit):
                    return await reply
            except TimeoutError:
                self.stats.count(self.stats.timeouts, unit)
                raise DeviceTimeout(f"{self._where}: unit {unit} did not answer {what} within {limit * 1000:.0f} ms"
                                    ) from None
            finally:
                endpoint.expect(0, 0, None)
                self.stats.busy += loop.time() - start

    def _lost(self, reason: str) -> None:
        endpoint, self._endpoint = self._endpoint, None
        if endpoint is not None:
            endpoint.fail(TransportError(f"{self._where}: {reason}"))
            endpoint.close()


class _Endpoint(asyncio.DatagramProtocol):
    """The connected UDP socket: datagrams in are matched against the one request awaited."""

    def __init__(self, stats: BusStats, on_lost: Callable[[str], None]) -> None:
        self._stats = stats
        self._on_lost = on_lost
        self._transport: asyncio.DatagramTransport | None = None
        self._tid = 0
        self._unit = 0
        self._reply: asyncio.Future[bytes] | None = None

    def expect(self, tid: int, unit: int, reply: asyncio.Future[bytes] | None) -> None:
        self._tid, self._unit, self._reply = tid, unit, reply

    def send(self, datagram: bytes) -> None:
        if self._transport is None:
            raise TransportError("socket closed")
        self._transport.sendto(datagram)

    def fail(self, exc: TransportError) -> None:
        if self._reply is not None and not self._reply.done():
            self._reply.set_exception(exc)

    def close(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # asyncio's selector datagram transport does not derive from DatagramTransport, but is one.
        self._transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        ours = (
            len(data) > _MBAP
            and int.from_bytes(data[0:2], "big") == self._tid
            and data[2:4] == b"\0\0"
            and int.from_bytes(data[4:6], "big") == len(data) - 6
            and data[6] == self._unit
            and self._reply is not None
            and not self._reply.done()
        )
        if not ours:
            self._stats.junk_bytes += len(data)
            return
        assert self._reply is not None
        self._reply.set_result(data[_MBAP:])

    def error_received(self, exc: Exception) -> None:
        # On a connected UDP socket, an ICMP error (port unreachable) is reported here.
        self._on_lost(f"socket error: {exc}")

    def connection_lost(self, exc: Exception | None) -> None:
        if self._transport is not None:
            self._transport = None
            self._on_lost(f"socket lost: {exc}")
