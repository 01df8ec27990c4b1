"""The RTU-over-TCP driver and the MBAP master over UDP against pymodbus's own servers on loopback: the same
tests over both transports, then what each does on its own (late replies, a server going away, broadcast)."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from gatewayd import drivers
from gatewayd.codecs.modbus import ReadRequest, WriteRequest, decode, plan_reads
from gatewayd.ctl.dump import print_status
from gatewayd.drivers.mbap import MbapDriver
from gatewayd.drivers.modbus_rtu_tcp import ModbusRtuOverTcpDriver
from gatewayd.drivers.transport import StreamEdge
from gatewayd.errors import DeviceError, DeviceTimeout, FrameError, TransportError
from gatewayd.model import Encoding, Field, ModbusRtuOverTcpBus, ModbusUdpBus, Prim, Register, Scalar, String, Table
from tests.drivers_common import read_words as words
from tests.drivers_common import until
from tests.rig import Rig
from tests.rig import until as eventually
from tools.sim.rtu_pymodbus import RtuOverTcpServer, UdpServer
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(20)

H, IR, C, D = Table.HOLDING, Table.INPUT, Table.COIL, Table.DISCRETE
TIMEOUT = 0.15
Driver = ModbusRtuOverTcpDriver | MbapDriver

FIELDS = [
    Field("part", Scalar(Prim.BOOL), source=Register(C, 0, Encoding.BIT)),
    Field("guard", Scalar(Prim.BOOL), source=Register(D, 3, Encoding.BIT)),
    Field("count", Scalar(Prim.UDINT), source=Register(IR, 4, Encoding.UINT32)),
    Field("speed", Scalar(Prim.REAL), source=Register(H, 10, Encoding.FLOAT32)),
    Field("label", String(16), source=Register(H, 30, Encoding.STRING, count=8)),
]


def make_driver(kind: str, sim: SimServer) -> Driver:
    if kind == "rtu_over_tcp":
        return ModbusRtuOverTcpDriver(ModbusRtuOverTcpBus("conv", sim.host, sim.port, timeout=TIMEOUT))
    return make_udp(sim)


def make_udp(sim: SimServer) -> MbapDriver:
    """The driver the registry makes for a modbus_udp bus (test_registry_creates_both_unconnected)."""
    return MbapDriver(ModbusUdpBus("udp", sim.host, sim.port, timeout=TIMEOUT))


@pytest.fixture(params=["rtu_over_tcp", "udp"])
async def pair(request: pytest.FixtureRequest) -> AsyncIterator[tuple[SimServer, Driver]]:
    server: SimServer = RtuOverTcpServer(units=(1, 2), size=256) if request.param == "rtu_over_tcp" else UdpServer(
        units=(1, 2), size=256)
    async with server:
        driver = make_driver(request.param, server)
        await driver.connect()
        yield server, driver
        await driver.close()


@pytest.fixture
async def tcp() -> AsyncIterator[RtuOverTcpServer]:
    async with RtuOverTcpServer(units=(1, 2), size=256) as server:
        yield server


@pytest.fixture
async def udp() -> AsyncIterator[UdpServer]:
    async with UdpServer(units=(1, 2), size=256) as server:
        yield server




# -- the same over both transports --------------------------------------------------------------------------


async def test_every_table_of_two_units(pair: tuple[SimServer, Driver]) -> None:
    """Coils, discrete inputs, input and holding registers of two units read; coils and registers written."""
    sim, driver = pair
    for unit in (1, 2):
        raws: tuple[Any, ...] = (True, True, 70000 + unit, 0.5 * unit, f"UNIT-{unit}")
        for f, raw in zip(FIELDS, raws, strict=True):
            assert f.source is not None
            await sim.set(f.source, raw, unit=unit)
    plan = plan_reads(FIELDS, max_gap=8)
    for unit in (1, 2):
        image = await driver.read(unit, plan)
        assert {f.name: decode(f, image) for f in FIELDS} == {
            "part": True, "guard": True, "count": 70000 + unit, "speed": 0.5 * unit, "label": f"UNIT-{unit}"}
    await driver.write(2, [WriteRequest(C, 40, (1, 0, 1)), WriteRequest(C, 50, (1,), single=True),
                           WriteRequest(H, 60, tuple(range(123))), WriteRequest(H, 200, (65535,), single=True)])
    await sim.settled()
    assert await sim.get_words(C, 40, 3, unit=2) == (1, 0, 1)
    assert await sim.get_words(C, 50, unit=2) == (1,)
    assert await sim.get_words(H, 60, 123, unit=2) == tuple(range(123))
    assert await sim.get_words(H, 200, unit=2) == (65535,)
    assert await sim.get_words(H, 60, 3, unit=1) == (0, 0, 0)
    assert driver.stats.transactions == 2 * len(plan) + 4


async def test_exception_replies(pair: tuple[SimServer, Driver]) -> None:
    """An exception reply is DeviceError(code) and is counted for its unit; the link stays up."""
    sim, driver = pair
    sim.exception_code = 2
    with pytest.raises(DeviceError) as caught:
        await words(driver, H, 0, 1, unit=2)
    assert caught.value.code == 2
    sim.exception_code = None
    assert await words(driver, H, 0, 1, unit=2) == [0]
    assert driver.stats.exceptions == {2: 1}
    assert driver.connected


async def test_a_mute_unit_times_out_and_the_link_stays(pair: tuple[SimServer, Driver]) -> None:
    """A unit that does not answer costs one timeout; the connection stays and the other unit answers."""
    sim, driver = pair
    await sim.set_words(H, 0, [3, 4], unit=1)
    sim.mute_units.add(2)
    start = time.monotonic()
    with pytest.raises(DeviceTimeout) as caught:
        await words(driver, H, 0, 2, unit=2)
    assert not isinstance(caught.value, FrameError)
    assert TIMEOUT <= time.monotonic() - start < 2 * TIMEOUT  # one timeout, not two
    assert driver.connected
    assert await words(driver, H, 0, 2, unit=1) == [3, 4]
    assert driver.stats.timeouts == {2: 1}


async def test_a_late_reply_is_not_taken_for_the_next_one(pair: tuple[SimServer, Driver]) -> None:
    """A reply that comes after its request timed out is dropped (RTU: as junk; UDP: by its transaction id);
    later requests get their own."""
    sim, driver = pair
    await sim.set_words(H, 0, [10, 11, 12, 13], unit=1)
    sim.delay = 0.3
    with pytest.raises(DeviceTimeout):
        await words(driver, H, 0, 2)
    sim.delay = 0.0
    assert await words(driver, H, 1, 3) == [11, 12, 13]
    # pymodbus stamps a late reply with the transaction id of the last request it received, so over UDP
    # wait until the late datagram was dropped before sending again (a real device would not do that).
    await until(lambda: sim.answered >= 2 and (isinstance(driver, ModbusRtuOverTcpDriver)
                                               or driver.stats.late_replies > 0))
    assert await words(driver, H, 2, 1) == [12]
    assert await words(driver, H, 0, 4) == [10, 11, 12, 13]
    assert driver.stats.junk_bytes > 0
    assert driver.stats.frame_errors == 0
    if isinstance(driver, MbapDriver):
        assert driver.stats.late_replies == 1
        assert driver.stats.responses == driver.stats.transactions - 1  # all but the timed-out one answered
        assert driver.connected  # no reconnect for a late reply


# -- RTU over TCP ------------------------------------------------------------------------------------------


async def test_rtu_over_tcp_server_going_away_and_back(tcp: RtuOverTcpServer) -> None:
    """The converter closing the connection is TransportError and `connected` False; refused while it is down;
    connect() works again once it is back on its port."""
    async with make_driver("rtu_over_tcp", tcp) as driver:
        await tcp.set_words(H, 0, [99])
        await tcp.stop()
        await until(lambda: not driver.connected)
        with pytest.raises(TransportError) as caught:
            await words(driver, H, 0, 1)
        assert not isinstance(caught.value, DeviceTimeout)
        with pytest.raises(TransportError, match="cannot connect"):
            await driver.connect()
        await tcp.start()
        await driver.connect()
        assert await words(driver, H, 0, 1) == [99]


async def test_rtu_over_tcp_request_in_flight_fails_when_the_converter_goes(tcp: RtuOverTcpServer) -> None:
    """The converter closing the connection fails the request awaiting its reply at once with TransportError,
    long before that request's timeout; a timeout alone never closes it (one connection, Nagle off)."""
    async with make_driver("rtu_over_tcp", tcp) as driver:
        edge = driver._edge  # the connection itself (private: no public name tells one connection from another)
        assert isinstance(edge, StreamEdge) and edge._transport is not None
        assert edge._transport.get_extra_info("socket").getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        tcp.mute_units.add(2)
        with pytest.raises(DeviceTimeout):
            await words(driver, H, 0, 1, unit=2)
        assert driver.connected and driver._edge is edge
        tcp.set_half_open(True)  # requests are taken but never answered
        seen = tcp.requests
        pending = asyncio.ensure_future(driver.read(1, [ReadRequest(H, 0, 1)], timeout=10.0))
        await until(lambda: tcp.requests > seen)
        start = time.monotonic()
        await tcp.stop()
        with pytest.raises(TransportError, match="connection lost"):
            await pending
        assert time.monotonic() - start < 2.0 and not driver.connected


