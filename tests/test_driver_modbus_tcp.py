"""The Modbus TCP driver against a real pymodbus server on loopback, the driver registry and the backoff."""

from __future__ import annotations

import asyncio
import random
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from types import SimpleNamespace

import pytest

from gatewayd import drivers
from gatewayd.codecs.modbus import ReadRequest, WriteRequest, decode, plan_reads
from gatewayd.drivers.backoff import Backoff
from gatewayd.drivers.modbus_tcp import ModbusTcpDriver
from gatewayd.errors import DeviceError, DeviceTimeout, TransportError
from gatewayd.model import Encoding, Field, ModbusTcpBus, Prim, Register, Scalar, String, Table
from tests.drivers_common import read_words, until
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(20)

H, IR, C, D = Table.HOLDING, Table.INPUT, Table.COIL, Table.DISCRETE
TIMEOUT = 0.25


def bus_for(sim: SimServer, timeout: float = TIMEOUT) -> ModbusTcpBus:
    return ModbusTcpBus("test", sim.host, sim.port, timeout=timeout)


@pytest.fixture
async def sim() -> AsyncIterator[SimServer]:
    async with SimServer(units=(1, 2), size=256) as server:
        yield server


@pytest.fixture
async def driver(sim: SimServer) -> AsyncIterator[ModbusTcpDriver]:
    d = ModbusTcpDriver(bus_for(sim))
    await d.connect()
    yield d
    await d.close()




# -- reads and writes ------------------------------------------------------------------------------------------


