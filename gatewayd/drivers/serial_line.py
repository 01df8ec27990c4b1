"""A plain UART (`kind: serial`) as a SampleBus: the port and the device drivers on it, one exchange at a time.

The port is `gatewayd.drivers.serial_edge` (pyserial's settings, RS-485 direction control, the descriptor on
the loop, ordered non-blocking writes), the same edge the RTU master uses. Received bytes go to every device
driver attached to the line (normally one BMS), which deframes them itself. A port that fails (a read or
write error, end of file: EIO/ENXIO when a USB adapter is pulled or a pty closed) is closed at once, `up` turns
False and every attached driver is told (`line_lost`), so a request in flight fails with TransportError; the
runtime reopens it with backoff through `open()`, which fails while the device path is missing.

RS-485 (`bus.rs485`): "auto" does nothing; "ioctl" asks the kernel to drive RTS as driver-enable
(TIOCSRS485 via pyserial); "rts" raises RTS for each write and drops it once the bytes' wire time has passed.

`LineDriver` is the device side, the base of the protocol drivers (gatewayd/drivers/bms.py): request/response
exchanges, one at a time on the line (zigpy-znp's shape: one lock per link, one future per awaited reply,
the timeout at the call). A poll's several exchanges are chained: each next request is sent from the reader
callback the moment the previous reply is whole, so the polling task wakes once per poll, not per reply
(on a board, an event-loop wake-up costs more CPU than parsing a frame). Both halves are here because they
are one mechanism (the port's failure fails the exchange in flight).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import structlog

from gatewayd.codecs.frames import Deframer, Malformed
from gatewayd.drivers.serial_edge import SerialEdge
from gatewayd.errors import DeviceTimeout, FrameError, TransportError
from gatewayd.model import Device, Result, SerialBus, Value
from gatewayd.types import SampleDriver, Sink

log = structlog.get_logger()


class Listener(Protocol):
    """What a device driver on the line offers it: bytes as they arrive, and the news that the port failed."""

    def received(self, data: bytes) -> None: ...

    def line_lost(self, reason: str) -> None: ...


class SerialLine:
    """One UART and the device drivers on it; one exchange at a time (`lock`), bytes to every listener."""

    reconnects_in_place = False  # a device's driver is started again after the bus returns

    def __init__(self, bus: SerialBus, make_driver: Callable[[SerialLine, Device], SampleDriver]) -> None:
        self.bus = bus
        self._make_driver = make_driver  # the protocols' driver factory (gatewayd.drivers.bms.create_driver)
        self.lock = asyncio.Lock()
        self._edge = SerialEdge(bus, self._received, self._lost)
        self.where = self._edge.where
        self._listeners: list[Listener] = []
        self.opens = 0
        self.failures = 0
        self.last_error: str | None = None

    @property
    def up(self) -> bool:
        """Whether the port is open and has not failed."""
        return self._edge.up

    @property
    def edge(self) -> SerialEdge:
        """The port under the line (where `gatewayctl capture` taps it)."""
        return self._edge

    @property
    def char_time(self) -> float:
        """Seconds one character takes on the wire (start, data, parity and stop bits)."""
        return self._edge.char_time

    @property
    def rx_bytes(self) -> int:
        """Bytes received since the line was made (over every open)."""
        return self._edge.rx_bytes

    @property
    def tx_bytes(self) -> int:
        """Bytes the kernel took for sending since the line was made."""
        return self._edge.tx_bytes

    async def open(self) -> None:
        """Open and configure the port (a no-op when open); TransportError when it is missing or unusable."""
        if self._edge.up:
            return
        self._edge.open()
        self.opens += 1
        log.info("serial port open", bus=self.bus.name, device=self.bus.device)

    def attach(self, device: Device) -> SampleDriver:
        """A driver for `device` on this line (no IO), by the protocol its map gives (jbd, daly, frames)."""
        return self._make_driver(self, device)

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
        if not self._edge.up:
            return
        self._edge.close()
        self._tell_lost("port closed")

    def status(self) -> dict[str, Any]:
        """Traffic counters for `gatewayctl status`."""
        return {"up": self.up, "rx_bytes": self.rx_bytes, "tx_bytes": self.tx_bytes, "opens": self.opens,
                "failures": self.failures, "last_error": self.last_error}

    def _received(self, data: bytes, when: float) -> None:
        for listener in tuple(self._listeners):
            listener.received(data)

    def _lost(self, reason: str) -> None:
        """The edge failed (and is closed already)."""
        self.failures += 1
        self.last_error = reason
        log.error("serial port lost", bus=self.bus.name, device=self.bus.device, error=reason)
        self._tell_lost(reason)

    def _tell_lost(self, reason: str) -> None:
        for listener in tuple(self._listeners):
            listener.line_lost(f"{self.where}: {reason}")

    @property
    def chains(self) -> bool:
        """Whether requests may be sent from a callback (`send_nowait`): always, except in rs485 mode rts."""
        return self._edge.chains

    def send_nowait(self, data: bytes) -> None:
        """Write `data` now, from a callback (not in rs485 mode rts); what the kernel's buffer does not take at
        once follows, in order, when it has room. TransportError when the port is down or fails."""
        self._edge.send_nowait(data)

    async def write(self, data: bytes) -> None:
        """Send `data` (RTS switched around it in rs485 mode rts); TransportError when the port is down or fails."""
        await self._edge.transmit(data)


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
