"""The MBAP master: Modbus TCP and Modbus UDP on our own PDU codec, over the TCP stream or UDP datagram edge.

One connection (or connected socket) per bus, shared by every unit id behind it (a PLC, a gateway to RTU
units). Framing is `gatewayd.codecs.mbap`, PDUs are `gatewayd.codecs.modbus_pdu`, the bytes go through
`gatewayd.drivers.transport`.

- One request on the wire at a time (one lock per connection; Modbus servers often serialise anyway).
  Each carries the next transaction id; a reply is taken only when its id is the awaited one.
- A reply with another id is a late reply to a request that timed out (or was cancelled): it is dropped
  and counted (`late_replies`), and the connection stays. pymodbus's client cannot tell, so the driver
  this one replaced had to reconnect after every timeout.
- Deadlines: per request, `timeout=` or else the bus's. They are kept by one timer for the connection,
  re-armed only when it fires before the awaited reply's deadline, so a request that is answered in time
  (nearly all of them) costs no timer of its own.
- Outcomes: an exception reply -> DeviceError(code); no reply in time -> DeviceTimeout; a reply with the
  awaited id that does not answer the request (other unit, function, byte count, echo) -> FrameError; all
  three leave the link up. Refused, unreachable, reset, closed by the peer (even between requests), a TCP
  stream out of MBAP framing, or (UDP) the port unreachable -> TransportError, `connected` False until
  `connect()` (the runtime's `BusLink` reconnects with backoff).
- Over UDP a datagram that is not one MBAP frame is dropped as junk; so is one from another address
  (`strays`). A lost datagram is a timeout. Unit 0 is an ordinary unit id on both (no broadcast).

`stats` (`MbapStats`) is what `gatewayctl status` shows as the bus's traffic. `tap` (a capture's hook, None
when none runs) is kept here and handed to each connection's edge, which calls it (`transport.ByteTap`).
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

from gatewayd.codecs.mbap import BadFrame, Splitter, decode_adu, encode_adu
from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.codecs.modbus_pdu import (
    BadReply,
    check_write,
    read_pdu,
    read_values,
    write_pdu,
)
from gatewayd.drivers.pdu_runner import check_refusal, describe, misfit
from gatewayd.drivers.stats import BusStats
from gatewayd.drivers.transport import DatagramEdge, StreamEdge, TapRelay, open_datagram, open_stream
from gatewayd.errors import DeviceTimeout, FrameError, TransportError
from gatewayd.model import ModbusTcpBus, ModbusUdpBus, Table

__all__ = ["MbapDriver", "MbapStats"]

Request = ReadRequest | WriteRequest


@dataclass(slots=True)
class MbapStats(BusStats):
    """BusStats (`transactions` = requests sent) plus what only an MBAP link can tell."""

    responses: int = 0  # replies taken as the answer to their request (exception replies included)
    late_replies: int = 0  # replies with a transaction id no one awaits any more: dropped, link kept
    bytes_in: int = 0
    bytes_out: int = 0
    strays: int = 0  # UDP datagrams from another address

    def as_json(self, now: float | None = None) -> dict[str, object]:
        """BusStats' counters and these, for `gatewayctl status`."""
        out = BusStats.as_json(self, now)
        out.update(requests=self.transactions, responses=self.responses, late_replies=self.late_replies,
                   bytes_in=self.bytes_in, bytes_out=self.bytes_out, strays=self.strays)
        return out


class _Image(Mapping[tuple[Table, int], int]):
    """A register image over the replies' values as read, without a dict entry per word.

    Building a dict of a 100-register reply costs more than the whole request (every key hashes a Table
    enum in Python); the decoders look up only the words their fields cover, so the lookup is done here.
    """

    __slots__ = ("_blocks",)

    def __init__(self, blocks: list[tuple[Table, int, tuple[int, ...]]]) -> None:
        self._blocks = blocks  # (table, first address, values) per request of the plan

    def __getitem__(self, key: tuple[Table, int]) -> int:
        table, address = key
        for t, start, values in self._blocks:  # later blocks cannot overlap earlier ones in a read plan
            if t is table and 0 <= address - start < len(values):
                return values[address - start]
        raise KeyError(key)

    def __iter__(self) -> Iterator[tuple[Table, int]]:
        seen: set[tuple[Table, int]] = set()
        for table, start, values in self._blocks:
            for i in range(len(values)):
                if (key := (table, start + i)) not in seen:
                    seen.add(key)
                    yield key

    def __len__(self) -> int:
        return sum(1 for _ in self)


_now = time.monotonic  # deadlines and busy time; the timer is armed relative to it (call_later)
_WIRES_KEPT = 1024  # cached request bytes (a map has a few requests per device): cleared beyond this
_WORDS: dict[int, struct.Struct] = {}  # register count -> the struct unpacking a read reply's data


def _words(count: int) -> struct.Struct:
    words = _WORDS.get(count)
    if words is None:
        words = _WORDS[count] = struct.Struct(f">{count}H")
    return words


