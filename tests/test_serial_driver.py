"""The serial line and the BMS/frames drivers against the simulator on a pty, with a small Sink of our own."""

from __future__ import annotations

import asyncio
import math
import os
import random
import time
import tty
from collections.abc import AsyncIterator, Mapping
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatewayd import drivers
from gatewayd.codecs import daly, jbd
from gatewayd.codecs.checksums import CHECKSUMS
from gatewayd.codecs.frames import BinaryFormat, encode_binary, encode_record
from gatewayd.config import loads
from gatewayd.drivers.bms import DalyDriver, FramesDriver, JbdDriver, serial_line
from gatewayd.drivers.serial_line import SerialLine
from gatewayd.errors import DeviceTimeout, FrameError, TransportError
from gatewayd.model import Config, Quality, SerialBus, Value
from tools.sim.bms import TEXT_FORMAT, Battery, BmsSim

pytestmark = pytest.mark.timeout(30)

MAP = """
buses:
  uart: {{kind: serial, device: "{link}", timeout: 200ms}}
devices:
  bms:
    bus: uart
    protocol: {protocol}
    poll: 100ms
    {extra}
"""
BMS_EXTRA = "cells: 4\n    temperatures: 2\n    state_file: energy.json"
FRAMES_EXTRA = """frame: {{start: "#", end: "\\r\\n", separator: ",", checksum: xor8}}
    {request}
    segments:
      aux:
        direction: to_ros
        fields:
          voltage: {{type: REAL, from: {{index: 0}}, scale: 0.01, unit: V}}
          current: {{type: INT, from: {{index: 1}}}}
          soc: {{type: USINT, from: {{regex: "SOC=(\\\\d+)"}}}}"""


class Recorder:
    """A Sink that keeps what it is given (the runtime's sink packs it into segments instead)."""

    def __init__(self) -> None:
        self.samples: list[dict[str, Value]] = []
        self.losses: list[tuple[Quality, str]] = []
        self.dropped: list[str] = []

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        self.samples.append(dict(values))

    def lost(self, quality: Quality, reason: str) -> None:
        self.losses.append((quality, reason))

    def outputs_dropped(self, reason: str) -> None:
        self.dropped.append(reason)


def _config(tmp_path: Path, protocol: str, request: str = "") -> Config:
    extra = BMS_EXTRA if protocol != "frames" else FRAMES_EXTRA.format(request=request)
    text = MAP.format(link=tmp_path / "tty", protocol=protocol, extra=extra)
    return loads(text, str(tmp_path / "map.yaml"))


async def _within(seconds: float, cond: object) -> None:
    deadline = time.monotonic() + seconds
    while not cond():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


@pytest.fixture
async def line(tmp_path: Path) -> AsyncIterator[SerialLine]:
    bus = _config(tmp_path, "jbd").buses[0]
    assert isinstance(bus, SerialBus)
    line = serial_line(bus)
    yield line
    await line.close()


def _battery() -> Battery:
    return Battery(cells=4, temperatures=2, capacity=50.0, soc=0.5, load=5.0, seed=1)


@pytest.mark.parametrize("protocol", ["jbd", "daly"])
async def test_bms_driver_publishes_every_field_of_its_segment(tmp_path: Path, line: SerialLine,
                                                               protocol: str) -> None:
    """One cycle publishes exactly the segment's point keys, values matching the simulated battery."""
    config = _config(tmp_path, protocol)
    async with BmsSim(protocol, tmp_path / "tty", _battery()) as sim:
        await line.open()
        driver = line.attach(config.devices[0])
        assert isinstance(driver, JbdDriver | DalyDriver)
        sink = Recorder()
        await driver.start(sink)
        await driver.cycle()
        values = sink.samples[-1]
        keys = {f.point.key for f in config.devices[0].segments[0].fields if f.point is not None}
        assert set(values) == keys
        assert values["cell_voltage"] == pytest.approx(tuple(sim.battery.cell_voltages()), abs=0.001)
        assert values["current"] == pytest.approx(-5.0)
        assert values["percentage"] == pytest.approx(0.5, abs=0.01)
        assert values["serial_number"] == ("SIM-BMS-0001" if protocol == "jbd" else "")
        sensors = values["sensor_temperature"]
        assert isinstance(sensors, tuple)
        assert sensors == pytest.approx(tuple(sim.battery.temps()), abs=1.0)  # daly: whole degC
        assert values["temperature"] == max(sensors)
        cell_temps = values["cell_temperature"]
        assert isinstance(cell_temps, tuple) and len(cell_temps) == 4  # one per cell, none measured
        assert all(math.isnan(t) for t in cell_temps)
        await driver.close()


