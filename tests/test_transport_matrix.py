"""The same driver tests over every Modbus transport: TCP and UDP (the MBAP master), RTU over TCP, and RTU on a
pty, each against pymodbus's own server for it (tools/sim), on loopback."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gatewayd import drivers
from gatewayd.codecs.modbus import WriteRequest
from gatewayd.errors import DeviceError, DeviceTimeout, FrameError, TransportError
from gatewayd.model import ModbusRtuBus, ModbusRtuOverTcpBus, ModbusTcpBus, ModbusUdpBus, Parity, Table
from gatewayd.types import RegisterDriver
from tests.drivers_common import read_words as words
from tests.drivers_common import until
from tools.sim.rtu_pymodbus import PymodbusRtuServer, RtuOverTcpServer, UdpServer
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(20)

H, IR, C, D = Table.HOLDING, Table.INPUT, Table.COIL, Table.DISCRETE
TIMEOUT = 0.15
TRANSPORTS = ["tcp", "udp", "rtu_over_tcp", "rtu_pty"]


def _server(kind: str, tmp_path: Path) -> tuple[SimServer, object]:
    """The server for a transport, and a function from it to the bus the driver is made for."""
    if kind == "tcp":
        return SimServer(units=(1, 2), size=256), lambda s: ModbusTcpBus("tcp", s.host, s.port, timeout=TIMEOUT)
    if kind == "udp":
        return UdpServer(units=(1, 2), size=256), lambda s: ModbusUdpBus("udp", s.host, s.port, timeout=TIMEOUT)
    if kind == "rtu_over_tcp":
        return RtuOverTcpServer(units=(1, 2), size=256), lambda s: ModbusRtuOverTcpBus(
            "conv", s.host, s.port, timeout=TIMEOUT)
    bus = ModbusRtuBus("rs485", str(tmp_path / "ttyRTU"), baudrate=115200, parity=Parity.NONE, timeout=TIMEOUT,
                       turnaround=0.02)
    return PymodbusRtuServer(bus, units=(1, 2), size=256), lambda s: bus


def _driver(bus: object) -> RegisterDriver:
    return drivers.create(bus)  # type: ignore[arg-type]  # one of the model's register buses


@pytest.fixture(params=TRANSPORTS)
async def pair(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[tuple[str, SimServer, RegisterDriver]]:
    kind = request.param
    server, bus_of = _server(kind, tmp_path)
    async with server:
        driver = _driver(bus_of(server))  # type: ignore[operator]  # the lambda above
        await driver.connect()
        yield kind, server, driver
        await driver.close()


def late_dropped(driver: RegisterDriver) -> int:
    """Late replies the driver dropped: counted by transaction id (MBAP), or as junk bytes (RTU)."""
    stats = getattr(driver, "stats")  # noqa: B009  # every driver here counts; the Protocol does not say so
    return int(getattr(stats, "late_replies", 0) or stats.junk_bytes)


async def test_reads_every_table(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """Holding and input registers, coils and discrete inputs read back what the server holds."""
    _, sim, driver = pair
    await sim.set_words(H, 10, [1, 2, 65535])
    await sim.set_words(IR, 20, [7, 8])
    await sim.set_words(C, 3, [1, 0, 1, 1])
    await sim.set_words(D, 5, [0, 1])
    assert await words(driver, H, 10, 3) == [1, 2, 65535]
    assert await words(driver, IR, 20, 2) == [7, 8]
    assert await words(driver, C, 3, 4) == [1, 0, 1, 1]
    assert await words(driver, D, 5, 2) == [0, 1]
    assert await words(driver, H, 0, 125) == [0] * 10 + [1, 2, 65535] + [0] * 112  # the longest read


async def test_writes_single_and_multiple(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """FC5, FC6, FC15 and FC16 writes reach the coils and holding registers."""
    _, sim, driver = pair
    await driver.write(1, [WriteRequest(C, 1, (1,), single=True), WriteRequest(C, 8, (1, 1, 0, 1)),
                           WriteRequest(H, 2, (4242,), single=True), WriteRequest(H, 30, tuple(range(100, 123)))])
    await sim.settled()
    assert await sim.get_words(C, 1) == (1,)
    assert await sim.get_words(C, 8, 4) == (1, 1, 0, 1)
    assert await sim.get_words(H, 2) == (4242,)
    assert await sim.get_words(H, 30, 23) == tuple(range(100, 123))


async def test_exception_code_is_device_error(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """An exception reply is DeviceError with its code; the link stays up and serves the next request."""
    _, sim, driver = pair
    sim.exception_code = 2
    with pytest.raises(DeviceError) as caught:
        await words(driver, H, 0, 1)
    assert caught.value.code == 2
    sim.exception_code = None
    assert await words(driver, H, 0, 1) == [0]
    assert driver.connected


async def test_silence_is_device_timeout(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """A unit that does not answer is DeviceTimeout after one timeout; the link stays, the other unit answers."""
    _, sim, driver = pair
    await sim.set_words(H, 0, [5], unit=1)
    sim.mute_units.add(2)
    started = time.monotonic()
    with pytest.raises(DeviceTimeout) as caught:
        await words(driver, H, 0, 1, unit=2)
    assert not isinstance(caught.value, FrameError)
    assert TIMEOUT <= time.monotonic() - started < 2 * TIMEOUT
    assert driver.connected
    assert await words(driver, H, 0, 1, unit=1) == [5]


async def test_late_reply_is_dropped_without_reconnect(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """A reply that comes after its request timed out is dropped; the connection stays, the next requests get
    their own answers."""
    _, sim, driver = pair
    await sim.set_words(H, 0, [10, 11, 12, 13])
    sim.reply_delay = 2 * TIMEOUT  # replies held past the timeout, each with its own transaction id
    with pytest.raises(DeviceTimeout):
        await words(driver, H, 0, 2)
    sim.reply_delay = 0.0
    assert await words(driver, H, 1, 3) == [11, 12, 13]  # sent while the late reply is still on its way
    await until(lambda: sim.held_sent == 1)  # the late reply is out; RTU drops it at (or during) the next request
    assert await words(driver, H, 0, 4) == [10, 11, 12, 13]
    assert late_dropped(driver) > 0
    assert driver.connected
    assert getattr(driver, "stats").frame_errors == 0  # noqa: B009  # see late_dropped


async def test_server_restart_is_transport_error_then_reconnects(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """The server going away is a TransportError (not a timeout) and `connected` False; once it is back,
    connect() works again and the tables are as they were."""
    transport, sim, driver = pair
    await sim.set_words(H, 0, [99])
    await sim.stop()
    with pytest.raises(TransportError) as caught:
        await words(driver, H, 0, 1)
    assert not isinstance(caught.value, DeviceTimeout)
    assert not driver.connected
    await sim.start()
    await driver.connect()
    for attempt in range(5):  # UDP: a datagram to a server still binding is lost, a miss (as in the daemon)
        try:
            assert await words(driver, H, 0, 1) == [99]
            break
        except DeviceTimeout:
            if transport != "udp" or attempt == 4:
                raise
    assert driver.connected


async def test_two_unit_ids_on_one_connection(pair: tuple[str, SimServer, RegisterDriver]) -> None:
    """Two unit ids behind one connection each answer with their own tables, also when asked concurrently."""
    _, sim, driver = pair
    await sim.set_words(H, 0, [1001, 1002], unit=1)
    await sim.set_words(H, 0, [2001, 2002], unit=2)
    results = await asyncio.gather(*(words(driver, H, 0, 2, unit=u) for u in (1, 2, 1, 2, 2, 1)))
    assert results == [[1001, 1002], [2001, 2002], [1001, 1002], [2001, 2002], [2001, 2002], [1001, 1002]]
    await driver.write(2, [WriteRequest(H, 1, (7,), single=True)])
    assert await words(driver, H, 1, 1, unit=1) == [1002]
    assert await words(driver, H, 1, 1, unit=2) == [7]
    assert driver.connected


@pytest.mark.timeout(60)
async def test_a_peer_that_stops_reading_costs_a_transport_error_not_a_hang() -> None:
    """A Modbus TCP peer that accepts and never reads: once the send buffer is full, a request fails within its
    timeout with TransportError (the link is no good), never hangs past it nor raises CancelledError (a shared
    drain future, cancelled by one timeout, used to poison every later request)."""
    from gatewayd.drivers.mbap import MbapDriver

    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    driver = MbapDriver(ModbusTcpBus("stall", "127.0.0.1", listener.getsockname()[1], timeout=0.02))
    await driver.connect()
    # A small kernel send buffer, so the edge's own high-water mark is reached after ~250 requests, not ~10,000.
    driver._edge._transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)  # type: ignore[union-attr]
    peer, _ = listener.accept()  # pending already: the kernel accepted it
    request = WriteRequest(H, 0, tuple(range(123)))
    outcome: BaseException | None = None
    try:
        for _ in range(20_000):  # bounded: the buffers fill long before
            started = time.monotonic()
            try:
                await asyncio.wait_for(driver.write(1, [request]), 5.0)
            except DeviceTimeout:
                continue
            except BaseException as exc:  # what it is, is the point
                outcome = exc
                break
        assert isinstance(outcome, TransportError) and "stopped reading" in str(outcome), repr(outcome)
        assert time.monotonic() - started < 1.0
    finally:
        peer.close()
        listener.close()
        await driver.close()