def _tail(unit: int, pdu: bytes) -> bytes:
    """An ADU without its transaction id (protocol id, length, unit, PDU): `encode_adu` with id 0, cut."""
    return encode_adu(0, unit, pdu)[2:]


@dataclass(frozen=True, slots=True)
class _Wire:
    """A request's ADU after the transaction id, its function, and for a register read the reply's PDU
    size and the struct that unpacks its words (None: bits, or a write)."""

    tail: bytes
    function: int
    size: int
    words: struct.Struct | None


class MbapDriver(TapRelay):
    """The master of one Modbus TCP server (`ModbusTcpBus`) or Modbus UDP server (`ModbusUdpBus`)."""

    def __init__(self, bus: ModbusTcpBus | ModbusUdpBus) -> None:
        self._bus = bus
        self._udp = isinstance(bus, ModbusUdpBus)
        self._where = f"{bus.name} ({bus.host}:{bus.port}{', UDP' if self._udp else ''})"
        self.stats = MbapStats()
        self._lock = asyncio.Lock()  # connect() against connect()
        self._busy = False  # a request is on the wire; others wait in `_waiting` (cheaper than a Lock)
        self._waiting: deque[asyncio.Future[None]] = deque()
        self._wires: dict[tuple[int, int], tuple[ReadRequest, _Wire]] = {}
        self._edge: StreamEdge | DatagramEdge | None = None
        self._splitter = Splitter()
        self._tid = 0
        # The request awaited: transaction id, unit, request, limit, its reply; and its deadline (loop time).
        self._awaited: tuple[int, int, Request, float, asyncio.Future[bytes]] | None = None
        self._deadline = 0.0
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf  # when it fires (time.monotonic)

    def _tapped(self) -> StreamEdge | DatagramEdge | None:
        return self._edge

    @property
    def bus(self) -> ModbusTcpBus | ModbusUdpBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the connection (socket) is up now: False once the peer closed it or it failed."""
        return self._edge is not None

    async def connect(self) -> None:
        """Open the connection (a no-op when up); TransportError when refused, unreachable or not up in time."""
        async with self._lock:
            if self._edge is not None:
                return
            bus = self._bus
            opener = open_datagram if self._udp else open_stream
            self._splitter.clear()
            self._edge = edge = await opener(bus.host, bus.port, bus.timeout, self, self._where)
            self.relay(edge)

    async def close(self) -> None:
        """Close the connection; a request in flight fails at once with TransportError."""
        self._drop("connection closed")

    async def __aenter__(self) -> MbapDriver:
        await self.connect()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def read(self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None) -> RegisterImage:
        """Run every request of a read plan in order; the image holds each word or bit (0/1) read."""
        blocks: list[tuple[Table, int, tuple[int, ...]]] = []
        limit = self._bus.timeout if timeout is None else timeout
        wires = self._wires
        for request in plan:
            hit = wires.get((id(request), unit))
            wire = hit[1] if hit is not None and hit[0] is request else self._wire(unit, request)
            reply = await self._transact(unit, wire, request, limit)
            words, size = wire.words, wire.size
            if words is not None and len(reply) == size and reply[0] == wire.function and reply[1] == size - 2:
                values: tuple[int, ...] = words.unpack_from(reply, 2)  # the usual case: read_values' checks
            else:
                self._refused(unit, wire.function, request, reply)
                try:
                    values = read_values(request, reply)
                except BadReply as exc:
                    raise self._bad(unit, request, exc) from None
            blocks.append((request.table, request.address, values))
        return _Image(blocks)

    async def write(self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None) -> None:
        """Run every write request in order; stops at the first failure (earlier ones stay written)."""
        limit = self._bus.timeout if timeout is None else timeout
        for request in batch:
            pdu = write_pdu(request)
            reply = await self._transact(unit, _Wire(_tail(unit, pdu), pdu[0], 0, None), request, limit)
            self._refused(unit, pdu[0], request, reply)
            try:
                check_write(pdu, reply)
            except BadReply as exc:
                raise self._bad(unit, request, exc) from None

    # -- one transaction ------------------------------------------------------------------------------------

    def _wire(self, unit: int, request: ReadRequest) -> _Wire:
        """A read's bytes after the transaction id and how its reply looks, kept per (request, unit): the
        runtime reads the same plan every poll, and building them costs more than the rest of a request."""
        key = (id(request), unit)
        if len(self._wires) >= _WIRES_KEPT:
            self._wires.clear()
        pdu = read_pdu(request)
        words = None if request.table.is_bits else _words(request.count)
        wire = _Wire(_tail(unit, pdu), pdu[0], 2 + 2 * request.count, words)
        self._wires[key] = (request, wire)
        return wire

    def _refused(self, unit: int, function: int, request: Request, reply: bytes) -> None:
        check_refusal(self._where, self.stats, unit, describe(request), function, reply)

    async def _transact(self, unit: int, wire: _Wire, request: Request, limit: float) -> bytes:
        if self._busy:
            await self._wait_turn()
        self._busy = True
        try:
            edge = self._edge
            if edge is None:
                raise TransportError(f"{self._where}: not connected")
            loop = asyncio.get_running_loop()
            self._tid = tid = (self._tid + 1) & 0xFFFF
            reply: asyncio.Future[bytes] = loop.create_future()
            start = _now()
            self._deadline = deadline = start + limit
            if deadline < self._timer_at:  # no timer, or one for later than this request's deadline
                self._arm(loop, deadline)
            self._awaited = (tid, unit, request, limit, reply)
            adu = tid.to_bytes(2, "big") + wire.tail
            stats = self.stats
            stats.transactions += 1
            stats.bytes_out += len(adu)
            try:
                edge.send(adu)
                if edge.paused:
                    await self._drained(edge, limit)
                return await reply
            finally:
                self._awaited = None
                stats.busy += _now() - start
                if reply.done() and not reply.cancelled():
                    reply.exception()  # retrieved: a timeout set while we waited on the send buffer is ours
        finally:
            if self._waiting:
                self._next_turn()
            else:
                self._busy = False

    async def _drained(self, edge: StreamEdge | DatagramEdge, limit: float) -> None:
        """The send buffer is full (the peer stopped reading): wait for it within the request's timeout, else
        the link is no good, a TransportError (a reconnect), not a request that hangs past its deadline."""
        try:
            async with asyncio.timeout(limit):
                await edge.drained()
        except TimeoutError:
            raise TransportError(f"{self._where}: the peer stopped reading (send buffer full for "
                                 f"{limit * 1000:.0f} ms)") from None

    async def _wait_turn(self) -> None:
        """Wait until the request on the wire is done (requests of concurrent callers go in arrival order)."""
        turn = asyncio.get_running_loop().create_future()
        self._waiting.append(turn)
        try:
            await turn
        except asyncio.CancelledError:
            if turn.done() and not turn.cancelled():  # handed the turn just as we were cancelled: pass it on
                self._next_turn()
            else:
                self._waiting.remove(turn)
            raise

    def _next_turn(self) -> None:
        while self._waiting:
            turn = self._waiting.popleft()
            if not turn.done():
                turn.set_result(None)  # the connection stays busy: it is theirs now
                return
        self._busy = False

    def _arm(self, loop: asyncio.AbstractEventLoop, deadline: float) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = deadline
        self._timer = loop.call_later(max(0.0, deadline - _now()), self._expire)

    def _expire(self) -> None:
        """The connection's timer: fail the awaited request if its deadline passed, else wait on for it."""
        self._timer, self._timer_at = None, math.inf
        awaited = self._awaited
        if awaited is None or awaited[4].done():
            return
        if _now() < self._deadline:  # armed for an earlier request that was answered in time
            self._arm(asyncio.get_running_loop(), self._deadline)
            return
        _, unit, request, limit, reply = awaited
        self.stats.count(self.stats.timeouts, unit)
        reply.set_exception(DeviceTimeout(
            f"{self._where}: unit {unit} did not answer {describe(request)} within {limit * 1000:.0f} ms"))

    # -- the edge's receiver --------------------------------------------------------------------------------

    def received(self, data: bytes) -> None:
        """Bytes from the edge: a piece of the TCP stream, or one datagram."""
        self.stats.bytes_in += len(data)
        if self._udp:
            try:
                tid, unit, pdu = decode_adu(data)
            except BadFrame:
                self.stats.junk_bytes += len(data)
                return
            self._reply(tid, unit, pdu)
            return
        try:
            frames = self._splitter.feed(data)
        except BadFrame as exc:
            self._drop(f"the stream lost its MBAP framing ({exc})")
            return
        for tid, unit, pdu in frames:
            self._reply(tid, unit, pdu)

    def stray(self) -> None:
        """A UDP datagram from another address than the server's was dropped."""
        self.stats.strays += 1

    def lost(self, reason: str) -> None:
        """The edge failed on its own (the peer closed or reset it, the port is unreachable)."""
        self._edge = None
        self._fail(TransportError(f"{self._where}: {reason}"))

    def _reply(self, tid: int, unit: int, pdu: bytes) -> None:
        awaited = self._awaited
        if awaited is None or awaited[0] != tid or awaited[4].done():
            self.stats.late_replies += 1
            self.stats.junk_bytes += len(pdu) + 7
            return
        self.stats.responses += 1
        if unit != awaited[1]:
            self.stats.frame_errors += 1
            awaited[4].set_exception(FrameError(
                f"{self._where}: unit {awaited[1]} was answered by unit {unit} ({describe(awaited[2])})"))
            return
        awaited[4].set_result(pdu)

    def _drop(self, reason: str) -> None:
        edge, self._edge = self._edge, None
        if edge is not None:
            edge.close()
        self._fail(TransportError(f"{self._where}: {reason}"))

    def _fail(self, exc: TransportError) -> None:
        awaited = self._awaited
        if awaited is not None and not awaited[4].done():
            awaited[4].set_exception(exc)

    def _bad(self, unit: int, request: Request, exc: BadReply) -> FrameError:
        return misfit(self._where, self.stats, unit, describe(request), exc)
