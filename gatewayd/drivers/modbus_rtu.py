"""Modbus RTU driver: gatewayd is the master of a serial line (RS-485 or RS-232), many unit ids behind it.

Why our own master instead of pymodbus's serial client: the bus must be the bottleneck, not us. Here the
serial descriptor sits on the event loop (`add_reader`, no thread, no polling), a reply is complete at its
predicted length rather than after a 3.5-character timeout, and the inter-frame silence is kept with a
timerfd, so the idle time we add between a reply and the next request is tens of microseconds (figures in
docs/performance.md). pyserial only opens and configures the port (baud rate, parity, RS-485 mode).
Transactions are `gatewayd.drivers.rtu_master`; framing is `gatewayd.codecs.rtu_frame`.

Outcomes: an exception reply -> DeviceError(code); no reply (a mute unit) -> DeviceTimeout; a corrupt reply
-> FrameError (a DeviceTimeout): for both the port stays open and the other units carry on. The port failing
(read error or end of file, EIO/ENXIO: a USB adapter unplugged, a pty closed) -> TransportError, `connected`
turns False at once (even between requests), and `connect()` reopens the device path when it is back.

RS-485 direction control (`bus.rs485.mode`): "auto" does nothing (the transceiver switches itself);
"ioctl" asks the kernel to drive RTS as driver-enable (TIOCSRS485 through pyserial's `rs485_mode`; its delays
are whole milliseconds there); "rts" switches RTS from here: transmit level, `delay_before_tx`, the frame,
then back to receive level once the frame's last bit is out (its wire time computed from the baud rate)
plus `delay_before_rx`. A port without that support (a pseudo-terminal has no modem lines nor RS-485
mode) fails `connect()` with a TransportError that says so.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable, Sequence

import serial
from serial.rs485 import RS485Settings

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.drivers.finetimer import FineTimer
from gatewayd.drivers.rtu_master import LineTiming, RtuMaster
from gatewayd.drivers.stats import BusStats
from gatewayd.errors import TransportError
from gatewayd.model import ModbusRtuBus, Rs485

_READ_CHUNK = 512

# What a port calls when its device failed: the driver closes the port and detaches it from the master.
_OnLost = Callable[[str], None]


class ModbusRtuDriver:
    """The master of one RTU line, shared by every device (unit id) on it."""

    def __init__(self, bus: ModbusRtuBus) -> None:
        self._bus = bus
        self._where = f"{bus.name} ({bus.device})"
        self.stats = BusStats()
        timing = LineTiming(bus.char_time, bus.frame_gap, bus.turnaround, bus.timeout)
        self._master = RtuMaster(self._where, timing, self.stats)
        self._port: _SerialPort | None = None

    @property
    def bus(self) -> ModbusRtuBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the port is open and has not failed."""
        return self._port is not None

    async def connect(self) -> None:
        """Open and configure the port (a no-op when open); TransportError when it is missing or unusable."""
        async with self._master.lock:
            if self._port is not None:
                return
            port = _SerialPort(self._bus, self._where, self._master, self._lost)
            port.open()
            self._port = port
            self._master.attach(port)

    async def close(self) -> None:
        """Close the port; a request in flight fails at once with TransportError."""
        self._lost("port closed")

    async def __aenter__(self) -> ModbusRtuDriver:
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
        port, self._port = self._port, None
        if port is not None:
            port.close()
        self._master.detach(reason)