async def test_reads_all_four_tables(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """One plan reads coils, discrete inputs, input and holding registers; the codec decodes the image."""
    fields = [
        Field("part", Scalar(Prim.BOOL), source=Register(C, 0, Encoding.BIT)),
        Field("guard", Scalar(Prim.BOOL), source=Register(D, 3, Encoding.BIT)),
        Field("count", Scalar(Prim.UDINT), source=Register(IR, 4, Encoding.UINT32)),
        Field("speed", Scalar(Prim.REAL), source=Register(H, 10, Encoding.FLOAT32)),
        Field("label", String(16), source=Register(H, 30, Encoding.STRING, count=8)),
    ]
    raws: tuple[int | float | str | bool, ...] = (True, True, 70000, 1.25, "CONVEYOR-01")
    for f, raw in zip(fields, raws, strict=True):
        assert f.source is not None
        await sim.set(f.source, raw)
    image = await driver.read(1, plan_reads(fields, max_gap=8))
    assert {f.name: decode(f, image) for f in fields} == {
        "part": True,
        "guard": True,
        "count": 70000,
        "speed": 1.25,
        "label": "CONVEYOR-01",
    }


async def test_unit_ids_address_separate_tables(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """The unit id picks the device behind the connection."""
    await sim.set_words(H, 0, (11,), unit=1)
    await sim.set_words(H, 0, (22,), unit=2)
    assert await read_words(driver, H, 0, 1, unit=1) == [11]
    assert await read_words(driver, H, 0, 1, unit=2) == [22]


async def test_writes_single_and_multiple(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """FC5, FC6, FC15 and FC16 requests reach the coils and holding registers."""
    await driver.write(
        1,
        [
            WriteRequest(C, 5, (1,), single=True),
            WriteRequest(C, 8, (1, 0, 1)),
            WriteRequest(H, 40, (0x1234,), single=True),
            WriteRequest(H, 50, (1, 2, 3)),
        ],
    )
    assert await sim.get_words(C, 5, 6) == (1, 0, 0, 1, 0, 1)
    assert await sim.get_words(H, 40) == (0x1234,)
    assert await sim.get_words(H, 50, 3) == (1, 2, 3)


async def test_multiple_write_of_one_word_uses_fc16(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """A device that refuses FC5/FC6 still takes a one-word write planned as multiple (FC15/FC16)."""
    sim.refused_functions = frozenset({5, 6})
    await driver.write(1, [WriteRequest(H, 40, (7,)), WriteRequest(C, 1, (1,))])
    assert await sim.get_words(H, 40) == (7,)
    assert await sim.get_words(C, 1) == (1,)
    with pytest.raises(DeviceError) as refused:
        await driver.write(1, [WriteRequest(H, 40, (8,), single=True)])
    assert refused.value.code == 1
    assert await sim.get_words(H, 40) == (7,)


async def test_read_only_tables_and_bad_requests_are_rejected(driver: ModbusTcpDriver) -> None:
    """Writes to input or discrete tables, or a 'single' write of several values, are programming errors."""
    with pytest.raises(ValueError, match="read-only"):
        await driver.write(1, [WriteRequest(IR, 0, (1,))])
    with pytest.raises(ValueError, match="one value"):
        await driver.write(1, [WriteRequest(H, 0, (1, 2), single=True)])


# -- failures ----------------------------------------------------------------------------------------------


async def test_exception_response_is_device_error_and_link_stays_up(
    sim: SimServer, driver: ModbusTcpDriver
) -> None:
    """An exception response raises DeviceError with its code; the same connection serves the next request."""
    sim.exception_code = 2
    with pytest.raises(DeviceError) as caught:
        await read_words(driver, H, 0, 2)
    assert caught.value.code == 2
    assert "illegal data address" in str(caught.value)
    assert driver.connected
    sim.exception_code = None
    await sim.set_words(H, 0, (5, 6))
    assert await read_words(driver, H, 0, 2) == [5, 6]


async def test_address_outside_the_device_is_device_error(driver: ModbusTcpDriver) -> None:
    """Reading past the simulated table is answered with ILLEGAL ADDRESS (code 2)."""
    with pytest.raises(DeviceError) as caught:
        await read_words(driver, H, 250, 10)
    assert caught.value.code == 2


async def test_slow_server_times_out_and_the_late_reply_is_never_taken(
    sim: SimServer, driver: ModbusTcpDriver
) -> None:
    """A late answer raises DeviceTimeout in time; the connection stays, the late reply is dropped and
    counted by its transaction id, and the next request gets its own data."""
    await sim.set_words(H, 0, (111, 111))
    await sim.set_words(H, 100, (222, 222))
    sim.reply_delay = 1.4 * TIMEOUT  # replies held, each with its own transaction id
    started = time.monotonic()
    with pytest.raises(DeviceTimeout):
        await read_words(driver, H, 0, 2)
    assert TIMEOUT <= time.monotonic() - started < TIMEOUT + 0.2
    assert driver.connected
    # The next request is still waiting when the late reply comes out (at 1.4 x TIMEOUT).
    sim.reply_delay = 0.8 * TIMEOUT
    assert await read_words(driver, H, 100, 2) == [222, 222]
    assert driver.stats.late_replies == 1
    sim.reply_delay = 0.0
    assert await read_words(driver, H, 100, 2) == [222, 222]
    assert driver.connected and driver.stats.timeouts == {1: 1} and driver.stats.responses == 2


async def test_per_request_timeout_overrides_the_bus_timeout(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """`timeout=` on a call wins over the bus's: a device slower than the bus timeout can be given longer."""
    sim.delay = 1.5 * TIMEOUT
    image = await driver.read(1, [ReadRequest(H, 0, 1)], timeout=4 * TIMEOUT)
    assert image == {(H, 0): 0}
    with pytest.raises(DeviceTimeout):
        await driver.read(1, [ReadRequest(H, 0, 1)], timeout=TIMEOUT / 2)


async def test_server_stopped_is_transport_error_then_reconnects(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """A killed server: TransportError (not a timeout), `connected` False, refused connects; back after restart."""
    await sim.set_words(H, 0, (42,))
    await sim.stop()
    started = time.monotonic()
    with pytest.raises(TransportError) as caught:
        await read_words(driver, H, 0, 1)
    assert not isinstance(caught.value, DeviceTimeout)
    assert time.monotonic() - started < TIMEOUT
    assert not driver.connected
    with pytest.raises(TransportError, match="not connected"):
        await read_words(driver, H, 0, 1)
    with pytest.raises(TransportError, match="refused"):
        await driver.connect()
    await sim.start()
    await driver.connect()
    assert driver.connected
    assert await read_words(driver, H, 0, 1) == [42]  # same port, tables kept


async def test_connection_lost_mid_request_fails_at_once(sim: SimServer) -> None:
    """A server that goes away while a request waits fails the request now, not at its timeout."""
    driver = ModbusTcpDriver(bus_for(sim, timeout=5.0))
    await driver.connect()
    sim.delay = 5.0
    request = asyncio.create_task(read_words(driver, H, 0, 1))
    await until(lambda: sim.requests == 1)  # the request has reached the server
    started = time.monotonic()
    await sim.stop()
    with pytest.raises(TransportError, match="lost"):
        await request
    assert time.monotonic() - started < 1.0
    assert not driver.connected
    await driver.close()


async def test_half_open_connection_times_out(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """A peer that keeps the TCP connection but never answers gives DeviceTimeout each time; the connection
    stays (the replies held come out late when it answers again, and are dropped as late)."""
    sim.set_half_open(True)
    for _ in range(2):
        with pytest.raises(DeviceTimeout):
            await read_words(driver, H, 0, 1)
        assert driver.connected
    sim.set_half_open(False)
    await sim.set_words(H, 0, (9,))
    assert await read_words(driver, H, 0, 1) == [9]


async def test_connect_to_nothing_is_transport_error(sim: SimServer) -> None:
    """No listener: connect raises TransportError, and a request before any connect does too."""
    bus = bus_for(sim)
    await sim.stop()
    driver = ModbusTcpDriver(bus)
    with pytest.raises(TransportError):
        await read_words(driver, H, 0, 1)
    with pytest.raises(TransportError):
        await driver.connect()
    assert not driver.connected


async def test_concurrent_callers_are_serialized(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """Requests from several tasks go one at a time and each gets its own answer."""
    for unit in (1, 2):
        await sim.set_words(H, 0, tuple(range(unit * 100, unit * 100 + 50)), unit=unit)
    sim.delay = 0.02
    started = time.monotonic()
    jobs = [read_words(driver, H, a, 3, unit=1 + a % 2) for a in range(10)]
    results = await asyncio.gather(*jobs)
    for a, got in enumerate(results):
        base = (1 + a % 2) * 100
        assert got == [base + a, base + a + 1, base + a + 2]
    assert time.monotonic() - started >= 10 * 0.02  # never two on the wire at once


async def test_close_fails_a_request_in_flight(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """close() while a request waits ends it with TransportError right away."""
    sim.delay = 5.0
    request = asyncio.create_task(read_words(driver, H, 0, 1))
    await until(lambda: sim.requests == 1)
    await driver.close()
    with pytest.raises(TransportError):
        await request
    assert not driver.connected


async def test_cancelled_caller_spoils_no_later_request(sim: SimServer, driver: ModbusTcpDriver) -> None:
    """A caller cancelled mid-request leaves no reply behind for the next caller to pick up."""
    await sim.set_words(H, 0, (1,))
    await sim.set_words(H, 10, (2,))
    sim.delay = 0.1
    request = asyncio.create_task(read_words(driver, H, 0, 1))
    await until(lambda: sim.requests == 1)
    request.cancel()
    with pytest.raises(asyncio.CancelledError):
        await request
    sim.delay = 0.0
    assert await read_words(driver, H, 10, 1) == [2]
    await until(lambda: sim.answered == 2)  # the cancelled request's reply has gone out by now
    assert await read_words(driver, H, 10, 1) == [2]


# -- registry ----------------------------------------------------------------------------------------------


def test_registry_creates_the_builtin_driver_unconnected() -> None:
    """`create(bus)` looks up the bus kind and returns a driver that has not done any IO yet."""
    bus = ModbusTcpBus("plc", "127.0.0.1", 1502)
    driver = drivers.create(bus)
    assert isinstance(driver, ModbusTcpDriver)
    assert not driver.connected
    assert "modbus_tcp" in drivers.kinds()


def test_registry_unknown_kind() -> None:
    """A bus of a kind nobody provides raises LookupError naming the kinds that exist."""
    with pytest.raises(LookupError, match="modbus_tcp"):
        drivers.create(SimpleNamespace(kind="no_such_bus", name="x"))  # type: ignore[arg-type]


def test_registry_entry_points_extend_the_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A distribution with a `gatewayd.kinds` entry point adds a kind, its module imported only when asked for
    (tests/test_plugin_kind.py installs a whole plugin package with pip and runs the daemon on it)."""
    (tmp_path / "fake_gw_driver.py").write_text(
        "from gatewayd.protocols import BusKind\n"
        "KIND = BusKind('fake_bus', 'fake_gw_driver:parse', 'fake_gw_driver:FakeBus')\n"
        "class FakeBus:\n    def __init__(self, bus):\n        self.bus = bus\n"
    )
    dist = tmp_path / "fake_gw_driver-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-gw-driver\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[gatewayd.kinds]\nfake_bus = fake_gw_driver:KIND\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "fake_gw_driver", raising=False)
    assert "fake_bus" in drivers.kinds()
    assert "fake_gw_driver" not in sys.modules
    bus = SimpleNamespace(kind="fake_bus", name="f")
    made = drivers.create_sample_bus(bus)  # type: ignore[arg-type]
    assert type(made).__name__ == "FakeBus" and made.bus is bus  # type: ignore[attr-defined]
    with pytest.raises(LookupError, match="no register driver"):
        drivers.create(bus)  # type: ignore[arg-type]


# -- backoff -----------------------------------------------------------------------------------------------


def test_backoff_grows_to_the_cap_with_jitter_and_resets() -> None:
    """Delays stay within [min, min * 2**n] capped at max, vary, and start over after reset()."""
    backoff = Backoff(0.1, 2.0, random.Random(1))
    delays = [backoff.next_delay() for _ in range(12)]
    for n, delay in enumerate(delays):
        assert 0.1 <= delay <= min(2.0, 0.1 * 2**n)
    assert delays[0] == 0.1
    assert max(delays[6:]) > 1.0 and len(set(delays[6:])) > 1  # at the cap, and jittered
    assert backoff.attempts == 12
    backoff.reset()
    assert backoff.next_delay() == 0.1


def test_backoff_is_reproducible_with_a_seed_and_checks_bounds() -> None:
    """The same seed gives the same delays; min must be positive and not above max."""
    first = Backoff(0.5, 30.0, random.Random(7))
    second = Backoff(0.5, 30.0, random.Random(7))
    assert [first.next_delay() for _ in range(20)] == [second.next_delay() for _ in range(20)]
    for _ in range(2000):  # no overflow however long a link stays down
        assert first.next_delay() <= 30.0
    with pytest.raises(ValueError):
        Backoff(0.0, 1.0)
    with pytest.raises(ValueError):
        Backoff(2.0, 1.0)
