"""The CAN edge shared by the CAN drivers: open an interface, hand every frame to the event loop, send.

    CanLink(interface, channel, bitrate)
      open()        slcan: our own reader on the tty; anything else: can.Bus(...) in a worker thread
      subscribe(f)  f(msg) is called on the event loop for every frame received, in order
      send(...)     from the loop or from a worker thread (canopen's SDO client); one lock serializes them
      on_lost(f)    f(TransportError) on the loop, once, when the interface fails (read error, bus off)
      close()

Receiving: an slcan adapter's tty is opened raw and read by the loop itself (`add_reader`), everything the
tty holds in one `os.read` (up to SLCAN_READ bytes), split into frames by gatewayd.codecs.slcan: python-can's
slcan reads its port one byte per call, which cost ~3x the rest of the path per frame. socketcan is read by
the loop through python-can, up to `BATCH` frames per wake-up; an interface without a descriptor (python-can's
`virtual`) by python-can's own `Notifier` thread, which queues frames and wakes the loop once per batch
(`call_soon_threadsafe`). Either way every subscriber runs on the loop thread, which alone owns gateway state.

Batches: the frames of one wake-up are delivered as a batch, and a driver's `BatchSink` folds the publishes
it makes during a batch into one, handed to the runtime after the batch (latest value of each key wins):
a burst that updates one segment publishes it once per loop turn. Folded publishes are counted
(`coalesced`), their frames are delivered, not lost: the publish that follows carries their successors.

Bus off: socketcan reports it as an error frame whose id has CAN_ERR_BUSOFF (0x40) set; it fails the link
(TransportError), and the runtime reopens it with backoff.

Capture (`gatewayctl capture`): `tap`, None unless a capture runs, is called with (False, msg) for every frame
received (error frames included, before they are counted) on the loop, and with (True, msg) for every frame
sent, from the sending thread (the loop, or canopen's SDO worker): one attribute check per frame when off.
"""

from __future__ import annotations

import asyncio
import collections
import collections.abc
import contextlib
import os
import select
import termios
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
import structlog

from gatewayd.codecs import slcan
from gatewayd.errors import TransportError
from gatewayd.model import CanBus, CanopenBus, Quality, Value
from gatewayd.types import Sink

log = structlog.get_logger()

BATCH = 64  # frames read per loop wake-up on a descriptor: bounded, so a flood cannot starve the loop
CAN_ERR_BUSOFF = 0x40  # linux/can/error.h: bus off, in an error frame's id
SLCAN_SETTLE = 0.1  # python-can waits 2 s after opening a serial adapter by default (for boards that reset)
SLCAN_READ = 4096  # bytes read per wake-up: ~186 frames, a 10 ms burst of a saturated bus is ~1,630 bytes
SLCAN_BAUD = termios.B115200  # python-can's default tty rate; USB CDC adapters ignore it
SEND_TIMEOUT = 0.05  # how long a send may wait for room in the tty's output buffer (python-can's bus.send too)

Handler = Callable[[can.Message], None]

FrameTap = Callable[[bool, can.Message], None]
"""A capture's hook on a CAN link: (sent, frame); called from the loop for received frames, from any thread for
sent ones."""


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
        self._link.deliver_batch(batch)

    def on_error(self, exc: Exception) -> None:
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._link.fail, f"receiving failed: {exc}")