class _SerialPort:
    """The open serial device: its descriptor on the loop, bytes in to the master, frames out (with RTS)."""

    def __init__(self, bus: ModbusRtuBus, where: str, master: RtuMaster, on_lost: _OnLost) -> None:
        self._bus = bus
        self._where = where
        self._master = master
        self._on_lost = on_lost
        self._serial: serial.Serial | None = None
        self._fd = -1
        self._loop = asyncio.get_running_loop()
        self._rts = bus.rs485 if bus.rs485.mode == "rts" else None
        self._timer = FineTimer()
        self._writable: asyncio.Future[None] | None = None

    def open(self) -> None:
        bus = self._bus
        try:
            port = serial.Serial(
                port=bus.device, baudrate=bus.baudrate, bytesize=bus.bytesize, parity=bus.parity.value,
                stopbits=bus.stopbits, timeout=0, write_timeout=0, exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self._where}: cannot open the port: {exc}") from exc
        try:
            _direction_control(port, bus.rs485)
        except TransportError as exc:
            port.close()
            raise TransportError(f"{self._where}: {exc}") from None
        self._serial, self._fd = port, port.fileno()
        os.set_blocking(self._fd, False)
        port.reset_input_buffer()  # whatever the line carried before we listened
        self._loop.add_reader(self._fd, self._readable)
        if self._rts is not None:
            self._timer.open()

    def close(self) -> None:
        if self._serial is None:
            return
        self._loop.remove_reader(self._fd)
        self._loop.remove_writer(self._fd)
        self._timer.close()
        if self._writable is not None and not self._writable.done():
            self._writable.set_result(None)
        with contextlib.suppress(OSError, serial.SerialException):  # a device already gone: the fd is released
            self._serial.close()
        self._serial, self._fd = None, -1

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, _READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:  # EIO, ENXIO: the device went away
            self._on_lost(f"port failed: {exc.strerror or exc}")
            return
        if not data:
            self._on_lost("port closed by the other end (end of file)")
            return
        self._master.received(data, self._loop.time())

    async def transmit(self, adu: bytes) -> None:
        if self._rts is not None:
            await self._transmit_rts(adu, self._rts)
        else:
            await self._write(adu)

    async def _transmit_rts(self, adu: bytes, rs485: Rs485) -> None:
        # Driver-enable on, its settling delay, the frame, and off again when the last stop bit has left
        # the UART: the kernel holds the bytes in its buffer, so that moment is computed from the baud rate.
        self._set_rts(rs485.rts_active_high)
        try:
            await self._timer.sleep_until(self._loop.time() + rs485.delay_before_tx)
            start = self._loop.time()
            await self._write(adu)
            await self._timer.sleep_until(start + len(adu) * self._bus.char_time + rs485.delay_before_rx)
        finally:
            if self._serial is not None:
                self._set_rts(not rs485.rts_active_high)

    def _set_rts(self, level: bool) -> None:
        assert self._serial is not None
        try:
            self._serial.rts = level
        except OSError as exc:
            self._fail(f"cannot switch RTS: {exc.strerror or exc}")

    async def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if self._serial is None:
                raise TransportError(f"{self._where}: not connected")
            try:
                view = view[os.write(self._fd, view) :]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                self._fail(f"write failed: {exc.strerror or exc}")
            if view:  # the kernel's buffer is full (a stalled line): wait until it takes more
                self._writable = self._loop.create_future()
                self._loop.add_writer(self._fd, self._writable.set_result, None)
                try:
                    await self._writable
                finally:
                    if self._fd >= 0:
                        self._loop.remove_writer(self._fd)
                    self._writable = None

    def _fail(self, reason: str) -> None:
        self._on_lost(reason)
        raise TransportError(f"{self._where}: {reason}")


def _direction_control(port: serial.Serial, rs485: Rs485) -> None:
    """Set up RS-485 direction control on an open port; TransportError (with what to do) where unsupported."""
    if rs485.mode == "ioctl":
        try:
            port.rs485_mode = RS485Settings(
                rts_level_for_tx=rs485.rts_active_high,
                rts_level_for_rx=not rs485.rts_active_high,
                delay_before_tx=rs485.delay_before_tx,
                delay_before_rx=rs485.delay_before_rx,
            )
        except (ValueError, OSError) as exc:
            raise TransportError(
                f"the port has no kernel RS-485 mode (TIOCSRS485: {exc}); use rs485 mode rts or auto"
            ) from None
    elif rs485.mode == "rts":
        try:
            port.rts = not rs485.rts_active_high  # receive until we send
        except OSError as exc:
            raise TransportError(
                f"the port cannot switch RTS for rs485 mode rts ({exc.strerror or exc}); a pseudo-terminal "
                "has no modem lines: use rs485 mode auto there"
            ) from None
    elif rs485.mode != "auto":
        raise TransportError(f"unknown rs485 mode {rs485.mode!r} (auto, ioctl, rts)")
