"""A plain UART (`kind: serial`) as a SampleBus: pyserial opens and configures the port, the event loop reads it.

The port's descriptor sits on the loop (`add_reader`): no thread, no polling; received bytes go to every device
driver attached to the line (normally one BMS), which deframes them itself. Writes go straight to the
non-blocking descriptor, waiting on `add_writer` only when the kernel's buffer is full. A port that fails (a
read or write error, end of file: EIO/ENXIO when a USB adapter is pulled or a pty closed) is closed at once,
`up` turns False and every attached driver is told (`line_lost`), so a request in flight fails with
TransportError; the runtime reopens it with backoff through `open()`, which fails while the device path is
missing.

RS-485 (`bus.rs485`): "auto" does nothing; "ioctl" asks the kernel to drive RTS as driver-enable
(TIOCSRS485 via pyserial); "rts" raises RTS for each write and drops it once the bytes' wire time has passed.

`LineDriver` is the device side, the base of the protocol drivers (gatewayd/drivers/bms.py): request/response
exchanges, one at a time on the line (zigpy-znp's shape: one lock per link, one future per awaited reply,
the timeout at the call). A poll's several exchanges are chained: each next request is sent from the reader
callback the moment the previous reply is whole, so the polling task wakes once per poll, not per reply
(on a board, an event-loop wake-up costs more CPU than parsing a frame). Both halves are here because they
are one mechanism (the port's failure fails the exchange in flight); together about 450 lines.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import serial
import structlog
from serial.rs485 import RS485Settings

from gatewayd.codecs.frames import Deframer, Malformed
from gatewayd.errors import DeviceTimeout, FrameError, TransportError
from gatewayd.model import Device, Result, SerialBus, Value
from gatewayd.types import SampleDriver, Sink

log = structlog.get_logger()

_READ_CHUNK = 1024


def _wake(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


class Listener(Protocol):
    """What a device driver on the line offers it: bytes as they arrive, and the news that the port failed."""

    def received(self, data: bytes) -> None: ...

    def line_lost(self, reason: str) -> None: ...


class SerialLine:
    """One UART and the device drivers on it; one exchange at a time (`lock`), bytes to every listener."""

    def __init__(self, bus: SerialBus) -> None:
        self.bus = bus
        self.where = f"{bus.name} ({bus.device})"
        self.lock = asyncio.Lock()
        self._serial: serial.Serial | None = None
        self._fd = -1
        self._listeners: list[Listener] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._writable: asyncio.Future[None] | None = None
        self._pending: set[asyncio.Task[None]] = set()
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.opens = 0
        self.failures = 0
        self.last_error: str | None = None

    @property
    def up(self) -> bool:
        """Whether the port is open and has not failed."""
        return self._serial is not None

    @property
    def char_time(self) -> float:
        """Seconds one character takes on the wire (start, data, parity and stop bits)."""
        bus = self.bus
        bits = 1 + bus.bytesize + (0 if bus.parity.value == "N" else 1) + bus.stopbits
        return bits / bus.baudrate

    async def open(self) -> None:
        """Open and configure the port (a no-op when open); TransportError when it is missing or unusable."""
        if self._serial is not None:
            return
        bus = self.bus
        try:
            port = serial.Serial(
                port=bus.device, baudrate=bus.baudrate, bytesize=bus.bytesize, parity=bus.parity.value,
                stopbits=bus.stopbits, timeout=0, write_timeout=0, exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self.where}: cannot open the port: {exc}") from exc
        try:
            self._direction_control(port)
        except TransportError:
            port.close()
            raise
        self._loop = asyncio.get_running_loop()
        self._serial, self._fd = port, port.fileno()
        os.set_blocking(self._fd, False)
        port.reset_input_buffer()  # whatever the line carried before we listened
        self._loop.add_reader(self._fd, self._readable)
        self.opens += 1
        log.info("serial port open", bus=bus.name, device=bus.device)

    def _direction_control(self, port: serial.Serial) -> None:
        rs485 = self.bus.rs485
        if rs485 is None or rs485.mode == "auto":
            return
        try:
            if rs485.mode == "ioctl":
                port.rs485_mode = RS485Settings(
                    rts_level_for_tx=rs485.rts_active_high, rts_level_for_rx=not rs485.rts_active_high,
                    delay_before_tx=rs485.delay_before_tx, delay_before_rx=rs485.delay_before_rx,
                )
            else:
                port.rts = not rs485.rts_active_high  # receive until we send
        except (ValueError, OSError) as exc:
            raise TransportError(
                f"{self.where}: rs485 mode {rs485.mode} is not possible on this port ({exc}); a pseudo-terminal "
                "has neither RS-485 mode nor modem lines: use rs485 mode auto there"
            ) from None

    def attach(self, device: Device) -> SampleDriver:
        """A driver for `device` on this line (no IO), by the protocol its map gives (jbd, daly, frames)."""
        from gatewayd.drivers.bms import create_driver

        return create_driver(self, device)

    def listen(self, listener: Listener) -> None:
        """Give `listener` every byte received from now on."""
        if listener not in self._listeners:
            self._listeners.append(listener)

    def unlisten(self, listener: Listener) -> None:
        """Stop giving `listener` bytes (its driver is closed)."""
        with contextlib.suppress(ValueError):
            self._listeners.remove(listener)

    async def close(self) -> None:
        """Close the port; an exchange in flight fails with TransportError."""
        self._lost("port closed", failure=False)

    def status(self) -> dict[str, Any]:
        """Traffic counters for `gatewayctl status`."""
        return {"up": self.up, "rx_bytes": self.rx_bytes, "tx_bytes": self.tx_bytes, "opens": self.opens,
                "failures": self.failures, "last_error": self.last_error}

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO, ENXIO: the device went away
            self._lost(f"port failed: {exc.strerror or exc}")
            return
        if not data:
            self._lost("port closed by the other end (end of file)")
            return
        self.rx_bytes += len(data)
        for listener in tuple(self._listeners):
            listener.received(data)

    def _lost(self, reason: str, *, failure: bool = True) -> None:
        port, self._serial = self._serial, None
        if port is None:
            return
        assert self._loop is not None
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        if self._writable is not None and not self._writable.done():
            self._writable.set_result(None)
        with contextlib.suppress(OSError, serial.SerialException):  # a device already gone: the fd is released
            port.close()
        self._fd = -1
        if failure:
            self.failures += 1
            self.last_error = reason
            log.error("serial port lost", bus=self.bus.name, device=self.bus.device, error=reason)
        for listener in tuple(self._listeners):
            listener.line_lost(f"{self.where}: {reason}")

    @property
    def chains(self) -> bool:
        """Whether requests may be sent from a callback (`send_nowait`): always, except in rs485 mode rts."""
        return self.bus.rs485 is None or self.bus.rs485.mode != "rts"

    def send_nowait(self, data: bytes) -> None:
        """Write `data` now, from a callback (not in rs485 mode rts); what the kernel's buffer does not take at
        once is written by a task. TransportError when the port is down or fails."""
        if self._serial is None or self._loop is None:
            raise TransportError(f"{self.where}: not open")
        try:
            sent = os.write(self._fd, data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._fail(f"write failed: {exc.strerror or exc}")
        self.tx_bytes += sent
        if sent < len(data):  # a stalled line: the rest waits for room, off the callback
            task = self._loop.create_task(self._write(data[sent:]))
            self._pending.add(task)
            task.add_done_callback(self._written)

    def _written(self, task: asyncio.Task[None]) -> None:
        self._pending.discard(task)
        if not task.cancelled():
            task.exception()  # a failure already closed the port and told the listeners

    async def write(self, data: bytes) -> None:
        """Send `data` (RTS switched around it in rs485 mode rts); TransportError when the port is down or fails."""
        rs485 = self.bus.rs485
        if rs485 is None or rs485.mode != "rts":
            await self._write(data)
            return
        self._set_rts(rs485.rts_active_high)
        try:
            await asyncio.sleep(rs485.delay_before_tx)
            await self._write(data)
            await asyncio.sleep(len(data) * self.char_time + rs485.delay_before_rx)
        finally:
            if self._serial is not None:
                self._set_rts(not rs485.rts_active_high)

    def _set_rts(self, level: bool) -> None:
        if self._serial is None:
            raise TransportError(f"{self.where}: not open")
        try:
            self._serial.rts = level
        except OSError as exc:
            self._fail(f"cannot switch RTS: {exc.strerror or exc}")

    async def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if self._serial is None or self._loop is None:
                raise TransportError(f"{self.where}: not open")
            try:
                sent = os.write(self._fd, view)
                self.tx_bytes += sent
                view = view[sent:]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                self._fail(f"write failed: {exc.strerror or exc}")
            if view:  # the kernel's buffer is full (a stalled line): wait until it takes more
                self._writable = self._loop.create_future()
                self._loop.add_writer(self._fd, _wake, self._writable)
                try:
                    await self._writable
                finally:
                    if self._fd >= 0:
                        self._loop.remove_writer(self._fd)
                    self._writable = None

    def _fail(self, reason: str) -> None:
        self._lost(reason)
        raise TransportError(f"{self.where}: {reason}")


# -- the devices' side: exchanges on the line -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Step:
    """One request and what answers it: `count` good frames for which `wants` is true."""

    request: bytes
    wants: Callable[[bytes], bool]
    count: int = 1


class _Exchange:
    """Steps run back to back: the next request leaves from the reader callback as soon as the previous reply
    is whole, so a poll of n exchanges wakes the polling task once instead of n times (each wake-up of the
    event loop costs more CPU than parsing a frame). Each step has its own timeout."""

    def __init__(self, steps: Sequence[Step], future: asyncio.Future[list[list[bytes]]]) -> None:
        self.steps = steps
        self.future = future
        self.index = 0
        self.frames: list[bytes] = []
        self.results: list[list[bytes]] = []
        self.timer: asyncio.TimerHandle | None = None
        self.bad_before = 0

    @property
    def step(self) -> Step:
        """The step whose reply is awaited now."""
        return self.steps[self.index]

    def fail(self, exc: Exception) -> None:
        """End the exchange with `exc` (timeout, port lost, driver closed)."""
        self.disarm()
        if not self.future.done():
            self.future.set_exception(exc)

    def disarm(self) -> None:
        """Cancel the running step's timeout."""
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None


