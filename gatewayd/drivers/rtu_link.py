"""An RTU master on one byte edge: the driver around `rtu_master.RtuMaster`, whichever edge carries the line.

What a Modbus RTU driver is once its edge is chosen — a serial port (`modbus_rtu`) or a TCP stream to a
serial-to-Ethernet converter (`modbus_rtu_tcp`):

- one master per line, with the line's `BusStats` (`stats`: what `gatewayctl status` shows as traffic);
- `connect()` opens the edge under the master's lock (two callers open one edge; a no-op when up) and
  attaches it to the master; TransportError from the opener when the edge cannot be had;
- bytes from the edge go to the master with their receive time (loop time): `received(data)` stamps them
  on arrival (the TCP stream edge's `Receiver`), `received_at(data, when)` takes an edge's own stamp (the
  serial edge stamps each read);
- the edge failing on its own (`lost(reason)`, once) detaches it: a request in flight fails at once with
  TransportError and `connected` is False, even between requests, until `connect()` opens a new edge. A
  timeout or a corrupt reply does not touch the edge (see `rtu_master`).

An edge is anything with an awaited `transmit(frame)` (TransportError once down), a `close()` that
reports nothing and a capture's `tap`: `transport.StreamEdge` is one, and so is the serial edge. The link keeps
the tap (None when no capture runs) and hands it to each edge it opens.

A driver module subclasses `RtuLink` only to name its bus type and hand over its line timing and edge
opener: the registry wants one class per bus kind that takes the bus alone, and everything else the two
RTU drivers do is this. STYLE.md prefers composition to a base class; here the composed driver would be
nothing but the methods below, delegated one by one, twice (what `duplicates` reported).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Generic, Protocol, Self, TypeVar

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.drivers.rtu_master import LineTiming, RtuMaster
from gatewayd.drivers.stats import BusStats
from gatewayd.drivers.transport import ByteTap, TapRelay

__all__ = ["Edge", "OpenEdge", "RtuLink"]

BusT = TypeVar("BusT")


class Edge(Protocol):
    """An open byte edge under the master (`rtu_master.FramePort` plus `close`)."""

    async def transmit(self, adu: bytes) -> None:
        """Put one frame on the line; TransportError when the edge is down."""
        ...

    def close(self) -> None:
        """Close the edge without reporting it as lost."""
        ...

    @property
    def tap(self) -> ByteTap | None:
        """A capture's hook on the edge's bytes (`transport.ByteTap`), None when none runs."""
        ...

    @tap.setter
    def tap(self, tap: ByteTap | None) -> None: ...


OpenEdge = Callable[["RtuLink[Any]"], Awaitable[Edge]]
"""Opens a new edge whose bytes and loss go to this link (`received`/`received_at`, `lost`)."""


class RtuLink(TapRelay, Generic[BusT]):
    """The master of one RTU line behind one edge, shared by every unit id on it (a `RegisterDriver`)."""

    def __init__(self, bus: BusT, where: str, timing: LineTiming, open_edge: OpenEdge) -> None:
        self._bus = bus
        self._where = where
        self.stats = BusStats()
        self._master = RtuMaster(where, timing, self.stats)
        self._open_edge = open_edge
        self._edge: Edge | None = None
        self._now: Callable[[], float] = time.monotonic  # the loop's clock once connected (it is that clock)

    def _tapped(self) -> Edge | None:
        return self._edge

    @property
    def bus(self) -> BusT:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the edge is up: False once it failed (the peer closed it, the port vanished) or was closed."""
        return self._edge is not None

    async def connect(self) -> None:
        """Open the edge (a no-op when up); TransportError when it cannot be opened."""
        async with self._master.lock:
            if self._edge is not None:
                return
            self._now = asyncio.get_running_loop().time
            edge = await self._open_edge(self)
            self.relay(edge)
            self._edge = edge
            self._master.attach(edge)

    async def close(self) -> None:
        """Close the edge; a request in flight fails at once with TransportError."""
        self.lost("closed")

    async def __aenter__(self) -> Self:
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

    # -- the edge's callbacks (on the loop) -----------------------------------------------------------------

    def received(self, data: bytes) -> None:
        """Bytes arrived now (an edge's read callback)."""
        self._master.received(data, self._now())

    def received_at(self, data: bytes, when: float) -> None:
        """Bytes arrived at loop time `when` (an edge that stamps its own reads)."""
        self._master.received(data, when)

    def lost(self, reason: str) -> None:
        """The edge failed (or `close()`): close it, fail the request in flight; `connected` is False."""
        edge, self._edge = self._edge, None
        if edge is not None:
            edge.close()
        self._master.detach(reason)
