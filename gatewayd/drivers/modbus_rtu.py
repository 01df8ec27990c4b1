"""Modbus RTU driver: gatewayd is the master of a serial line (RS-485 or RS-232), many unit ids behind it.

Why our own master instead of pymodbus's serial client: the bus must be the bottleneck, not us. Here the
serial descriptor sits on the event loop (`add_reader`, no thread, no polling), a reply is complete at its
predicted length rather than after a 3.5-character timeout, and the inter-frame silence is kept with a
timerfd, so the idle time we add between a reply and the next request is tens of microseconds (figures in
docs/performance.md). The port (pyserial's settings, RS-485 direction control, the descriptor on the loop,
loss) is `gatewayd.drivers.serial_edge`, the same edge the UART devices use; transactions are
`gatewayd.drivers.rtu_master`; framing is `gatewayd.codecs.rtu_frame`.

Outcomes: an exception reply -> DeviceError(code); no reply (a mute unit) -> DeviceTimeout; a corrupt reply
-> FrameError (a DeviceTimeout): for both the port stays open and the other units carry on. The port failing
(read error or end of file, EIO/ENXIO: a USB adapter unplugged, a pty closed) -> TransportError, `connected`
turns False at once (even between requests), and `connect()` reopens the device path when it is back.

RS-485 direction control (`bus.rs485.mode`: auto, ioctl, rts) is the edge's; in mode rts it switches RTS
around each frame, its wire time computed from the baud rate. A port without that support (a pseudo-terminal
has no modem lines nor RS-485 mode) fails `connect()` with a TransportError that says so.
"""

from __future__ import annotations

from collections.abc import Sequence

from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.drivers.rtu_master import LineTiming, RtuMaster
from gatewayd.drivers.serial_edge import SerialEdge
from gatewayd.drivers.stats import BusStats
from gatewayd.model import ModbusRtuBus


class ModbusRtuDriver:
    """The master of one RTU line, shared by every device (unit id) on it."""

    def __init__(self, bus: ModbusRtuBus) -> None:
        self._bus = bus
        self.stats = BusStats()
        timing = LineTiming(bus.char_time, bus.frame_gap, bus.turnaround, bus.timeout)
        self._master = RtuMaster(f"{bus.name} ({bus.device})", timing, self.stats)
        self._edge = SerialEdge(bus, self._master.received, self._lost)  # bytes straight to the master

    @property
    def bus(self) -> ModbusRtuBus:
        return self._bus

    @property
    def connected(self) -> bool:
        """Whether the port is open and has not failed."""
        return self._edge.up

    async def connect(self) -> None:
        """Open and configure the port (a no-op when open); TransportError when it is missing or unusable."""
        async with self._master.lock:
            if self._edge.up:
                return
            self._edge.open()
            self._master.attach(self._edge)

    async def close(self) -> None:
        """Close the port; a request in flight fails at once with TransportError."""
        self._edge.close()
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
        """The edge is closed (it failed, or we closed it): detach it from the master."""
        self._master.detach(reason)
