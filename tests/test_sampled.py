"""The runtime of non-register devices (gatewayd/runtime/device.py) through a real Gateway and real segments.

The device here is a small loopback machine written for the test (`Loopback`): a motor whose measured speed
follows the commanded one, which can go silent, drop its bus, or report an error. It implements the
SampleDriver/SampleBus Protocols the real serial and CAN drivers implement; what is under test is the runtime
between it and the segments: publish at once, quality and STALE, three misses to COMM_LOST, restart after a
transport error, range checks, the deadman with halt, and the safe stop. The real drivers have their own
end-to-end tests through the daemon (tests/test_bms_*.py, tests/test_canopen_*.py, tests/test_dbc_*.py).
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping
from pathlib import Path
from typing import Any

import pytest

from gatewayd.errors import DeviceTimeout, TransportError
from gatewayd.model import (
    Bus,
    Config,
    Device,
    DeviceProtocol,
    Direction,
    Field,
    GatewaySettings,
    HealthSettings,
    OnRange,
    Point,
    Prim,
    Quality,
    Result,
    Scalar,
    Segment,
    SerialBus,
    Value,
)
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.types import Sink

REAL = Scalar(Prim.REAL)


class Loopback:
    """A motor on a loopback bus: `speed` follows the last `setpoint`; faults are switched by the test."""

    def __init__(self, bus: LoopbackBus) -> None:
        self.bus = bus
        self.sink: Sink | None = None
        self.setpoint = 0.0
        self.commands: list[tuple[str, dict[str, Value]]] = []
        self.halts: list[str] = []
        self.starts = 0

    async def start(self, sink: Sink) -> None:
        if self.bus.refuse_start:
            raise TransportError("loopback: no answer to boot")
        self.sink = sink
        self.starts += 1
        sink.publish({"name": "loop1"})

    async def cycle(self) -> None:
        if self.bus.silent:
            raise DeviceTimeout("loopback: no reply")
        if self.bus.unplugged:
            self.bus.is_up = False
            raise TransportError("loopback: bus gone")
        assert self.sink is not None
        self.sink.publish({"speed": self.setpoint, "ticks": self.bus.ticks}, stamp=time.time())
        self.bus.ticks += 1

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result:
        self.commands.append((segment, dict(values)))
        value = values.get("setpoint")
        if isinstance(value, int | float):
            self.setpoint = float(value)
        return Result.APPLIED

    async def halt(self, reason: str) -> None:
        self.halts.append(reason)
        self.setpoint = 0.0

    async def close(self) -> None:
        self.sink = None

    def status(self) -> dict[str, Any]:
        return {"starts": self.starts}


class LoopbackBus:
    """The bus the Loopback device sits on; one per test, reachable from the test through `made`."""

    reconnects_in_place = False

    def __init__(self, bus: Bus) -> None:
        self.is_up = False
        self.opens = 0
        self.silent = False
        self.unplugged = False
        self.refuse_start = False
        self.ticks = 0
        self.devices: list[Loopback] = []

    @property
    def up(self) -> bool:
        return self.is_up

    async def open(self) -> None:
        if self.unplugged:
            raise TransportError("loopback: port not there")
        self.is_up = True
        self.opens += 1

    def attach(self, device: Device) -> Loopback:
        driver = Loopback(self)
        self.devices.append(driver)
        return driver

    async def close(self) -> None:
        self.is_up = False

    def status(self) -> dict[str, Any]:
        return {"opens": self.opens}


def _config(tag: str, *, deadman: float | None = None, on_range: OnRange = OnRange.CLAMP,
            backoff: tuple[float, float] = (0.05, 0.1)) -> Config:
    state = Segment(f"{tag}_state", Direction.TO_ROS, (
        Field("speed", REAL, point=Point("speed")),
        Field("ticks", Scalar(Prim.UDINT), point=Point("ticks")),
    ), stale_after=0.3)
    cmd = Segment(f"{tag}_cmd", Direction.TO_DEVICE, (
        Field("setpoint", REAL, point=Point("setpoint"), minimum=-2.0, maximum=2.0, on_range=on_range, safe=0.0),
    ), deadman=deadman)
    device = Device("motor", "loop", 1, 0.05, (state, cmd), protocol=DeviceProtocol("loopback"), timeout=0.2)
    bus = SerialBus("loop", "/dev/null", backoff_min=backoff[0], backoff_max=backoff[1])
    # A health segment of the test's own: the default name would be every in-process Gateway's of the suite.
    return Config(Path("test.yaml"), GatewaySettings(health=HealthSettings(f"{tag}_health")), (bus,), (device,))


@pytest.fixture
async def rig() -> AsyncIterator[Callable[..., Awaitable[tuple[Gateway, LoopbackBus, Config]]]]:
    made: list[tuple[Gateway, Config]] = []
    buses: list[LoopbackBus] = []

    def factory(bus: Bus) -> LoopbackBus:
        buses.append(LoopbackBus(bus))
        return buses[-1]

    async def start(observer: Any = None, **kw: Any) -> tuple[Gateway, LoopbackBus, Config]:
        config = _config(f"t_smp{os.getpid()}_{len(made)}", **kw)
        gateway = Gateway(config, sample_bus_factory=factory, observer=observer)
        await gateway.start()
        made.append((gateway, config))
        return gateway, buses[-1] if buses else await _first(buses), config

    yield start
    for gateway, config in made:
        await gateway.stop()
        for _, segment in config.segments():
            client.unlink(segment.name)
        client.unlink(f"{config.devices[0].segments[0].name.removesuffix('_state')}_health")


async def _first(buses: list[LoopbackBus]) -> LoopbackBus:
    await _until(lambda: bool(buses))
    return buses[0]


async def _until(ok: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not ok():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


def _state(config: Config) -> tuple[dict[str, Value], client.Meta]:
    segment = config.devices[0].segments[0]
    reading = client.read(segment.name, layout_of(segment))
    return layout_of(segment).unpack(reading.data), reading.meta


def _quality(config: Config) -> Quality:
    return _state(config)[1].quality


def _command(config: Config, value: float) -> None:
    segment = config.devices[0].segments[1]
    client.write(segment.name, layout_of(segment), {"setpoint": value})


async def test_values_arrive_good_and_commands_reach_the_device(rig: Any) -> None:
    gateway, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 1.5)
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(1.5))
    values, meta = _state(config)
    assert meta.seq > 1 and values["ticks"] >= 1
    device = bus.devices[0]
    # Startup restored the safe value first, then the writer's command went through.
    assert device.commands[0] == (config.devices[0].segments[1].name, {"setpoint": 0.0})
    assert device.commands[-1][1] == {"setpoint": 1.5}
    status = gateway.status()
    assert status["devices"]["motor"]["driver"] == {"starts": 1}
    assert status["buses"]["loop"]["traffic"] == {"opens": 1}


async def test_out_of_range_is_clamped_or_refused_as_configured(rig: Any) -> None:
    _, _, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 5.0)
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(2.0))  # clamped to maximum

    _, bus2, config2 = await rig(on_range=OnRange.REFUSE)
    await _until(lambda: _quality(config2) is Quality.GOOD)
    _command(config2, 5.0)
    cmd = config2.devices[0].segments[1]
    await _until(lambda: client.read_meta(cmd.name).result is Result.REFUSED)
    assert all(c[1] != {"setpoint": 5.0} for c in bus2.devices[0].commands)


async def test_silence_goes_comm_lost_after_three_misses_and_comes_back(rig: Any) -> None:
    gateway, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    bus.silent = True
    await _until(lambda: _quality(config) is Quality.COMM_LOST)
    assert gateway.status()["devices"]["motor"]["timeouts"] >= 3
    bus.silent = False
    await _until(lambda: _quality(config) is Quality.GOOD)


async def test_a_second_miss_backs_the_device_off_until_it_is_heard(rig: Any) -> None:
    """From the second miss in a row a device is backed off on its own (as a Modbus unit is): no cycle reaches
    its driver, which costs a shared bus nothing, while the grid's slots pass. Heard in between (an event-driven
    publish), it is polled and commanded again at once instead of waiting the backoff out."""
    gateway, bus, config = await rig(backoff=(30.0, 30.0))
    await _until(lambda: _quality(config) is Quality.GOOD)
    driver = bus.devices[0]
    original = driver.cycle
    calls: list[float] = []

    async def counted() -> None:
        calls.append(time.monotonic())
        await original()

    driver.cycle = counted  # type: ignore[method-assign]
    bus.silent = True
    await _until(lambda: gateway.status()["devices"]["motor"]["timeouts"] >= 2)
    reached = len(calls)
    polls = gateway.status()["devices"]["motor"]["polls"]
    await _until(lambda: gateway.status()["devices"]["motor"]["polls"] >= polls + 5)  # five slots skipped
    assert len(calls) == reached
    assert gateway.status()["devices"]["motor"]["state"] == "GOOD"  # two misses only age the data
    bus.silent = False
    assert driver.sink is not None
    driver.sink.publish({"speed": 0.0})  # heard, between two polls
    _command(config, 1.25)
    await _until(lambda: len(calls) > reached, timeout=2.0)  # well before the 30 s backoff
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(1.25), timeout=2.0)


async def test_a_sample_that_outlives_stale_after_turns_stale(rig: Any) -> None:
    _, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    driver = bus.devices[0]
    original = driver.cycle

    async def quiet() -> None:  # answers, but publishes nothing: a device whose messages stopped
        return None

    driver.cycle = quiet  # type: ignore[method-assign]
    await _until(lambda: _quality(config) is Quality.STALE)
    driver.cycle = original  # type: ignore[method-assign]
    await _until(lambda: _quality(config) is Quality.GOOD)


async def test_transport_error_reopens_the_bus_and_restarts_the_driver(rig: Any) -> None:
    _, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    bus.unplugged = True
    await _until(lambda: _quality(config) is Quality.COMM_LOST)
    bus.unplugged = False
    await _until(lambda: _quality(config) is Quality.GOOD and bus.opens >= 2)
    assert len(bus.devices) == 2  # a fresh driver after the loss
    # The new driver got the safe value before anything else: outputs restored after the loss.
    assert bus.devices[1].commands[0][1] == {"setpoint": 0.0}


async def test_deadman_writes_safe_values_and_halts(rig: Any) -> None:
    _, bus, config = await rig(deadman=0.2)
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 1.0)
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(1.0))
    driver = bus.devices[0]
    await _until(lambda: bool(driver.halts))  # nobody advances the sequence any more
    assert "deadman" in driver.halts[0]
    assert driver.commands[-1][1] == {"setpoint": 0.0}
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(0.0))


async def test_stop_sends_safe_values_halts_and_marks_comm_lost(rig: Any) -> None:
    gateway, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 1.0)
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(1.0))
    await gateway.stop()
    driver = bus.devices[0]
    assert driver.halts == ["gatewayd stopping"]
    assert driver.commands[-1][1] == {"setpoint": 0.0}
    assert _quality(config) is Quality.COMM_LOST


async def test_a_device_that_never_boots_is_comm_lost_and_retried(rig: Any) -> None:
    gateway, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    bus.refuse_start = True
    bus.unplugged = True
    await _until(lambda: _quality(config) is Quality.COMM_LOST)
    bus.unplugged = False
    await asyncio.sleep(0.3)
    assert _quality(config) is Quality.COMM_LOST  # opens, but the device does not boot
    assert gateway.alive()  # the daemon carries on
    bus.refuse_start = False
    await _until(lambda: _quality(config) is Quality.GOOD)


async def test_the_observer_sees_every_update_and_quality_change(rig: Any) -> None:
    """What a publisher beyond shm (zenoh) hooks into: every to_ros sample and quality change, on the loop."""
    seen: list[tuple[str, int, Quality, bytes]] = []
    _, bus, config = await rig(observer=lambda seg: seen.append((seg.name, seg.seq, seg.quality, seg.data)))
    state = config.devices[0].segments[0]
    await _until(lambda: any(q is Quality.GOOD for _, _, q, _ in seen))
    bus.silent = True
    await _until(lambda: seen[-1][2] is Quality.COMM_LOST)
    assert {name for name, _, _, _ in seen} == {state.name}  # never the command segment
    good = [(seq, data) for _, seq, q, data in seen if q is Quality.GOOD]
    assert [seq for seq, _ in good] == sorted(seq for seq, _ in good)
    assert layout_of(state).unpack(good[-1][1]) == _state(config)[0]


async def _chatter(driver: Loopback, stop: asyncio.Event) -> None:
    """Event-driven samples between polls (as a drive's TPDOs arrive), bounded: the device is heard throughout."""
    for _ in range(2000):
        if stop.is_set():
            return
        if driver.sink is not None:
            driver.sink.publish({"speed": driver.setpoint})
        await asyncio.sleep(0.01)


async def test_a_deadman_that_fires_while_exchanges_miss_stops_the_device_at_the_next_look_that_reaches_it(
    rig: Any,
) -> None:
    """Every polled exchange times out but the device keeps talking by itself (never COMM_LOST), so every look
    is offline when the deadman fires: the stop it owes is kept and goes out (safe value, halt) at the first
    look that reaches the device, instead of being lost."""
    gateway, bus, config = await rig(deadman=0.2)
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 1.0)
    await _until(lambda: _state(config)[0]["speed"] == pytest.approx(1.0))
    driver = bus.devices[0]
    original = driver.cycle
    stop = asyncio.Event()
    chatter = asyncio.create_task(_chatter(driver, stop))
    try:
        bus.silent = True  # polls time out; the chatter keeps the device heard
        cmd = config.devices[0].segments[1].name
        await _until(lambda: gateway.status()["devices"]["motor"]["segments"][cmd]["deadman"] == "fired")
        assert driver.halts == [] and driver.setpoint == 1.0  # unreachable by the looks so far
        assert gateway.status()["devices"]["motor"]["state"] == "GOOD"
        bus.silent = False
        await _until(lambda: bool(driver.halts))
        assert "deadman fired" in driver.halts[0]
        assert driver.setpoint == 0.0 and driver.commands[-1][1] == {"setpoint": 0.0}
    finally:
        stop.set()
        await chatter
        driver.cycle = original  # type: ignore[method-assign]


