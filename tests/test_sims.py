"""The device simulators: the conveyor's ramp and packing handshake, the HC10's motion, `python -m tools.sim`."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from gatewayd.codecs.modbus import ReadRequest, WriteRequest, decode, pack_raw, unpack_raw
from gatewayd.drivers.modbus_tcp import ModbusTcpDriver
from gatewayd.model import Array, Encoding, Field, ModbusTcpBus, Prim, Register, Scalar, String, Table
from tools.sim import conveyor, hc10
from tools.sim.__main__ import _endpoints, _parse
from tools.sim.conveyor import ConveyorModel, ConveyorSim
from tools.sim.hc10 import Hc10Sim

pytestmark = pytest.mark.timeout(30)

REPO = Path(__file__).resolve().parent.parent
H, IR, C = Table.HOLDING, Table.INPUT, Table.COIL


async def connect(port: int) -> ModbusTcpDriver:
    driver = ModbusTcpDriver(ModbusTcpBus("sim", "127.0.0.1", port, timeout=1.0))
    await driver.connect()
    return driver


async def read(driver: ModbusTcpDriver, register: Register) -> int | float | str | bool:
    count = register.count if register.encoding is Encoding.STRING else register.encoding.words
    image = await driver.read(1, [ReadRequest(register.table, register.address, count)])
    return unpack_raw(register, [image[(register.table, register.address + i)] for i in range(count)])


async def write(driver: ModbusTcpDriver, register: Register, raw: int | float | bool) -> None:
    await driver.write(1, [WriteRequest(register.table, register.address, pack_raw(register, raw))])


@pytest.fixture
async def belt() -> AsyncIterator[tuple[ConveyorSim, ModbusTcpDriver]]:
    async with ConveyorSim(tick=None, seed=3) as sim:
        driver = await connect(sim.port)
        yield sim, driver
        await driver.close()


@pytest.fixture
async def arm() -> AsyncIterator[tuple[Hc10Sim, ModbusTcpDriver]]:
    async with Hc10Sim(tick=None) as sim:
        driver = await connect(sim.port)
        yield sim, driver
        await driver.close()


# -- conveyor ----------------------------------------------------------------------------------------------


async def test_conveyor_map_as_the_demo_reads_it(belt: tuple[ConveyorSim, ModbusTcpDriver]) -> None:
    """At power-up: label, temperature near ambient through scale/offset, belt stopped, safety inputs closed."""
    _, driver = belt
    assert await read(driver, conveyor.LABEL) == "CONVEYOR-01"
    temperature = Field("t", Scalar(Prim.LREAL), source=conveyor.TEMPERATURE, scale=0.1, offset=-40)
    image = await driver.read(1, [ReadRequest(H, 20, 1)])
    assert decode(temperature, image) == pytest.approx(25.0, abs=0.2)
    assert await read(driver, conveyor.BELT_SPEED) == 0.0
    assert await read(driver, conveyor.ESTOP_OK) is True and await read(driver, conveyor.GUARD_CLOSED) is True
    label = Field("label", String(16), source=conveyor.LABEL)
    assert decode(label, await driver.read(1, [ReadRequest(H, 30, 8)])) == "CONVEYOR-01"


async def test_conveyor_speed_ramps_to_the_setpoint(belt: tuple[ConveyorSim, ModbusTcpDriver]) -> None:
    """The belt follows a written setpoint at the ramp rate (0.5 m/s^2) and the PLC limits it to 2.5 m/s."""
    sim, driver = belt
    await write(driver, conveyor.SPEED_SETPOINT, 1.0)
    for _ in range(10):
        await sim.advance(0.1)
    assert await read(driver, conveyor.BELT_SPEED) == pytest.approx(0.5)
    assert await read(driver, conveyor.BELT_RUNNING) is True
    for _ in range(20):
        await sim.advance(0.1)
    assert await read(driver, conveyor.BELT_SPEED) == pytest.approx(1.0)
    await write(driver, conveyor.SPEED_SETPOINT, 9.0)
    for _ in range(60):
        await sim.advance(0.1)
    assert await read(driver, conveyor.BELT_SPEED) == pytest.approx(2.5)


async def test_conveyor_packing_handshake(belt: tuple[ConveyorSim, ModbusTcpDriver]) -> None:
    """A part reaches the station; a 0->1 pulse of packing_done clears part_present and counts it, once."""
    sim, driver = belt
    await write(driver, conveyor.SPEED_SETPOINT, 2.0)
    for _ in range(400):
        await sim.advance(0.05)
        if await read(driver, conveyor.PART_PRESENT):
            break
    assert await read(driver, conveyor.PART_PRESENT) is True
    assert await read(driver, conveyor.PARTS_COUNT) == 0

    sim.model.parts[1:] = []  # keep the station free after the handshake (no queued part behind)
    await write(driver, conveyor.PACKING_DONE, True)
    await sim.settled()
    assert await read(driver, conveyor.PART_PRESENT) is False
    assert await read(driver, conveyor.PARTS_COUNT) == 1

    await write(driver, conveyor.PACKING_DONE, True)  # no edge: nothing happens
    await write(driver, conveyor.PACKING_DONE, False)
    await write(driver, conveyor.PACKING_DONE, True)  # an edge, but no part waits
    await sim.settled()
    assert await read(driver, conveyor.PARTS_COUNT) == 1


def test_conveyor_model_is_deterministic_per_seed() -> None:
    """Same seed and steps give the same run; another seed gives another."""

    def run(seed: int) -> tuple[float, list[float], float]:
        model = ConveyorModel(seed=seed, setpoint=1.5)
        for _ in range(600):
            model.step(0.05)
        return model.speed, list(model.parts), model.temperature

    assert run(5) == run(5)
    assert run(5) != run(6)


async def test_conveyor_ticks_by_itself() -> None:
    """With a tick period the PLC cycles on its own: the heartbeat counts up."""
    async with ConveyorSim(tick=0.01) as sim:
        driver = await connect(sim.port)
        first = await read(driver, conveyor.HEARTBEAT)
        for _ in range(500):
            if await read(driver, conveyor.HEARTBEAT) != first:
                break
            await asyncio.sleep(0.01)
        assert await read(driver, conveyor.HEARTBEAT) != first
        await driver.close()


# -- HC10 --------------------------------------------------------------------------------------------------


async def command(driver: ModbusTcpDriver, **values: int) -> None:
    registers = {
        "servo_on": hc10.SERVO_ON,
        "start_job": hc10.START_JOB,
        "job_number": hc10.JOB_NUMBER,
        "speed_override": hc10.SPEED_OVERRIDE,
        "alarm_reset": hc10.ALARM_RESET,
        "hold": hc10.HOLD,
    }
    for name, value in values.items():
        await write(driver, registers[name], value)


async def joints(driver: ModbusTcpDriver) -> tuple[float, ...]:
    field = Field("j", Array(Scalar(Prim.LREAL), 0, 5), source=hc10.JOINTS)
    value = decode(field, await driver.read(1, [ReadRequest(IR, 0, 12)]))
    assert isinstance(value, tuple)
    return tuple(float(v) for v in value if isinstance(v, float))


async def status_bit(driver: ModbusTcpDriver, bit: int) -> bool:
    value = await read(driver, Register(IR, hc10.STATUS.address, Encoding.BIT, bit=bit))
    assert isinstance(value, bool)
    return value


async def test_hc10_moves_to_the_target(arm: tuple[Hc10Sim, ModbusTcpDriver]) -> None:
    """Servo on, override, target and a start_job edge: the joints move together and arrive in position."""
    sim, driver = arm
    target = (0.5, -0.3, 0.2, 0.0, 1.0, -0.5)
    await driver.write(1, [WriteRequest(H, 110, sum((pack_raw(hc10.TARGET, q) for q in target), ()))])
    await command(driver, servo_on=1, speed_override=50, hold=0, job_number=0)
    await sim.advance(0.02)
    assert await status_bit(driver, hc10.SERVO_BIT)
    await command(driver, start_job=1)
    await sim.settled()
    await sim.advance(0.1)
    assert await status_bit(driver, hc10.RUNNING_BIT)
    halfway = await joints(driver)
    assert all(0 < abs(q) < abs(t) for q, t in zip(halfway, target, strict=True) if t)
    fractions = {round(q / t, 6) for q, t in zip(halfway, target, strict=True) if t}
    assert len(fractions) == 1  # joint-interpolated: every joint the same share of its way
    for _ in range(200):
        await sim.advance(0.02)
    assert await joints(driver) == pytest.approx(target, abs=1e-6)
    assert await status_bit(driver, hc10.IN_POSITION_BIT) and not await status_bit(driver, hc10.RUNNING_BIT)


async def test_hc10_override_zero_and_hold_stop_motion(arm: tuple[Hc10Sim, ModbusTcpDriver]) -> None:
    """Speed override 0 or hold keep the arm still (servos stay on); override back resumes the job."""
    sim, driver = arm
    await command(driver, servo_on=1, speed_override=0, job_number=1, hold=0)
    sim.model.joints = [0.3] * 6
    await sim.advance(0.02)
    await command(driver, start_job=1)
    await sim.settled()
    for _ in range(10):
        await sim.advance(0.02)
    assert await joints(driver) == pytest.approx((0.3,) * 6)
    await command(driver, speed_override=100, hold=1)
    await sim.advance(0.5)
    assert await joints(driver) == pytest.approx((0.3,) * 6)
    assert await status_bit(driver, hc10.SERVO_BIT) and await status_bit(driver, hc10.HOLD_BIT)
    await command(driver, hold=0)
    for _ in range(50):
        await sim.advance(0.02)
    assert await joints(driver) == pytest.approx((0.0,) * 6)  # job 1 is home


async def test_hc10_alarms_and_estop(arm: tuple[Hc10Sim, ModbusTcpDriver]) -> None:
    """Start with servos off: alarm 4100, cleared by reset; a goal beyond the limits: 4101; e-stop drops servos."""
    sim, driver = arm
    await command(driver, start_job=1)
    await sim.settled()
    assert await read(driver, hc10.ALARM_CODE) == hc10.ALARM_START_REFUSED
    assert await status_bit(driver, hc10.ALARM_BIT)
    await command(driver, alarm_reset=1)
    await sim.settled()
    assert await read(driver, hc10.ALARM_CODE) == 0

    await write(driver, hc10.TARGET, 4.0)  # S axis beyond 210 degrees
    await command(driver, servo_on=1, speed_override=100, job_number=0, start_job=0)
    await sim.advance(0.02)
    await command(driver, start_job=1)
    await sim.settled()
    assert await read(driver, hc10.ALARM_CODE) == hc10.ALARM_LIMITS

    sim.press_estop()
    await sim.advance(0.02)
    assert await status_bit(driver, hc10.ESTOP_BIT) and not await status_bit(driver, hc10.SERVO_BIT)
    assert math.isfinite((await joints(driver))[0])


# -- python -m tools.sim -----------------------------------------------------------------------------------


def test_ports_come_from_the_demo_map() -> None:
    """`--config etc/gatewayd.yaml` takes the conveyor's and the HC10's bus addresses; flags override them."""
    demo = REPO / "etc" / "gatewayd.yaml"
    assert _endpoints(_parse(["--config", str(demo)])) == {
        "conveyor": ("127.0.0.1", 1502),
        "hc10": ("127.0.0.1", 1503),
    }
    assert _endpoints(_parse(["--config", str(demo), "--hc10-port", "0"]))["hc10"] == ("127.0.0.1", 0)


async def test_main_serves_both_and_stops_on_sigterm() -> None:
    """`python -m tools.sim` prints both addresses, serves Modbus on them, and exits 0 on SIGTERM."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "tools.sim",
        "--conveyor-port",
        "0",
        "--hc10-port",
        "0",
        cwd=REPO,
        env=env,
        stdout=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        ports: dict[str, int] = {}
        while True:
            line = (await asyncio.wait_for(proc.stdout.readline(), 20)).decode().strip()
            assert line, "tools.sim exited before it was ready"
            if line == "ready":
                break
            name, address = line.split()
            ports[name] = int(address.rsplit(":", 1)[1])
        belt, robot = await connect(ports["conveyor"]), await connect(ports["hc10"])
        assert await read(belt, conveyor.LABEL) == "CONVEYOR-01"
        assert await status_bit(robot, hc10.REMOTE_BIT)
        await belt.close()
        await robot.close()
        proc.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(proc.wait(), 10) == 0
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
