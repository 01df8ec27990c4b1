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

from gatewayd.drivers.rtu_link import RtuLink
from gatewayd.drivers.rtu_master import LineTiming
from gatewayd.drivers.serial_edge import SerialEdge
from gatewayd.model import ModbusRtuBus


class ModbusRtuDriver(RtuLink[ModbusRtuBus]):
    """The master of one RTU line, shared by every device (unit id) on it: `RtuLink` on a serial edge."""

    def __init__(self, bus: ModbusRtuBus) -> None:
        timing = LineTiming(bus.char_time, bus.frame_gap, bus.turnaround, bus.timeout)
        super().__init__(bus, f"{bus.name} ({bus.device})", timing, _open_port)


async def _open_port(link: RtuLink[ModbusRtuBus]) -> SerialEdge:
    """A new serial edge on the link's port, its bytes (stamped per read) and its loss to the link."""
    edge = SerialEdge(link.bus, link.received_at, link.lost)
    edge.open()
    return edge