async def test_rtu_over_tcp_broadcast(tcp: RtuOverTcpServer) -> None:
    """A write to unit 0 is sent, unanswered, and reaches every unit behind the converter."""
    async with make_driver("rtu_over_tcp", tcp) as driver:
        await driver.write(0, [WriteRequest(H, 5, (4321,), single=True)])
        assert await words(driver, H, 5, 1, unit=2) == [4321]
        assert await tcp.get_words(H, 5, unit=1) == (4321,)
        assert driver.stats.broadcasts == 1
        assert driver.stats.timeouts == {}


# -- UDP -------------------------------------------------------------------------------------------------------


async def test_udp_server_going_away_is_a_transport_error(udp: UdpServer) -> None:
    """With the server gone, the port-unreachable answer makes the request a TransportError, `connected`
    False; connect() opens a new socket that works once the server is back."""
    async with make_driver("udp", udp) as driver:
        await udp.set_words(H, 0, [17])
        await udp.stop()
        with pytest.raises(TransportError) as caught:
            await words(driver, H, 0, 1)
        assert not isinstance(caught.value, DeviceTimeout)
        assert not driver.connected
        await udp.start()
        await driver.connect()
        assert await words(driver, H, 0, 1) == [17]


async def test_udp_unit_zero_is_an_ordinary_unit(udp: UdpServer) -> None:
    """Over UDP unit 0 is no broadcast: a read of it is sent and answered (here with an exception reply, since
    the server has no unit 0: 4 from pymodbus before 3.16.3, 11 "gateway target failed to respond" from
    3.16.3), not refused before sending as on an RTU line."""
    async with make_udp(udp) as driver:
        with pytest.raises(DeviceError) as caught:
            await words(driver, H, 0, 1, unit=0)
        assert caught.value.code in (4, 11)
        assert driver.stats.transactions == driver.stats.responses == 1
        assert driver.stats.exceptions == {0: 1}


