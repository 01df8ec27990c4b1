"""The Modbus RTU driver over pseudo-terminals: against our RTU slave (faults, pacing, a vanishing port) and
against pymodbus's own serial server (behind a pty cable)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gatewayd import drivers
from gatewayd.codecs.modbus import WriteRequest, decode, plan_reads
from gatewayd.drivers.modbus_rtu import ModbusRtuDriver
from gatewayd.errors import DeviceError, DeviceTimeout, FrameError, TransportError
from gatewayd.model import Encoding, Field, ModbusRtuBus, Parity, Prim, Register, Rs485, Scalar, String, Table
from tests.drivers_common import read_words as words
from tests.drivers_common import until
from tools.sim.rtu import RtuSlave
from tools.sim.rtu_pymodbus import PymodbusRtuServer

pytestmark = pytest.mark.timeout(20)

H, IR, C, D = Table.HOLDING, Table.INPUT, Table.COIL, Table.DISCRETE
TIMEOUT = 0.1


def rtu_bus(tmp_path: Path, **changes: object) -> ModbusRtuBus:
    settings: dict[str, object] = {"device": str(tmp_path / "ttyRTU"), "baudrate": 115200, "parity": Parity.NONE,
                                   "timeout": TIMEOUT, "turnaround": 0.02}
    settings.update(changes)
    return ModbusRtuBus("rs485", **settings)  # type: ignore[arg-type]


@pytest.fixture
def bus(tmp_path: Path) -> ModbusRtuBus:
    return rtu_bus(tmp_path)


@pytest.fixture
async def sim(bus: ModbusRtuBus) -> AsyncIterator[RtuSlave]:
    async with RtuSlave(bus, units=(1, 2, 3), size=256) as slave:
        yield slave


@pytest.fixture
async def driver(bus: ModbusRtuBus, sim: RtuSlave) -> AsyncIterator[ModbusRtuDriver]:
    d = ModbusRtuDriver(bus)
    await d.connect()
    yield d
    await d.close()




FIELDS = [
    Field("part", Scalar(Prim.BOOL), source=Register(C, 0, Encoding.BIT)),
    Field("guard", Scalar(Prim.BOOL), source=Register(D, 3, Encoding.BIT)),
    Field("count", Scalar(Prim.UDINT), source=Register(IR, 4, Encoding.UINT32)),
    Field("speed", Scalar(Prim.REAL), source=Register(H, 10, Encoding.FLOAT32)),
    Field("label", String(16), source=Register(H, 30, Encoding.STRING, count=8)),
]


async def seed(server: RtuSlave | PymodbusRtuServer, unit: int, label: str) -> None:
    raws: tuple[int | float | str | bool, ...] = (True, True, 70000 + unit, 1.25 * unit, label)
    for f, raw in zip(FIELDS, raws, strict=True):
        assert f.source is not None
        await server.set(f.source, raw, unit=unit)


def expected(unit: int, label: str) -> dict[str, object]:
    return {"part": True, "guard": True, "count": 70000 + unit, "speed": 1.25 * unit, "label": label}


# -- reads and writes, several units on one line ---------------------------------------------------------------


async def test_reads_all_four_tables_of_several_units(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """One plan reads coils, discrete inputs, input and holding registers of each unit on the line."""
    for unit in (1, 2):
        await seed(sim, unit, f"UNIT-{unit}")
    plan = plan_reads(FIELDS, max_gap=8)
    for unit in (1, 2):
        image = await driver.read(unit, plan)
        assert {f.name: decode(f, image) for f in FIELDS} == expected(unit, f"UNIT-{unit}")
    assert driver.stats.transactions == 2 * len(plan)
    assert driver.stats.busy > 0


async def test_writes_coils_and_registers_single_and_multiple(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """FC5, FC15, FC6 and FC16 reach the right unit's tables; the other unit is untouched."""
    await driver.write(2, [
        WriteRequest(C, 3, (1,), single=True),
        WriteRequest(C, 8, (1, 0, 1, 1, 0, 0, 0, 0, 1)),
        WriteRequest(H, 5, (0xBEEF,), single=True),
        WriteRequest(H, 100, tuple(range(1, 124))),
    ])
    assert await sim.get_words(C, 3, unit=2) == (1,)
    assert await sim.get_words(C, 8, 9, unit=2) == (1, 0, 1, 1, 0, 0, 0, 0, 1)
    assert await sim.get_words(H, 5, unit=2) == (0xBEEF,)
    assert await sim.get_words(H, 100, 123, unit=2) == tuple(range(1, 124))
    assert await sim.get_words(H, 100, 3, unit=1) == (0, 0, 0)
    assert await words(driver, C, 8, 9, unit=2) == [1, 0, 1, 1, 0, 0, 0, 0, 1]
    with pytest.raises(ValueError, match="read-only"):
        await driver.write(2, [WriteRequest(IR, 0, (1,))])