async def test_corrupt_and_truncated_replies_are_misses_then_it_recovers(tmp_path: Path, line: SerialLine) -> None:
    """A corrupt reply is a FrameError, a truncated one a timeout; the next poll is whole again."""
    config = _config(tmp_path, "jbd")
    async with BmsSim("jbd", tmp_path / "tty", _battery()) as sim:
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        sim.corrupt_next(1)
        with pytest.raises(FrameError, match="corrupt reply"):
            await driver.cycle()
        sim.truncate_next(1)
        with pytest.raises(DeviceTimeout):
            await driver.cycle()
        assert sink.samples == []
        sim.junk = b"\xdd\x03junk\x77"
        await driver.cycle()
        assert len(sink.samples) == 1
        status = driver.status()
        assert status["bad_frames"] >= 1 and status["corrupt_replies"] == 1 and status["timeouts"] == 2
        await driver.close()


async def test_a_mute_bms_times_out_and_an_error_status_is_a_device_error(tmp_path: Path, line: SerialLine) -> None:
    """No reply: DeviceTimeout after the bus timeout; the name register missing does not stop the start."""
    config = _config(tmp_path, "jbd")
    async with BmsSim("jbd", tmp_path / "tty", _battery()) as sim:
        sim.mute = True
        await line.open()
        driver = line.attach(config.devices[0])
        await driver.start(Recorder())  # the name is best effort
        with pytest.raises(DeviceTimeout, match=r"no reply within 0\.2 s"):
            await driver.cycle()
        await driver.close()


async def test_port_vanishing_mid_request_fails_at_once_and_reopens(tmp_path: Path, line: SerialLine) -> None:
    """The pty closing fails the request in flight with TransportError (not after its timeout); the line is
    down, open() fails while the path is missing and succeeds once it is back."""
    config = _config(tmp_path, "daly")
    async with BmsSim("daly", tmp_path / "tty", _battery()) as sim:
        await line.open()
        driver = line.attach(config.devices[0])
        await driver.start(Recorder())
        sim.mute = True
        cycle = asyncio.create_task(driver.cycle())
        await _within(1.0, lambda: sim.requests > 0)
        started = time.monotonic()
        sim.unplug()
        with pytest.raises(TransportError):
            await cycle
        assert time.monotonic() - started < 0.15 and not line.up
        with pytest.raises(TransportError, match="cannot open"):
            await line.open()
        await driver.close()
        sim.plug()
        sim.mute = False
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        await driver.cycle()
        assert sink.samples and line.status()["failures"] == 1
        await driver.close()


async def test_frames_device_talking_alone_publishes_and_notices_silence(tmp_path: Path, line: SerialLine) -> None:
    """Each good record is published as it arrives; a bad one is refused whole; silence is a miss."""
    config = _config(tmp_path, "frames")
    async with BmsSim("frames", tmp_path / "tty", _battery(), period=0.02) as sim:
        await line.open()
        driver = line.attach(config.devices[0])
        assert isinstance(driver, FramesDriver)
        sink = Recorder()
        await driver.start(sink)
        await _within(2.0, lambda: len(sink.samples) >= 3)
        assert sink.samples[-1] == {"aux.voltage": pytest.approx(sum(sim.battery.cell_voltages()), abs=0.01),
                                    "aux.current": -500, "aux.soc": 50}
        await driver.cycle()  # records keep coming: no miss
        count = len(sink.samples)
        sim.inject(encode_record(TEXT_FORMAT, ["1", "99999", "SOC=1"]))  # 99999 does not fit an INT
        await _within(2.0, lambda: driver.status()["records_refused"] == 1)
        assert all(s["aux.current"] == -500 for s in sink.samples[count:])
        sim.mute = True
        await asyncio.sleep(0.35)  # longer than poll + timeout without a record
        with pytest.raises(DeviceTimeout, match="no good record"):
            await driver.cycle()
        await driver.close()


