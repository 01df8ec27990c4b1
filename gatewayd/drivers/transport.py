"""The byte edges under the Modbus framers: one TCP stream and one UDP datagram socket, as asyncio Protocols.

A framer (the MBAP master, an RTU master over TCP) talks to an edge and nothing else:

    edge = await open_stream(host, port, timeout, receiver, where)     # or open_datagram(...)
    edge.send(frame)                  # never waits; only when `edge.paused`: `await edge.drained()`
    await edge.transmit(frame)        # TCP: those two steps, for a framer that awaits each frame
    ...                               # the edge calls receiver.received(bytes) as they arrive
    edge.close()                      # ours: receiver.lost() is not called for it

`receiver.lost(reason)` is called once, from the loop, when the link fails on its own: the peer closed
the stream (end of file), it was reset, a write failed, or (UDP) the peer's port was unreachable. The
edge is then `up` no more and `send()` raises TransportError. Nothing here knows a frame or a timeout.

Why Protocols and not StreamReader/StreamWriter: a stream reader costs an extra buffer copy and a
future per `read()`, and a `drain()` per write; here bytes go straight from the loop's read callback to
the framer, and a write is one `transport.write()` (measured in docs/performance.md, "Modbus TCP per
request"). Writes are not awaited: a request is a few bytes and the kernel's buffer takes them; only a
buffer over the high-water mark (a peer that stopped reading) makes `paused` True, and a caller that
keeps sending then waits in `drained()`.

The serial-port edge (`serial_edge.SerialEdge`, a descriptor on the loop) has the same `transmit`, `close`
and `up`; its receiver is called with each read's loop time as well (`rtu_link.RtuLink` takes both).

Capture (`gatewayctl capture`, `runtime/capture.py`): `edge.tap`, None unless a capture runs, is called with
(True, frame) for every send and (False, bytes) for every piece received, on the loop. Off, it costs one
attribute check per piece received and nothing per send (the stream's `send` is the transport's own `write`
then; a tap swaps in a wrapper).
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Awaitable, Callable
from typing import Protocol, cast

from gatewayd.errors import TransportError

__all__ = ["HIGH_WATER", "ByteTap", "DatagramEdge", "DatagramReceiver", "Receiver", "StreamEdge", "open_datagram",
           "open_stream"]

HIGH_WATER = 64 * 1024  # bytes queued in user space before `paused` (a Modbus request is at most 260)

ByteTap = Callable[[bool, bytes], None]


class Tapped(Protocol):
    """Where a capture's tap is set: an edge."""

    @property
    def tap(self) -> ByteTap | None: ...

    @tap.setter
    def tap(self, tap: ByteTap | None) -> None: ...


class TapRelay:
    """For a master that makes a new edge at every (re)connect: a capture's tap is kept here, set on the edge of
    the moment and handed to each new one (`relay`); the edge is where the frames pass."""

    _tap: ByteTap | None = None

    def _tapped(self) -> Tapped | None:
        """The master's edge now (None while down)."""
        raise NotImplementedError

    @property
    def tap(self) -> ByteTap | None:
        """A capture's hook on the bytes (None: no capture runs); kept across reconnects."""
        return self._tap

    @tap.setter
    def tap(self, tap: ByteTap | None) -> None:
        self._tap = tap
        edge = self._tapped()
        if edge is not None:
            edge.tap = tap

    def relay(self, edge: Tapped) -> None:
        """Hand the tap to a new edge."""
        if self._tap is not None:
            edge.tap = self._tap
"""A capture's hook on a byte edge: (sent, bytes) for each frame sent (True) and each piece received (False)."""


class Receiver(Protocol):
    """The framer on top of an edge; both methods are called on the loop and must not block."""

    def received(self, data: bytes) -> None:
        """Bytes (TCP: any split of the stream) or one datagram (UDP) arrived from the peer."""
        ...

    def lost(self, reason: str) -> None:
        """The edge failed on its own (not after `close()`); it is down for good."""
        ...


class DatagramReceiver(Receiver, Protocol):
    """A receiver of datagrams, which also hears of the ones from another address than the peer's (dropped)."""

    def stray(self) -> None:
        """A datagram from another address arrived and was dropped (counted by the framer's stats)."""
        ...