class LineDriver:
    """The base of a device driver on a SerialLine: its deframer, and request/response exchanges, one at a time
    on the line (the line's lock), one future per exchange, a timeout per reply."""

    def __init__(self, line: SerialLine, device: Device, deframer: Deframer) -> None:
        self._line = line
        self._device = device
        self._deframer = deframer
        self._timeout = device.timeout if device.timeout is not None else line.bus.timeout
        self._sink: Sink | None = None
        self._exchange: _Exchange | None = None
        self._log = log.bind(device=device.name)
        self.requests = 0
        self.timeouts = 0
        self.corrupt = 0  # exchanges that got only corrupt or undecodable replies
        self.stray = 0  # good frames nobody asked for

    def option(self, name: str, default: Value | None = None) -> Value | None:
        """One of the device's protocol options."""
        return self._device.protocol.option(name, default) if self._device.protocol else default

    async def start(self, sink: Sink) -> None:
        """Listen on the line (which must be open) and publish through `sink` from now on."""
        if not self._line.up:
            raise TransportError(f"{self._line.where}: not open")
        self._sink = sink
        self._line.listen(self)

    def received(self, data: bytes) -> None:
        """Bytes from the line: whole frames go to the waiting exchange, or to `unsolicited`."""
        stale = False  # frames after a reply that sent the next request predate that request
        for frame in self._deframer.feed(data):
            exchange = self._exchange
            if not stale and exchange is not None and not exchange.future.done() and exchange.step.wants(frame):
                stale = self._took(exchange, frame)
            else:
                self.unsolicited(frame)

    def _took(self, exchange: _Exchange, frame: bytes) -> bool:
        """Count a frame for the running step; True when that completed it and the next request went out."""
        exchange.frames.append(frame)
        if len(exchange.frames) < exchange.step.count:
            return False
        exchange.results.append(exchange.frames)
        exchange.frames = []
        exchange.index += 1
        if exchange.index == len(exchange.steps):
            exchange.disarm()
            exchange.future.set_result(exchange.results)
            return False
        self._begin(exchange)
        return True

    def _begin(self, exchange: _Exchange, send: bool = True) -> None:
        """Start the running step: fresh deframer (a late half reply must not join this one), its timeout, and
        its request (unless `send` is False: the caller writes it)."""
        self._deframer.reset()
        exchange.bad_before = self._deframer.bad
        exchange.disarm()
        exchange.timer = asyncio.get_running_loop().call_later(self._timeout, self._expired, exchange)
        self.requests += 1
        if send:
            try:
                self._line.send_nowait(exchange.step.request)
            except TransportError as exc:
                exchange.fail(exc)

    def _expired(self, exchange: _Exchange) -> None:
        self.timeouts += 1
        count = exchange.step.count
        got = f"{len(exchange.frames)} of {count} frame(s)" if count > 1 else "no reply"
        if self._deframer.bad > exchange.bad_before:
            self.corrupt += 1
            exchange.fail(FrameError(f"{self._device.name}: corrupt reply ({got} good)"))
        else:
            exchange.fail(DeviceTimeout(f"{self._device.name}: {got} within {self._timeout:g} s"))

    def unsolicited(self, frame: bytes) -> None:
        """A good frame no exchange waits for (a late reply, an echo): counted and dropped."""
        self.stray += 1

    def line_lost(self, reason: str) -> None:
        """The port failed: the exchange in flight fails now."""
        if self._exchange is not None:
            self._exchange.fail(TransportError(reason))

    async def exchange(self, steps: Sequence[Step]) -> list[list[bytes]]:
        """Run the steps in order, one request at a time on the line; each step's frames, in order.

        DeviceTimeout (or FrameError, when only corrupt frames came) when a step's reply is not whole within the
        timeout; TransportError when the port is down or fails meanwhile."""
        async with self._line.lock:
            if not self._line.up:
                raise TransportError(f"{self._line.where}: not open")
            if not self._line.chains:  # rs485 mode rts: each request written by the task, RTS switched around it
                return [frames for step in steps for frames in await self._one(step)]
            exchange = _Exchange(steps, asyncio.get_running_loop().create_future())
            self._exchange = exchange
            try:
                self._begin(exchange)
                return await exchange.future
            finally:
                exchange.disarm()
                self._exchange = None

    async def _one(self, step: Step) -> list[list[bytes]]:
        exchange = _Exchange((step,), asyncio.get_running_loop().create_future())
        self._exchange = exchange
        try:
            self._begin(exchange, send=False)
            await self._line.write(step.request)
            return await exchange.future
        finally:
            exchange.disarm()
            self._exchange = None

    async def ask(self, request: bytes, wants: Callable[[bytes], bool], count: int = 1) -> list[bytes]:
        """Send `request`; the `count` frames that answer it (errors as for `exchange`)."""
        return (await self.exchange((Step(request, wants, count),)))[0]

    def undecodable(self, exc: Malformed) -> FrameError:
        """The error for a reply that passed its checksum but does not decode."""
        self.corrupt += 1
        return FrameError(f"{self._device.name}: {exc}")

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result:
        """Serial devices take no commands (their segments are to_ros): refused."""
        return Result.REFUSED

    async def halt(self, reason: str) -> None:
        """Nothing to stop: gatewayd only reads these devices."""

    async def close(self) -> None:
        """Stop listening; the line itself stays with its SampleBus."""
        self._line.unlisten(self)
        self._sink = None
        if self._exchange is not None:
            self._exchange.fail(TransportError("driver closed"))

    def status(self) -> dict[str, Any]:
        """Counters for `gatewayctl status`."""
        d = self._deframer
        return {"requests": self.requests, "timeouts": self.timeouts, "corrupt_replies": self.corrupt,
                "stray_frames": self.stray, "frames": d.frames, "bad_frames": d.bad, "junk_bytes": d.junk,
                "line": self._line.status()}