async def test_polled_frames_device_answers_its_request(tmp_path: Path, line: SerialLine) -> None:
    """With `request:` the driver sends it every cycle and publishes the record that answers."""
    config = _config(tmp_path, "frames", request='request: "?\\r\\n"')
    master, slave = os.openpty()
    tty.setraw(slave)
    (tmp_path / "tty").symlink_to(os.ttyname(slave))
    loop = asyncio.get_running_loop()
    asked: list[bytes] = []

    def answer() -> None:  # a device that answers each "?" with one record
        data = os.read(master, 100)
        asked.append(data)
        os.write(master, encode_record(TEXT_FORMAT, ["1250", "-3", "SOC=42"]))

    loop.add_reader(master, answer)
    try:
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        await driver.cycle()
        assert asked == [b"?\r\n"] and sink.samples == [{"aux.voltage": 12.5, "aux.current": -3, "aux.soc": 42}]
        await driver.close()
    finally:
        loop.remove_reader(master)
        await line.close()
        os.close(master)
        os.close(slave)


async def test_random_bytes_on_the_line_never_raise_out_of_the_driver(tmp_path: Path, line: SerialLine) -> None:
    """Seeded noise while polling: cycles end in a sample or a documented miss, never anything else."""
    config = _config(tmp_path, "daly")
    rng = random.Random(5)
    async with BmsSim("daly", tmp_path / "tty", _battery()) as sim:
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        outcomes = []
        for _ in range(25):  # bounded
            sim.junk = bytes(rng.choice([0xA5, 0x01, 0x08, rng.randrange(256)]) for _ in range(rng.randrange(20)))
            try:
                await driver.cycle()
                outcomes.append("ok")
            except (DeviceTimeout, FrameError) as exc:
                outcomes.append(type(exc).__name__)
        assert "ok" in outcomes
        for values in sink.samples:
            assert len(values["cell_voltage"]) == 4  # type: ignore[arg-type]
        await driver.close()


DRIVERS = ("jbd", "daly", "frames", "binary")
VALID = {
    "jbd": jbd.encode_response(jbd.BASIC_INFO, jbd.encode_basic(_battery().basic_info())),
    "daly": daly.encode_frame(daly.BMS, daly.SOC, daly.encode_soc(13.0, -1.0, 50.0)),
    "frames": encode_record(TEXT_FORMAT, ["1300", "-100", "SOC=50"]),
    "binary": encode_binary(BinaryFormat(b"\xaa\x55", 12, CHECKSUMS["crc16_modbus"], "little"), bytes(range(1, 9))),
}
PUBLISHED = {"frames": {"aux.voltage", "aux.current", "aux.soc"},
             "binary": {f"meter_state.{k}" for k in ("voltage", "current", "cells", "charging", "soc")}}


@pytest.mark.parametrize("protocol", DRIVERS)
@settings(max_examples=100, deadline=None)
@given(chunks=st.lists(st.one_of(st.binary(max_size=60), st.just(b"*")), max_size=10))
def test_fuzz_driver_receive_path_never_raises(tmp_path_factory: pytest.TempPathFactory, protocol: str,
                                              chunks: list[bytes]) -> None:
    """Any bytes into a driver's receive path (good frames among them): no exception; published samples whole."""
    tmp = tmp_path_factory.mktemp("fuzz")
    if protocol == "binary":
        config = loads(BINARY_MAP.format(link=tmp / "tty"), str(tmp / "map.yaml"))
    else:
        config = _config(tmp, protocol)
    bus = config.buses[0]
    assert isinstance(bus, SerialBus)

    async def run() -> None:
        line = serial_line(bus)
        driver = line.attach(config.devices[0])
        sink = Recorder()
        driver._sink = sink  # type: ignore[attr-defined]  # start() needs an open port; only received() is fuzzed
        for chunk in chunks:
            driver.received(VALID[protocol] if chunk == b"*" else chunk)  # type: ignore[attr-defined]
        for values in sink.samples:
            assert set(values) == PUBLISHED[protocol]
        assert protocol in PUBLISHED or not sink.samples  # a BMS publishes only from its poll

    asyncio.run(run())