class _Edge:
    """What both edges share: the transport, write flow control, and one report of a loss."""

    def __init__(self, receiver: Receiver, where: str) -> None:
        self._receiver = receiver
        self._where = where
        self._transport: asyncio.BaseTransport | None = None
        self._resumed: asyncio.Future[None] | None = None
        self._tap: ByteTap | None = None
        self.paused = False  # the transport's buffer is over HIGH_WATER: `await drained()` before more

    @property
    def tap(self) -> ByteTap | None:
        """The capture's hook (None: no capture runs, the usual case)."""
        return self._tap

    @tap.setter
    def tap(self, tap: ByteTap | None) -> None:
        self._tap = tap
        self._wire()

    def _wire(self) -> None:
        """Point the hot path at the tap or past it (a stream's `send`); nothing for a datagram edge."""

    @property
    def up(self) -> bool:
        """Whether the edge can send now (False after a loss or `close()`)."""
        return self._transport is not None

    async def drained(self) -> None:
        """Wait until the buffer fell below the low-water mark again (returns at once when not `paused`)."""
        if not self.paused:
            return
        if self._resumed is None:
            self._resumed = asyncio.get_running_loop().create_future()
        # Shielded: the future is shared by every waiter; one waiter's timeout cancelling it would make every
        # later wait raise CancelledError in a task nobody cancelled.
        await asyncio.shield(self._resumed)

    def close(self) -> None:
        """Close the edge; the receiver hears nothing of it, a waiter in `drained()` gets TransportError."""
        self._down()
        transport, self._transport = self._transport, None
        self._wake(TransportError(f"{self._where}: closed"))
        if transport is not None:
            transport.close()

    # -- asyncio's callbacks ------------------------------------------------------------------------------

    def pause_writing(self) -> None:
        self.paused = True

    def resume_writing(self) -> None:
        self.paused = False
        self._wake(None)

    def connection_lost(self, exc: Exception | None) -> None:
        self._gone(f"connection lost: {exc}" if exc else "connection lost: closed by the peer")

    # -----------------------------------------------------------------------------------------------------

    def _gone(self, reason: str) -> None:
        if self._transport is None:  # closed by us, or already reported
            return
        self._down()
        transport, self._transport = self._transport, None
        transport.close()
        self._wake(TransportError(f"{self._where}: {reason}"))
        self._receiver.lost(reason)

    def _down(self) -> None:
        self.__dict__.pop("send", None)  # the class's `send` again, which raises TransportError

    def _wake(self, exc: Exception | None) -> None:
        resumed, self._resumed = self._resumed, None
        if resumed is not None and not resumed.done():
            if exc is None:
                resumed.set_result(None)
            else:
                resumed.set_exception(exc)
                resumed.exception()  # waiters get it through their shield; with none left, it is not an error


class StreamEdge(_Edge, asyncio.Protocol):
    """A TCP connection; Nagle off, so a request goes out at once."""

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        cast(asyncio.WriteTransport, transport).set_write_buffer_limits(high=HIGH_WATER)
        self._wire()

    def _wire(self) -> None:
        transport = self._transport
        if transport is None:
            return
        write = cast(asyncio.WriteTransport, transport).write
        tap = self._tap
        if tap is None:
            self.send = write  # type: ignore[method-assign]  # the hot path: no call of ours in between
            return

        def tapped(data: bytes) -> None:
            tap(True, data)
            write(data)

        self.send = tapped  # type: ignore[method-assign]  # while a capture runs

    def data_received(self, data: bytes) -> None:
        tap = self._tap
        if tap is not None:
            tap(False, data)
        self._receiver.received(data)

    def eof_received(self) -> bool:
        self._gone("connection lost: the peer closed it (end of file)")
        return False

    def send(self, data: bytes) -> None:
        """Queue bytes for the peer (written at once when the socket takes them); TransportError when down.

        While up, this is the transport's own `write` (set in `connection_made`, taken back on loss)."""
        raise TransportError(f"{self._where}: not connected")

    async def transmit(self, data: bytes) -> None:
        """`send`, then wait while `paused` (the RTU master's `FramePort`); TransportError when down."""
        self.send(data)
        if self.paused:
            await self.drained()


class DatagramEdge(_Edge, asyncio.DatagramProtocol):
    """A UDP socket connected to the peer: datagrams from any other address are dropped and counted."""

    def __init__(self, receiver: DatagramReceiver, where: str) -> None:
        super().__init__(receiver, where)
        self._strays = receiver.stray
        self._peer: tuple[object, ...] = ()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport
        peer = transport.get_extra_info("peername")
        self._peer = tuple(peer[:2]) if peer else ()

    def datagram_received(self, data: bytes, addr: tuple[str | object, ...]) -> None:
        if addr[:2] != self._peer:  # the kernel filters for a connected socket: a second line of defence
            self._strays()
            return
        tap = self._tap
        if tap is not None:
            tap(False, data)
        self._receiver.received(data)

    def error_received(self, exc: Exception) -> None:
        # On a connected UDP socket the kernel reports an ICMP error (port unreachable) here.
        self._gone(f"socket error: {exc}")

    def send(self, data: bytes) -> None:
        """Send one datagram to the peer; TransportError when the socket is down."""
        transport = self._transport
        if transport is None:
            raise TransportError(f"{self._where}: not connected")
        tap = self._tap
        if tap is not None:
            tap(True, data)
        cast(asyncio.DatagramTransport, transport).sendto(data)


async def open_stream(host: str, port: int, timeout: float, receiver: Receiver, where: str) -> StreamEdge:
    """A TCP connection to `host:port`, up within `timeout`; TransportError when refused, unreachable or late."""
    edge = StreamEdge(receiver, where)
    await _open(edge, asyncio.get_running_loop().create_connection(lambda: edge, host, port), timeout,
                "no connection", "cannot connect")
    return edge


async def open_datagram(host: str, port: int, timeout: float, receiver: DatagramReceiver,
                        where: str) -> DatagramEdge:
    """A UDP socket connected to `host:port` (the name resolved within `timeout`); TransportError otherwise."""
    edge = DatagramEdge(receiver, where)
    await _open(edge, asyncio.get_running_loop().create_datagram_endpoint(lambda: edge, remote_addr=(host, port)),
                timeout, "no socket", "cannot open the socket")
    return edge


async def _open(edge: _Edge, opening: Awaitable[object], timeout: float, late: str, failed: str) -> None:
    where = edge._where
    try:
        async with asyncio.timeout(timeout):
            await opening
    except TimeoutError:
        edge.close()
        raise TransportError(f"{where}: {late} within {timeout * 1000:.0f} ms") from None
    except OSError as exc:
        raise TransportError(f"{where}: {failed}: {_reason(exc)}") from None


def _reason(exc: OSError) -> str:
    # asyncio's "Connect call failed (host, port)" hides the errno's name ("Connection refused").
    return os.strerror(exc.errno) if exc.errno else str(exc)