async def test_the_largest_reads_cross_the_line(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """125 registers (a 255-byte reply) and 256 coils arrive whole."""
    await sim.set_words(H, 0, list(range(1000, 1125)))
    await sim.set_words(C, 0, [i % 3 == 0 for i in range(256)])
    assert await words(driver, H, 0, 125) == list(range(1000, 1125))
    assert await words(driver, C, 0, 256) == [int(i % 3 == 0) for i in range(256)]


async def test_concurrent_callers_are_serialized(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """Requests of several tasks for several units share the line one at a time, each getting its own answer."""
    for unit in (1, 2, 3):
        await sim.set_words(H, 0, [unit * 100 + i for i in range(10)], unit=unit)
    results = await asyncio.gather(*(words(driver, H, 0, 10, unit=u) for u in (1, 2, 3, 1, 2, 3)))
    assert results == [[u * 100 + i for i in range(10)] for u in (1, 2, 3, 1, 2, 3)]


async def test_inter_frame_silence_is_kept(bus: ModbusRtuBus, sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """No request starts sooner than the bus's frame gap after the end of the previous reply."""
    sim.record = True
    for _ in range(20):
        await words(driver, H, 0, 4)
    gaps = [b[0] - a[1] for a, b in zip(sim.timeline, sim.timeline[1:], strict=False)]
    assert len(gaps) == 19
    assert min(gaps) >= bus.frame_gap


# -- faults: mute units, exceptions, corruption, garbage ---------------------------------------------------------


async def test_a_mute_unit_times_out_alone(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """A unit that never answers costs one timeout per request; the port stays open and the others answer."""
    await sim.set_words(H, 0, [7, 8], unit=2)
    sim.mute_units.add(3)
    start = time.monotonic()
    with pytest.raises(DeviceTimeout, match="unit 3 did not answer") as caught:
        await words(driver, H, 0, 2, unit=3)
    elapsed = time.monotonic() - start
    assert not isinstance(caught.value, FrameError)
    assert TIMEOUT <= elapsed < 2 * TIMEOUT  # one timeout, not two
    assert driver.connected
    assert await words(driver, H, 0, 2, unit=2) == [7, 8]
    assert driver.stats.timeouts == {3: 1}


async def test_exception_replies_raise_device_error_with_the_code(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """An exception reply is DeviceError(code) for that unit only; an address beyond the table is code 2."""
    sim.exception_codes[2] = 4
    with pytest.raises(DeviceError, match=r"exception 4 \(server device failure\)") as caught:
        await words(driver, H, 0, 1, unit=2)
    assert caught.value.code == 4
    with pytest.raises(DeviceError) as beyond:
        await words(driver, H, 250, 10, unit=1)
    assert beyond.value.code == 2
    assert await words(driver, H, 0, 1, unit=1) == [0]
    assert driver.stats.exceptions == {2: 1, 1: 1}
    assert driver.connected


async def test_a_corrupt_reply_fails_fast_and_is_counted(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """A reply with a flipped bit is a FrameError (a DeviceTimeout), well before the timeout; the next works."""
    await sim.set_words(H, 0, [42])
    sim.corrupt_next(1)
    start = time.monotonic()
    with pytest.raises(FrameError, match="CRC"):
        await words(driver, H, 0, 1)
    assert time.monotonic() - start < TIMEOUT
    assert await words(driver, H, 0, 1) == [42]
    assert driver.stats.crc_errors == 1
    assert driver.stats.timeouts == {}
    assert driver.connected


async def test_random_corruption_is_survived(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """With a third of the replies corrupted, every read either returns the right values or fails as a
    FrameError, and the driver counts exactly the corrupted ones."""
    await sim.set_words(H, 0, list(range(20)))
    sim.corrupt_ratio = 0.33
    good = bad = 0
    for _ in range(60):
        try:
            assert await words(driver, H, 0, 20) == list(range(20))
            good += 1
        except FrameError:
            bad += 1
    assert good and bad
    assert bad == sim.corrupted == driver.stats.crc_errors


async def test_garbage_between_and_before_frames_is_skipped(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """Noise on the line between transactions and in front of a reply is dropped and counted as junk."""
    await sim.set_words(H, 0, [1, 2, 3], unit=2)
    sim.inject(b"\x00\xff\x55\xaa\x02\x03")
    assert await words(driver, H, 0, 3, unit=2) == [1, 2, 3]
    assert driver.stats.junk_bytes == 6
    sim.junk_before_next = b"\x02\x03\xff\x00\x13"
    assert await words(driver, H, 0, 3, unit=2) == [1, 2, 3]
    assert driver.stats.junk_bytes >= 11
    assert driver.stats.frame_errors == 0


async def test_a_cancelled_request_keeps_the_line_quiet_until_its_deadline(bus: ModbusRtuBus, sim: RtuSlave,
                                                                          driver: ModbusRtuDriver) -> None:
    """After a caller gave up on a mute unit, the next request waits out the abandoned one's timeout."""
    sim.mute_units.add(3)
    task = asyncio.create_task(words(driver, H, 0, 1, unit=3))
    await until(lambda: sim.requests == 1)
    cancelled_at = time.monotonic()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert await words(driver, H, 0, 1, unit=1) == [0]
    assert time.monotonic() - cancelled_at >= TIMEOUT * 0.5


# -- broadcast ------------------------------------------------------------------------------------------------


async def test_broadcast_write_reaches_every_unit_unanswered(bus: ModbusRtuBus, sim: RtuSlave,
                                                             driver: ModbusRtuDriver) -> None:
    """A write to unit 0 returns without a reply, every unit applies it, and the line stays quiet for the
    turnaround before the next request."""
    sim.record = True
    start = time.monotonic()
    await driver.write(0, [WriteRequest(H, 9, (1234,), single=True), WriteRequest(C, 1, (1, 1))])
    assert time.monotonic() - start < TIMEOUT  # no reply was awaited
    assert await words(driver, H, 9, 1, unit=3) == [1234]
    assert time.monotonic() - start >= 2 * bus.turnaround
    for unit in (1, 2, 3):
        assert await sim.get_words(H, 9, unit=unit) == (1234,)
        assert await sim.get_words(C, 1, 2, unit=unit) == (1, 1)
    assert driver.stats.broadcasts == 2
    assert driver.stats.timeouts == {}
    with pytest.raises(ValueError, match="broadcast"):
        await words(driver, H, 0, 1, unit=0)


# -- the port disappearing and coming back ---------------------------------------------------------------------


async def test_the_port_vanishing_is_a_transport_error_and_it_reconnects(sim: RtuSlave, driver: ModbusRtuDriver
                                                                        ) -> None:
    """Closing the pty is noticed at once (even idle); requests and connect() then raise TransportError until
    the port is back at the same path, when connect() reopens it."""
    await sim.set_words(H, 0, [5])
    sim.unplug()
    await until(lambda: not driver.connected)
    with pytest.raises(TransportError, match="not connected") as caught:
        await words(driver, H, 0, 1)
    assert not isinstance(caught.value, DeviceTimeout)
    with pytest.raises(TransportError, match="cannot open the port"):
        await driver.connect()
    sim.plug()
    await driver.connect()
    assert driver.connected
    assert await words(driver, H, 0, 1) == [5]


async def test_the_port_vanishing_mid_request_fails_it_at_once(sim: RtuSlave, driver: ModbusRtuDriver) -> None:
    """A request waiting for a mute unit fails with TransportError as soon as the port goes, not at timeout."""
    sim.mute_units.add(1)
    driver_bus = driver.bus
    task = asyncio.create_task(words(driver, H, 0, 1))
    await until(lambda: sim.requests == 1)
    start = time.monotonic()
    sim.unplug()
    with pytest.raises(TransportError) as caught:
        await task
    assert not isinstance(caught.value, DeviceTimeout)
    assert time.monotonic() - start < driver_bus.timeout


async def test_connect_to_a_missing_port_fails_clearly(tmp_path: Path) -> None:
    """No device at the path: TransportError naming the port."""
    driver = ModbusRtuDriver(rtu_bus(tmp_path, device=str(tmp_path / "nothing")))
    with pytest.raises(TransportError, match="nothing"):
        await driver.connect()
    assert not driver.connected


# -- RS-485 direction control on a pty ---------------------------------------------------------------------


@pytest.mark.parametrize(("mode", "message"), [("ioctl", "TIOCSRS485"), ("rts", "RTS")])
async def test_rs485_modes_a_pty_cannot_do_fail_clearly(tmp_path: Path, sim: RtuSlave, mode: str, message: str
                                                        ) -> None:
    """A pty has neither the kernel RS-485 mode nor modem lines: connect() says so, leaves the port closed,
    and the same path still opens in mode auto."""
    bus = rtu_bus(tmp_path, rs485=Rs485(mode=mode))
    driver = ModbusRtuDriver(bus)
    with pytest.raises(TransportError, match=message):
        await driver.connect()
    assert not driver.connected
    await driver.close()
    async with ModbusRtuDriver(rtu_bus(tmp_path)) as auto:
        assert await words(auto, H, 0, 1) == [0]


# -- pacing ------------------------------------------------------------------------------------------------


async def test_the_paced_slave_runs_at_the_baud_rate(tmp_path: Path) -> None:
    """At 38400 baud 8E1 a 60-register read takes at least the wire time of both frames and the silences."""
    bus = rtu_bus(tmp_path, baudrate=38400, parity=Parity.EVEN)
    async with RtuSlave(bus, paced=True) as sim, ModbusRtuDriver(bus) as driver:
        await sim.set_words(H, 0, list(range(60)))
        start = time.monotonic()
        assert await words(driver, H, 0, 60) == list(range(60))
        wire = (8 + 125) * bus.char_time + bus.frame_gap
        assert time.monotonic() - start >= wire


# -- the driver registry ----------------------------------------------------------------------------------------


def test_registry_knows_the_rtu_family(tmp_path: Path) -> None:
    """`create(bus)` returns an unconnected ModbusRtuDriver for a modbus_rtu bus."""
    driver = drivers.create(rtu_bus(tmp_path))
    assert isinstance(driver, ModbusRtuDriver)
    assert not driver.connected
    assert {"modbus_rtu", "modbus_rtu_over_tcp", "modbus_udp"} <= set(drivers.kinds())


# -- against pymodbus's serial server -----------------------------------------------------------------------------


@pytest.fixture
async def pymodbus_sim(bus: ModbusRtuBus) -> AsyncIterator[PymodbusRtuServer]:
    async with PymodbusRtuServer(bus, units=(1, 2, 3), size=256) as server:
        yield server


async def test_pymodbus_server_all_tables_and_units(bus: ModbusRtuBus, pymodbus_sim: PymodbusRtuServer) -> None:
    """Against pymodbus's serial server: every table of two units read, coils and registers written."""
    for unit in (1, 2):
        await seed(pymodbus_sim, unit, f"PM-{unit}")
    plan = plan_reads(FIELDS, max_gap=8)
    async with ModbusRtuDriver(bus) as driver:
        for unit in (1, 2):
            image = await driver.read(unit, plan)
            assert {f.name: decode(f, image) for f in FIELDS} == expected(unit, f"PM-{unit}")
        await driver.write(2, [WriteRequest(C, 40, (1, 0, 1)), WriteRequest(C, 50, (1,), single=True),
                               WriteRequest(H, 60, (9, 8, 7)), WriteRequest(H, 70, (65535,), single=True)])
        await pymodbus_sim.settled()
        assert await pymodbus_sim.get_words(C, 40, 3, unit=2) == (1, 0, 1)
        assert await pymodbus_sim.get_words(C, 50, unit=2) == (1,)
        assert await pymodbus_sim.get_words(H, 60, 3, unit=2) == (9, 8, 7)
        assert await pymodbus_sim.get_words(H, 70, unit=2) == (65535,)
        assert await pymodbus_sim.get_words(H, 60, 3, unit=1) == (0, 0, 0)


async def test_pymodbus_server_faults(bus: ModbusRtuBus, pymodbus_sim: PymodbusRtuServer) -> None:
    """pymodbus's server: exception codes, a mute unit, a corrupted reply, broadcast, and a pulled cable."""
    await pymodbus_sim.set_words(H, 0, [11, 12], unit=1)
    async with ModbusRtuDriver(bus) as driver:
        pymodbus_sim.exception_code = 2
        with pytest.raises(DeviceError) as caught:
            await words(driver, H, 0, 2)
        assert caught.value.code == 2
        pymodbus_sim.exception_code = None

        pymodbus_sim.mute_units.add(3)
        with pytest.raises(DeviceTimeout):
            await words(driver, H, 0, 2, unit=3)
        assert await words(driver, H, 0, 2) == [11, 12]

        pymodbus_sim.cable.corrupt_next(1)
        with pytest.raises(FrameError):
            await words(driver, H, 0, 2)
        assert await words(driver, H, 0, 2) == [11, 12]
        assert driver.stats.crc_errors == 1

        await driver.write(0, [WriteRequest(H, 20, (77,), single=True)])
        assert await words(driver, H, 20, 1, unit=2) == [77]
        assert await pymodbus_sim.get_words(H, 20, unit=1) == (77,)

        pymodbus_sim.cable.unplug()
        await until(lambda: not driver.connected)
        pymodbus_sim.cable.plug()
        await driver.connect()
        assert await words(driver, H, 0, 2) == [11, 12]