def test_registry_creates_both_unconnected() -> None:
    """`create(bus)` picks the RTU-over-TCP driver and the MBAP master (UDP) by kind; neither has done IO yet."""
    tcp_driver = drivers.create(ModbusRtuOverTcpBus("conv", "127.0.0.1", 1))
    udp_driver = drivers.create(ModbusUdpBus("udp", "127.0.0.1", 1))
    assert isinstance(tcp_driver, ModbusRtuOverTcpDriver)
    assert isinstance(udp_driver, MbapDriver)
    assert not tcp_driver.connected and not udp_driver.connected


UDP_MAP = """
gateway:
  shm: {{mode: "0660", group: null}}
buses:
  link: {{kind: modbus_udp, host: 127.0.0.1, port: {port}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  meter:
    bus: link
    unit_id: 1
    poll: 20ms
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          energy: {{type: UINT, from: {{holding: 3}}}}
"""


@pytest.mark.timeout(30)
async def test_status_shows_a_udp_bus_traffic(tmp_path: Path, udp: UdpServer,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """`gatewayctl status` on a modbus_udp bus: the MBAP master's counters, printed as a line's traffic."""
    await udp.set_words(H, 3, [4321])
    async with Rig(tmp_path, UDP_MAP, port=udp.port) as rig:
        await eventually(lambda: rig.segment("meter", "meter")["fields"]["energy"]["value"] == 4321, 10.0, "a poll")
        traffic = (await rig.status())["buses"]["link"]["traffic"]
        assert traffic["transactions"] == traffic["requests"] >= 1 and traffic["responses"] >= 1
        assert traffic["timeouts"] == {} and traffic["late_replies"] == 0 and 0 < traffic["utilisation"] < 1
        print_status(await rig.status())
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("    utilisation ") and "transactions/s" in line and "timeouts: none" in line
               for line in lines), lines