class SlcanPort:
    """The host end of an slcan adapter: its tty raw and non-blocking, read whole by the loop, written by any
    thread (under the link's send lock)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.splitter = slcan.Splitter()

    @classmethod
    async def open(cls, channel: str, bitrate: int) -> SlcanPort:
        """Open the tty (`path` or python-can's `path@baud`), settle, flush, open the CAN channel; OSError or
        ValueError when it cannot."""
        path, _, baud = channel.partition("@")
        commands = slcan.open_commands(bitrate)
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)  # never waits: no carrier needed
        try:
            _raw(fd, int(baud) if baud else None)
            await asyncio.sleep(SLCAN_SETTLE)
            termios.tcflush(fd, termios.TCIFLUSH)  # whatever the adapter said before we opened its channel
            port = cls(fd)
            port.write(commands)
        except termios.error as exc:  # not an OSError: a path that is no tty (a file, /dev/null)
            os.close(fd)
            raise OSError(f"{path} is not a serial port: {exc.args[-1] if exc.args else exc}") from None
        except BaseException:
            os.close(fd)
            raise
        return port

    def read(self) -> list[can.Message] | None:
        """The frames that arrived (one read); None when the tty has closed (the adapter is gone)."""
        try:
            chunk = os.read(self.fd, SLCAN_READ)
        except (BlockingIOError, InterruptedError):
            return []
        if not chunk:
            return None
        return self.splitter.feed(chunk, time.time())

    def write(self, data: bytes) -> None:
        """All of `data`, waiting up to SEND_TIMEOUT for room; OSError (TimeoutError when full)."""
        deadline = 0.0
        while data:
            try:
                data = data[os.write(self.fd, data) :]
                continue
            except BlockingIOError:
                pass
            now = time.monotonic()
            deadline = deadline or now + SEND_TIMEOUT
            if now >= deadline:
                raise TimeoutError("the adapter's output buffer stays full")
            writable = select.poll()  # poll, not select: select refuses descriptors >= 1024
            writable.register(self.fd, select.POLLOUT)
            writable.poll((deadline - now) * 1000)

    def close(self) -> None:
        """Close the CAN channel (best effort: the adapter may be gone) and the tty."""
        with contextlib.suppress(OSError):
            os.write(self.fd, slcan.CLOSE)
        os.close(self.fd)


def _raw(fd: int, baud: int | None) -> None:
    """The tty as a byte pipe: no echo, no line editing or CR/NL mapping, 8N1, no flow control (pyserial's
    set-up); the speed python-can uses unless the channel names one."""
    attrs = termios.tcgetattr(fd)
    attrs[0] = 0  # iflag: no CR/NL mapping, no parity marks, no XON/XOFF
    attrs[1] = 0  # oflag: no output processing
    attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag: 8 bits, receiver on, ignore modem lines
    attrs[3] = 0  # lflag: no canonical mode, no echo, no signals
    speed = getattr(termios, f"B{baud}", SLCAN_BAUD) if baud else SLCAN_BAUD
    attrs[4] = attrs[5] = speed
    attrs[6][termios.VMIN] = 1  # with 0, a read of an empty tty returns b"" (not EAGAIN): it would look closed
    attrs[6][termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


class BatchSink:
    """A driver's Sink in front of the runtime's: while its link delivers a batch of frames, publishes are
    folded into one (latest value of each key and the latest stamp win), handed on right after the batch; at
    any other time they pass at once. Every other call hands on what is folded first, keeping order."""

    __slots__ = ("_link", "_pending", "_sink", "_stamp", "coalesced")

    def __init__(self, sink: Sink, link: CanLink) -> None:
        self._sink = sink
        self._link = link
        self._pending: dict[str, Value] | None = None
        self._stamp: float | None = None
        self.coalesced = 0  # publishes folded into a later one

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        """Now, or after the batch being delivered, folded with the batch's other publishes."""
        link = self._link
        if not link.batching:
            self._sink.publish(values, stamp)
            return
        pending = self._pending
        if pending is None:
            self._pending = dict(values)
            link.after_batch(self.flush)
        else:
            pending.update(values)
            self.coalesced += 1
            link.coalesced += 1
        self._stamp = stamp

    def flush(self) -> None:
        """Hand the folded publish on (the link calls this after the batch)."""
        pending = self._pending
        if pending is not None:
            self._pending = None
            self._sink.publish(pending, self._stamp)

    def lost(self, quality: Quality, reason: str) -> None:
        """After what was folded: the device's segments say so until its next publish."""
        self.flush()
        self._sink.lost(quality, reason)

    def outputs_dropped(self, reason: str) -> None:
        """After what was folded: the device no longer holds its commands."""
        self.flush()
        self._sink.outputs_dropped(reason)

    def publish_segment(self, segment: str, values: Mapping[str, Value], stamp: float | None = None) -> None:
        """After what was folded: a whole segment at once."""
        self.flush()
        self._sink.publish_segment(segment, values, stamp)

    def restore_outputs(self, reason: str) -> None:
        """After what was folded: the device's outputs are restored at the next cycle."""
        self.flush()
        self._sink.restore_outputs(reason)

    @property
    def deadline(self) -> float:
        """The runtime's: when the device's next poll is due."""
        return self._sink.deadline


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
        self.coalesced = 0  # publishes folded by the drivers' BatchSinks (their frames are delivered)
        self.batching = False  # a batch of frames is being delivered: BatchSinks fold publishes
        self._after: list[Callable[[], None]] = []
        self._bus: can.BusABC | None = None
        self._port: SlcanPort | None = None
        self._notifier: can.Notifier | None = None
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handlers: list[Handler] = []
        self._lost: list[Callable[[TransportError], None]] = []
        self._failure: TransportError | None = None
        self.tap: FrameTap | None = None  # a capture's hook (gatewayctl capture); None when none runs

    @classmethod
    def of(cls, bus: CanopenBus | CanBus) -> CanLink:
        """The link of a typed CAN bus from the map."""
        return cls(bus.interface, bus.channel, bus.bitrate, bus.name)

    @property
    def up(self) -> bool:
        """Open and not failed."""
        return (self._bus is not None or self._port is not None) and self._failure is None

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
        self._loop = loop = asyncio.get_running_loop()
        try:
            if self.interface == "slcan":
                self._port = port = await SlcanPort.open(self.channel, self.bitrate)
            else:
                kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel,
                                          "bitrate": self.bitrate}
                self._bus = await asyncio.to_thread(can.Bus, **kwargs)
        except (can.CanError, OSError, ValueError) as exc:
            raise TransportError(f"cannot open CAN interface {self.interface}:{self.channel}: {exc}") from exc
        self._failure = None
        if self._bus is not None:
            self._start_receiving(self._bus, loop)
        else:
            self._fd = port.fd
            loop.add_reader(port.fd, self._slcan_readable)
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
        batch: list[can.Message] = []
        for _ in range(BATCH):
            try:
                msg = bus.recv(0)
            except (can.CanError, OSError) as exc:
                self.deliver_batch(batch)
                self.fail(f"receiving failed: {exc}")
                return
            if msg is None:
                break
            batch.append(msg)
        self.deliver_batch(batch)

    def _slcan_readable(self) -> None:
        port = self._port
        if port is None:
            return
        try:
            batch = port.read()
        except OSError as exc:  # EIO: the pty's other end or the USB adapter went away
            self.fail(f"receiving failed: {exc}")
            return
        if batch is None:
            self.fail("receiving failed: the adapter closed the line")
            return
        self.deliver_batch(batch)

    def deliver_batch(self, batch: collections.abc.Iterable[can.Message]) -> None:
        """The frames of one wake-up, in order; then what the drivers' BatchSinks folded is published."""
        self.batching = True
        try:
            deliver = self.deliver
            for msg in batch:
                deliver(msg)
        finally:
            self.batching = False
            after, self._after = self._after, []
            for flush in after:
                flush()

    def after_batch(self, flush: Callable[[], None]) -> None:
        """Call `flush()` when the batch being delivered is done (BatchSink)."""
        self._after.append(flush)

    def deliver(self, msg: can.Message) -> None:
        """One received frame to every subscriber (on the loop); error frames are counted, not delivered."""
        tap = self.tap
        if tap is not None:
            tap(False, msg)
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
        bus, port = self._bus, self._port
        if (bus is None and port is None) or self._failure is not None:
            raise self._failure or TransportError(f"CAN interface {self.name} is not open")
        extended = arbitration_id > 0x7FF if extended is None else extended
        with self.send_lock:
            msg: can.Message | None = None
            try:
                if port is not None:
                    port.write(slcan.encode(arbitration_id, data, extended, remote))
                else:
                    assert bus is not None
                    msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended,
                                      is_remote_frame=remote)
                    bus.send(msg, timeout=SEND_TIMEOUT)
            except (can.CanError, OSError) as exc:
                self.send_errors += 1
                raise TransportError(f"CAN interface {self.name}: sending failed: {exc}") from exc
            self.frames_out += 1
            tap = self.tap
            if tap is not None:
                if msg is None:  # slcan: no Message was made to send it
                    msg = can.Message(timestamp=time.time(), arbitration_id=arbitration_id, data=data,
                                      is_extended_id=extended, is_remote_frame=remote, is_rx=False)
                tap(True, msg)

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
        port, self._port = self._port, None
        if port is not None:
            with self.send_lock:  # a worker thread's send has finished with the fd
                port.close()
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
            "coalesced": self.coalesced,
            **({"bad_lines": self._port.splitter.bad_lines} if self._port is not None else {}),
        }
