"""The python-can edge shared by the CAN drivers: open an interface, hand every frame to the event loop, send.

    CanLink(interface, channel, bitrate)
      open()        can.Bus(...) in a worker thread (slcan adapters take a moment to answer)
      subscribe(f)  f(msg) is called on the event loop for every frame received, in order
      send(...)     from the loop or from a worker thread (canopen's SDO client); one lock serializes them
      on_lost(f)    f(TransportError) on the loop, once, when the interface fails (read error, bus off)
      close()

Receiving: an interface with a file descriptor (socketcan, slcan on a tty) is read by the loop itself
(`add_reader`), up to `BATCH` frames per wake-up; one without (python-can's `virtual`) is read by python-can's
own `Notifier` thread, which queues frames and wakes the loop once per batch (`call_soon_threadsafe`). Either way every
subscriber runs on the loop thread, which alone owns gateway state.

Bus off: socketcan reports it as an error frame whose id has CAN_ERR_BUSOFF (0x40) set; it fails the link
(TransportError), and the runtime reopens it with backoff.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import threading
from collections.abc import Callable
from typing import Any

import can
import structlog

from gatewayd.errors import TransportError
from gatewayd.model import CanBus, CanopenBus

log = structlog.get_logger()

BATCH = 64  # frames read per loop wake-up on a descriptor: bounded, so a flood cannot starve the loop
CAN_ERR_BUSOFF = 0x40  # linux/can/error.h: bus off, in an error frame's id
SLCAN_SETTLE = 0.1  # python-can waits 2 s after opening a serial adapter by default (for boards that reset)

Handler = Callable[[can.Message], None]


class _Edge(can.Listener):
    """What python-can's Notifier thread calls: frames are queued and handed to the loop in batches (one
    wake-up of the loop per batch, not per frame), read errors are handed over as they come."""

    def __init__(self, link: CanLink, loop: asyncio.AbstractEventLoop) -> None:
        self._link = link
        self._loop = loop
        self._queue: collections.deque[can.Message] = collections.deque()
        self._lock = threading.Lock()
        self._scheduled = False

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._queue.append(msg)
            if self._scheduled:
                return
            self._scheduled = True
        with contextlib.suppress(RuntimeError):  # the loop closed under us: the daemon is stopping
            self._loop.call_soon_threadsafe(self._drain)

    def _drain(self) -> None:
        with self._lock:
            batch, self._queue = self._queue, collections.deque()
            self._scheduled = False
        deliver = self._link.deliver
        for msg in batch:
            deliver(msg)

    def on_error(self, exc: Exception) -> None:
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._link.fail, f"receiving failed: {exc}")


class CanLink:
    """One CAN interface through python-can; counters of frames in/out and errors for `status()`."""

    def __init__(self, interface: str, channel: str, bitrate: int, name: str = "") -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.name = name or channel
        self.send_lock = threading.Lock()
        self.frames_in = 0
        self.frames_out = 0
        self.error_frames = 0
        self.send_errors = 0
        self.read_errors = 0
        self.handler_errors = 0
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handlers: list[Handler] = []
        self._lost: list[Callable[[TransportError], None]] = []
        self._failure: TransportError | None = None

    @classmethod
    def of(cls, bus: CanopenBus | CanBus) -> CanLink:
        """The link of a typed CAN bus from the map."""
        return cls(bus.interface, bus.channel, bus.bitrate, bus.name)

    @property
    def up(self) -> bool:
        """Open and not failed."""
        return self._bus is not None and self._failure is None

    @property
    def bus(self) -> can.BusABC:
        """The python-can bus (open links only)."""
        if self._bus is None:
            raise TransportError(f"CAN interface {self.name} is not open")
        return self._bus

    def subscribe(self, handler: Handler) -> None:
        """Call `handler(msg)` on the loop for every frame received from now on."""
        self._handlers.append(handler)

    def unsubscribe(self, handler: Handler) -> None:
        """Stop calling `handler` (no error if it was not subscribed)."""
        if handler in self._handlers:
            self._handlers.remove(handler)

    def on_lost(self, handler: Callable[[TransportError], None]) -> None:
        """Call `handler(error)` on the loop when the interface fails."""
        self._lost.append(handler)

    async def open(self) -> None:
        """Open the interface and start receiving; TransportError when python-can cannot open it."""
        if self.up:
            return
        await self.close()
        self._loop = asyncio.get_running_loop()
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate}
        if self.interface == "slcan":
            kwargs["sleep_after_open"] = SLCAN_SETTLE
            kwargs["timeout"] = 0  # the port's read timeout: recv(0) on the loop must never wait for bytes
        try:
            self._bus = await asyncio.to_thread(can.Bus, **kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            raise TransportError(f"cannot open CAN interface {self.interface}:{self.channel}: {exc}") from exc
        self._failure = None
        self._start_receiving(self._bus, self._loop)
        log.info("can open", bus=self.name, interface=self.interface, channel=self.channel)

    def _start_receiving(self, bus: can.BusABC, loop: asyncio.AbstractEventLoop) -> None:
        try:
            fd = bus.fileno()
        except (NotImplementedError, can.CanError):
            fd = -1
        if fd >= 0:
            self._fd = fd
            loop.add_reader(fd, self._readable)
        else:
            self._notifier = can.Notifier(bus, [_Edge(self, loop)], timeout=0.1)

    def _readable(self) -> None:
        bus = self._bus
        if bus is None:
            return
        for _ in range(BATCH):
            try:
                msg = bus.recv(0)
            except (can.CanError, OSError) as exc:
                self.fail(f"receiving failed: {exc}")
                return
            if msg is None:
                return
            self.deliver(msg)

    def deliver(self, msg: can.Message) -> None:
        """One received frame to every subscriber (on the loop); error frames are counted, not delivered."""
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.fail("bus off")
            return
        self.frames_in += 1
        for handler in self._handlers:
            try:
                handler(msg)
            except Exception:  # the edge's boundary: one frame a handler chokes on must not cost the others
                self.handler_errors += 1
                if self.handler_errors == 1 or self.handler_errors % 1000 == 0:
                    log.exception("can frame handler failed", bus=self.name, can_id=hex(msg.arbitration_id),
                                  count=self.handler_errors)

    def fail(self, reason: str) -> None:
        """Mark the interface failed (once) and tell whoever watches; the owner closes and reopens it."""
        if self._failure is not None:
            return
        self.read_errors += 1
        self._failure = TransportError(f"CAN interface {self.name}: {reason}")
        self._stop_receiving()
        log.error("can lost", bus=self.name, reason=reason)
        for handler in list(self._lost):
            handler(self._failure)

    def send(self, arbitration_id: int, data: bytes, remote: bool = False, extended: bool | None = None) -> None:
        """Send one frame now (any thread); TransportError when the interface refuses it or is down.

        `extended`: a 29-bit identifier (None: when the id does not fit 11 bits; a DBC says it explicitly)."""
        bus = self._bus
        if bus is None or self._failure is not None:
            raise self._failure or TransportError(f"CAN interface {self.name} is not open")
        msg = can.Message(
            arbitration_id=arbitration_id,
            data=data,
            is_extended_id=arbitration_id > 0x7FF if extended is None else extended,
            is_remote_frame=remote,
        )
        with self.send_lock:
            try:
                bus.send(msg, timeout=0.05)
            except (can.CanError, OSError) as exc:
                self.send_errors += 1
                raise TransportError(f"CAN interface {self.name}: sending failed: {exc}") from exc
            self.frames_out += 1

    def _stop_receiving(self) -> None:
        if self._fd is not None and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._fd)
        self._fd = None
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(timeout=0.5)

    async def close(self) -> None:
        """Stop receiving and shut the interface down (idempotent)."""
        self._stop_receiving()
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                await asyncio.to_thread(bus.shutdown)
            except (can.CanError, OSError) as exc:
                if self._failure is None:  # after a failure, shutting the adapter down fails too: expected
                    log.warning("can close failed", bus=self.name, error=str(exc))

    def status(self) -> dict[str, Any]:
        """JSON-ready counters."""
        return {
            "up": self.up,
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "error_frames": self.error_frames,
            "send_errors": self.send_errors,
            "read_errors": self.read_errors,
            "handler_errors": self.handler_errors,
        }
