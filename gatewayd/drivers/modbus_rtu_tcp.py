"""Modbus RTU over TCP driver: RTU frames (unit, PDU, CRC; no MBAP header) on a TCP stream to a converter.

Cheap serial-to-Ethernet converters pass the bytes of a TCP connection to their RS-485 port and back, so
the master speaks RTU through them: the same transactions as on a serial line (`rtu_master`), without
the inter-frame silence (the converter keeps the serial timing) but with the broadcast turnaround (the
slaves behind it still need it). The connection is `transport.StreamEdge` (Nagle off, so a frame goes out
at once); the driver around the master is `rtu_link.RtuLink`.

Unlike the Modbus TCP driver, a timeout does not close the connection: behind one converter sit many units
of one RS-485 line, and one mute unit must not cost the others a reconnect (many converters accept a single
connection and free it slowly). A late reply is dropped before the next request or skipped as not matching
(see `rtu_master`). Outcomes otherwise as for RTU: exception -> DeviceError(code), silence -> DeviceTimeout,
corrupt reply -> FrameError; refused, unreachable, reset or closed by the converter (even between requests)
-> TransportError, `connected` False until `connect()` (the runtime's `BusLink` reconnects with backoff).
"""

from __future__ import annotations

from gatewayd.drivers.rtu_link import RtuLink
from gatewayd.drivers.rtu_master import LineTiming
from gatewayd.drivers.transport import StreamEdge, open_stream
from gatewayd.model import ModbusRtuOverTcpBus

BROADCAST_TURNAROUND = 0.1  # seconds of quiet after a broadcast (the spec's typical 100-200 ms)


class ModbusRtuOverTcpDriver(RtuLink[ModbusRtuOverTcpBus]):
    """The master of the RTU line behind one TCP connection, shared by every unit id on it."""

    def __init__(self, bus: ModbusRtuOverTcpBus) -> None:
        where = f"{bus.name} ({bus.host}:{bus.port}, RTU over TCP)"
        timing = LineTiming(char_time=0.0, gap=0.0, turnaround=BROADCAST_TURNAROUND, timeout=bus.timeout)

        async def connect(link: RtuLink[ModbusRtuOverTcpBus]) -> StreamEdge:
            return await open_stream(bus.host, bus.port, bus.timeout, link, where)

        super().__init__(bus, where, timing, connect)