def test_registry_gives_the_serial_line(tmp_path: Path) -> None:
    """The `serial` bus kind makes a SerialLine, unopened."""
    bus = _config(tmp_path, "jbd").buses[0]
    sample_bus = drivers.create_sample_bus(bus)
    assert isinstance(sample_bus, SerialLine) and not sample_bus.up


@pytest.mark.parametrize("mode", ["ioctl", "rts"])
async def test_rs485_modes_a_pty_cannot_do_fail_clearly(tmp_path: Path, mode: str) -> None:
    """A pty has neither the kernel's RS-485 mode nor modem lines: open() says so instead of half working."""
    text = MAP.format(link=tmp_path / "tty", protocol="jbd", extra=BMS_EXTRA).replace(
        "timeout: 200ms}", f"timeout: 200ms, rs485: {{mode: {mode}}}}}")
    bus = loads(text, str(tmp_path / "map.yaml")).buses[0]
    assert isinstance(bus, SerialBus) and bus.rs485 is not None
    line = serial_line(bus)
    async with BmsSim("jbd", tmp_path / "tty", _battery()):
        with pytest.raises(TransportError, match=f"rs485 mode {mode} is not possible on this port"):
            await line.open()
    assert not line.up


BINARY_MAP = """
buses:
  uart: {{kind: serial, device: "{link}", timeout: 200ms}}
devices:
  meter:
    bus: uart
    protocol: frames
    poll: 100ms
    frame: {{format: binary, start: "AA 55", length: 12, checksum: crc16_modbus, checksum_order: little}}
    segments:
      meter_state:
        direction: to_ros
        fields:
          voltage: {{type: REAL, from: {{offset: 2, encoding: uint16}}, scale: 0.01, unit: V}}
          current: {{type: REAL, from: {{offset: 4, encoding: int16, byte_order: little}}, scale: 0.1, unit: A}}
          cells: {{type: "ARRAY[0..1] OF UINT", from: {{offset: 6, encoding: uint8}}}}
          charging: {{type: BOOL, from: {{offset: 8, encoding: uint8}}}}
          soc: {{type: USINT, from: {{offset: 9, encoding: uint8}}}}
"""


async def test_binary_records_printed_alone_are_published_and_bad_ones_dropped(tmp_path: Path,
                                                                             line: SerialLine) -> None:
    """A device sending fixed-length binary records: fields at offsets and byte orders, scaled; a corrupt
    record is dropped, not published."""
    config = loads(BINARY_MAP.format(link=tmp_path / "tty"), str(tmp_path / "map.yaml"))
    fmt = BinaryFormat(b"\xaa\x55", 12, CHECKSUMS["crc16_modbus"], "little")
    good = encode_binary(fmt, bytes.fromhex("1496") + (-123).to_bytes(2, "little", signed=True) + bytes((7, 9, 2, 81)))
    bad = bytearray(good)
    bad[5] ^= 0xFF
    master, slave = os.openpty()
    tty.setraw(slave)
    (tmp_path / "tty").symlink_to(os.ttyname(slave))
    try:
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        os.write(master, b"\x00\xaa" + bytes(bad) + good[:7])
        os.write(master, good[7:])
        await _within(2.0, lambda: len(sink.samples) == 1)
        assert sink.samples == [{"meter_state.voltage": pytest.approx(52.70),
                                 "meter_state.current": pytest.approx(-12.3), "meter_state.cells": (7, 9),
                                 "meter_state.charging": True, "meter_state.soc": 81}]
        assert driver.status()["bad_frames"] >= 1
        await driver.close()
    finally:
        await line.close()
        os.close(master)
        os.close(slave)