async def test_a_device_its_driver_reports_lost_is_restored_when_heard_again_not_while_silent(rig: Any) -> None:
    """COMM_LOST from the driver (a heartbeat lost) while it stays started: nothing is restored into the silence;
    once the device is heard again, the safe value then the standing command are written."""
    gateway, bus, config = await rig()
    await _until(lambda: _quality(config) is Quality.GOOD)
    _command(config, 1.5)
    driver = bus.devices[0]
    await _until(lambda: driver.setpoint == 1.5)
    original = driver.cycle

    async def quiet() -> None:  # the cycle succeeds but the device says nothing
        return

    driver.cycle = quiet  # type: ignore[method-assign]
    assert driver.sink is not None
    driver.sink.lost(Quality.COMM_LOST, "heartbeat lost")
    await _until(lambda: _quality(config) is Quality.COMM_LOST)
    during = len(driver.commands)
    polls = gateway.status()["devices"]["motor"]["polls"]
    await _until(lambda: gateway.status()["devices"]["motor"]["polls"] >= polls + 5)  # five cycles of silence
    assert len(driver.commands) == during  # nothing restored into it
    driver.cycle = original  # type: ignore[method-assign]
    await _until(lambda: _quality(config) is Quality.GOOD)
    await _until(lambda: len(driver.commands) >= during + 2)
    assert [c[1] for c in driver.commands[during:during + 2]] == [{"setpoint": 0.0}, {"setpoint": 1.5}]
