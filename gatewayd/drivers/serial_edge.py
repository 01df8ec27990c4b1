"""The serial-port edge under the RTU master and the UART devices: open, the fd on the loop, writes, loss, close.

pyserial only opens and configures the port (baud rate, parity, stop bits, byte size, RS-485 mode); from then
on the descriptor is ours and sits on the event loop (`add_reader`: no thread, no polling). Each wake-up reads
what the kernel holds in one `os.read` and hands it, with its receive time (`loop.time()`), to `on_data`.

Writes go straight to the non-blocking descriptor. What the kernel's buffer does not take at once (a stalled
line) is kept in order in a backlog that a writer callback (`add_writer`) drains; `send_nowait` returns at once
(the UART devices send their next request from the reader callback), `transmit` returns once the kernel has
taken every byte (the RTU master times its reply from there).

The port failing -- a read or write error (EIO, ENXIO: a USB adapter pulled, a pty closed), end of file, RTS
that cannot be switched -- closes it at once and is reported to `on_lost` exactly once; a waiting `transmit`
fails with TransportError. `open()` may be called again afterwards (it fails while the device path is missing).

RS-485 direction control (`rs485.mode`): "auto" does nothing (the transceiver switches itself); "ioctl" asks
the kernel to drive RTS as driver-enable (TIOCSRS485 through pyserial's `rs485_mode`; its delays are whole
milliseconds there); "rts" switches RTS from here: transmit level, `delay_before_tx`, the frame, then back to
receive level once the frame's last bit is out (its wire time from the baud rate) plus `delay_before_rx`, both
waits on a timerfd (`FineTimer`). A port without that support (a pseudo-terminal has no modem lines nor RS-485
mode) fails `open()` with a TransportError that says so.

Capture (`gatewayctl capture`): `tap`, None unless a capture runs, is called with (True, frame) for every frame
handed to `send_nowait`/`transmit` and (False, bytes) for every read, on the loop: one attribute check each
when off. It sees frames as the drivers send them, not how the kernel took them.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import time
from collections.abc import Callable
from typing import NoReturn, Protocol

import serial
from serial.rs485 import RS485Settings

from gatewayd.drivers.finetimer import FineTimer
from gatewayd.drivers.transport import ByteTap
from gatewayd.errors import TransportError
from gatewayd.model import Parity, Rs485

# More than a tty's receive buffer holds (N_TTY keeps 4 KiB): one read takes all that is there.
_READ_SIZE = 8192
# Bytes that may wait for a stalled line beyond what the kernel holds: far more than any frame a device here
# takes, so only a line that takes nothing at all reaches it (a memory bound; a timed-out transmit drops its own).
MAX_BACKLOG = 1 << 20

OnData = Callable[[bytes, float], None]
"""Bytes received and the loop time of the wake-up that read them."""

OnLost = Callable[[str], None]
"""The port failed (the reason); it is already closed when this is called."""


class SerialSettings(Protocol):
    """The line settings the edge needs; `ModbusRtuBus` and `SerialBus` both are."""

    @property
    def name(self) -> str: ...
    @property
    def device(self) -> str: ...
    @property
    def baudrate(self) -> int: ...
    @property
    def parity(self) -> Parity: ...
    @property
    def stopbits(self) -> int: ...
    @property
    def bytesize(self) -> int: ...
    @property
    def char_time(self) -> float: ...
    @property
    def rs485(self) -> Rs485 | None: ...


class SerialEdge:
    """One serial port on the event loop: bytes in to `on_data`, bytes out, its failure to `on_lost` once."""

    def __init__(self, settings: SerialSettings, on_data: OnData, on_lost: OnLost) -> None:
        self.settings = settings
        self.where = f"{settings.name} ({settings.device})"
        self._on_data = on_data
        self._on_lost = on_lost
        rs485 = settings.rs485
        self._rs485 = rs485 if rs485 is not None and rs485.mode != "auto" else None
        self._rts = rs485 if rs485 is not None and rs485.mode == "rts" else None
        self.char_time = settings.char_time  # seconds one character takes on the wire
        self._serial: serial.Serial | None = None
        self._fd = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._now: Callable[[], float] = time.monotonic
        self._timer = FineTimer()
        self._backlog = bytearray()
        self._drained: list[asyncio.Future[None]] = []
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.tap: ByteTap | None = None  # a capture's hook (gatewayctl capture); None when none runs

    @property
    def up(self) -> bool:
        """Whether the port is open and has not failed."""
        return self._serial is not None

    @property
    def chains(self) -> bool:
        """Whether a frame may be sent from a callback (`send_nowait`): always, except in rs485 mode rts, where
        RTS is switched around each frame by `transmit`."""
        return self._rts is None

    def fileno(self) -> int:
        """The port's descriptor, -1 when closed."""
        return self._fd

    def open(self) -> None:
        """Open and configure the port on the running loop (a no-op when open); TransportError when it is
        missing or cannot do what the settings ask."""
        if self._serial is not None:
            return
        s = self.settings
        try:
            port = serial.Serial(
                port=s.device, baudrate=s.baudrate, bytesize=s.bytesize, parity=s.parity.value,
                stopbits=s.stopbits, timeout=0, write_timeout=0, exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self.where}: cannot open the port: {exc}") from exc
        try:
            if self._rs485 is not None:
                _direction_control(port, self._rs485)
        except TransportError as exc:
            port.close()
            raise TransportError(f"{self.where}: {exc}") from None
        loop = asyncio.get_running_loop()
        self._loop, self._now = loop, loop.time
        self._serial, self._fd = port, port.fileno()
        os.set_blocking(self._fd, False)
        port.reset_input_buffer()  # whatever the line carried before we listened
        loop.add_reader(self._fd, self._readable)
        if self._rts is not None:
            self._timer.open()

    def close(self) -> None:
        """Close the port (a no-op when closed; `on_lost` is not called); a waiting `transmit` fails."""
        self._shut("port closed")

    # -- receiving ----------------------------------------------------------------------------------------------

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO, ENXIO: the device went away
            self._lose(f"port failed: {exc.strerror or exc}")
            return
        if not data:
            self._lose("port closed by the other end (end of file)")
            return
        self.rx_bytes += len(data)
        tap = self.tap
        if tap is not None:
            tap(False, data)
        self._on_data(data, self._now())

    # -- sending ------------------------------------------------------------------------------------------------

    def send_nowait(self, data: bytes) -> None:
        """Write `data` now, from a callback or a task (no RTS switching); what the kernel does not take at once
        is written when it has room, in order. TransportError when the port is down or fails."""
        if self._serial is None:
            raise TransportError(f"{self.where}: not open")
        tap = self.tap
        if tap is not None:
            tap(True, data)
        if self._backlog:  # behind bytes still waiting for room
            if len(self._backlog) + len(data) > MAX_BACKLOG:
                # The line has not taken a byte for a long while: queueing more only delivers stale frames
                # later (requests already reported as timed out). The port is no good until reopened.
                self._fail(f"the line takes nothing: {len(self._backlog)} bytes still waiting to go out")
            self._backlog += data
            return
        try:
            sent = os.write(self._fd, data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._fail(f"write failed: {exc.strerror or exc}")
        self.tx_bytes += sent
        if sent < len(data):  # the kernel's buffer is full (a stalled line): the rest waits for room
            self._backlog += memoryview(data)[sent:]
            assert self._loop is not None
            self._loop.add_writer(self._fd, self._writable)

    async def transmit(self, data: bytes) -> None:
        """Send `data` (RTS switched around it in rs485 mode rts) and return once the kernel took all of it;
        TransportError when the port is down or fails meanwhile."""
        if self._rts is not None:
            await self._transmit_rts(data, self._rts)
            return
        self.send_nowait(data)
        if self._backlog:
            await self._drain()

    async def _transmit_rts(self, data: bytes, rs485: Rs485) -> None:
        # Driver-enable on, its settling delay, the frame, and off again when the last stop bit has left
        # the UART: the kernel holds the bytes in its buffer, so that moment is computed from the baud rate.
        self._set_rts(rs485.rts_active_high)
        try:
            await self._timer.sleep_until(self._now() + rs485.delay_before_tx)
            start = self._now()
            self.send_nowait(data)
            if self._backlog:
                await self._drain()
            await self._timer.sleep_until(start + len(data) * self.char_time + rs485.delay_before_rx)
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

    async def _drain(self) -> None:
        """Wait until the backlog is written; TransportError if the port goes first. Cancelled (the request's
        timeout), the unsent bytes are dropped from our backlog and the kernel's output buffer: a frame whose
        request already failed must not reach the line later."""
        assert self._loop is not None
        waiter: asyncio.Future[None] = self._loop.create_future()
        self._drained.append(waiter)
        try:
            await waiter
        except asyncio.CancelledError:
            self._discard_output()
            raise
        finally:
            with contextlib.suppress(ValueError):
                self._drained.remove(waiter)

    def _discard_output(self) -> None:
        del self._backlog[:]
        if self._loop is not None and self._fd >= 0:
            self._loop.remove_writer(self._fd)
        with contextlib.suppress(OSError, termios.error):
            termios.tcflush(self._fd, termios.TCOFLUSH)

    def _writable(self) -> None:
        try:
            sent = os.write(self._fd, self._backlog)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lose(f"write failed: {exc.strerror or exc}")
            return
        self.tx_bytes += sent
        del self._backlog[:sent]
        if self._backlog:
            return
        assert self._loop is not None
        self._loop.remove_writer(self._fd)
        for waiter in self._drained:
            if not waiter.done():
                waiter.set_result(None)

    # -- failing and closing -----------------------------------------------------------------------------------

    def _fail(self, reason: str) -> NoReturn:
        self._lose(reason)
        raise TransportError(f"{self.where}: {reason}")

    def _lose(self, reason: str) -> None:
        if self._serial is None:
            return
        self._shut(reason)
        self._on_lost(reason)

    def _shut(self, reason: str) -> None:
        port, self._serial = self._serial, None
        if port is None:
            return
        assert self._loop is not None
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self._timer.close()
        self._backlog.clear()
        for waiter in self._drained:
            if not waiter.done():
                waiter.set_exception(TransportError(f"{self.where}: {reason}"))
        with contextlib.suppress(OSError, serial.SerialException):  # a device already gone: the fd is released
            port.close()
        self._fd = -1


def _direction_control(port: serial.Serial, rs485: Rs485) -> None:
    """Set up RS-485 direction control on an open port; TransportError (with what to do) where unsupported."""
    if rs485.mode == "ioctl":
        try:
            port.rs485_mode = RS485Settings(
                rts_level_for_tx=rs485.rts_active_high, rts_level_for_rx=not rs485.rts_active_high,
                delay_before_tx=rs485.delay_before_tx, delay_before_rx=rs485.delay_before_rx,
            )
        except (ValueError, OSError) as exc:
            raise TransportError(
                f"rs485 mode ioctl is not possible on this port: it has no kernel RS-485 mode (TIOCSRS485: {exc});"
                " a pseudo-terminal has none: use rs485 mode rts or auto"
            ) from None
    elif rs485.mode == "rts":
        try:
            port.rts = not rs485.rts_active_high  # receive until we send
        except (ValueError, OSError) as exc:
            raise TransportError(
                f"rs485 mode rts is not possible on this port: it cannot switch RTS ({exc}); a pseudo-terminal "
                "has no modem lines: use rs485 mode auto there"
            ) from None
    else:
        raise TransportError(f"unknown rs485 mode {rs485.mode!r} (auto, ioctl, rts)")
