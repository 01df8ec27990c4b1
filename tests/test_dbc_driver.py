"""The DBC driver on python-can's virtual bus, in one process: a python-can peer plays the charger.

First against a small recording Sink (the driver alone: publish per frame, wrong lengths, cyclic commands,
halt), then under the real runtime (a Gateway with real segments), which adds quality and stale_after.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import shutil
import time
from collections.abc import AsyncIterator, Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from gatewayd import health
from gatewayd.config import load
from gatewayd.drivers import create_sample_bus
from gatewayd.drivers.can_dbc import DbcBus, DbcDevice
from gatewayd.model import CanBus, Config, Quality, Result, Value
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from tests.rig import own_health

DBC = Path(__file__).parent / "data" / "charger.dbc"
DB = cantools.database.load_file(str(DBC), database_format="dbc")
STATUS = DB.get_message_by_name("ChargerStatus")
CONTROL = DB.get_message_by_name("ChargerControl")
_counter = itertools.count()

MAP = """\
buses:
  can1: {{kind: can, interface: virtual, channel: {channel}, backoff: {{min: 50ms, max: 100ms}}}}
devices:
  charger:
    bus: can1
    dbc: can/charger.dbc
    poll: 50ms
    segments:
      t_dbc_state_{sfx}: {{direction: to_ros, messages: [ChargerStatus, ElconStatus], stale_after: {stale}}}
      t_dbc_cmd_{sfx}:   {{direction: to_device, messages: [ChargerControl], cycle: 20ms{deadman}}}
"""


@pytest.fixture
def make_config(tmp_path: Path) -> Iterator[Callable[..., Config]]:
    """A loaded map on a fresh virtual channel; its segments are unlinked afterwards."""
    (tmp_path / "can").mkdir()
    shutil.copy(DBC, tmp_path / "can" / "charger.dbc")
    made: list[Config] = []

    def make(stale: str = "1s", deadman: str | None = None) -> Config:
        sfx = f"{os.getpid()}_{next(_counter)}"
        path = tmp_path / f"map{sfx}.yaml"
        path.write_text(own_health(MAP.format(channel=f"t_dbc_{sfx}", sfx=sfx, stale=stale,
                                              deadman=f", deadman: {deadman}" if deadman else ""), sfx))
        made.append(load(path))
        return made[-1]

    yield make
    for config in made:
        for name in (*(segment.name for _, segment in config.segments()), *health.segment_names(config)):
            client.unlink(name)


class Peer:
    """The charger's side of the virtual channel: sends status frames, collects the control frames."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.reader = can.AsyncBufferedReader()
        self.notifier = can.Notifier(self.bus, [self.reader], timeout=0.02, loop=asyncio.get_running_loop())

    def send(self, message: Any, values: Mapping[str, Value], data: bytes | None = None) -> None:
        payload = message.encode(values) if data is None else data
        self.bus.send(can.Message(arbitration_id=message.frame_id, data=payload,
                                  is_extended_id=message.is_extended_frame))

    async def control(self, timeout: float = 3.0) -> dict[str, Any]:
        """The next ChargerControl frame, decoded by cantools."""
        deadline = time.monotonic() + timeout
        while True:
            msg = await asyncio.wait_for(self.reader.get_message(), max(0.01, deadline - time.monotonic()))
            if msg.arbitration_id == CONTROL.frame_id:
                return dict(CONTROL.decode(msg.data, decode_choices=False))

    async def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
async def peer_for() -> AsyncIterator[Callable[[Config], Peer]]:
    peers: list[Peer] = []

    def make(config: Config) -> Peer:
        bus = config.buses[0]
        assert isinstance(bus, CanBus)
        peers.append(Peer(bus.channel))
        return peers[-1]

    yield make
    for peer in peers:
        await peer.close()


class Recorder:
    """A real Sink: what the driver published and lost, with an event per publish."""

    def __init__(self) -> None:
        self.samples: list[tuple[dict[str, Value], float | None]] = []
        self.losses: list[tuple[Quality, str]] = []
        self.dropped: list[str] = []
        self.changed = asyncio.Event()

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        self.samples.append((dict(values), stamp))
        self.changed.set()

    def lost(self, quality: Quality, reason: str) -> None:
        self.losses.append((quality, reason))

    def outputs_dropped(self, reason: str) -> None:
        self.dropped.append(reason)

    async def wait(self, count: int, timeout: float = 3.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.samples) < count:
            self.changed.clear()
            await asyncio.wait_for(self.changed.wait(), max(0.01, deadline - time.monotonic()))


STATUS_VALUES = {"OutputVoltage": 403.2, "OutputCurrent": -12.5, "Temperature": 31, "State": 2, "Fault": 0,
                 "Counter": 7, "AcVoltage": 231.0}


@dataclass
class Started:
    """A started driver on its open bus, its Sink, the peer, and the map."""

    bus: DbcBus
    driver: DbcDevice
    sink: Recorder
    peer: Peer
    config: Config

    @property
    def cmd(self) -> str:
        return self.config.device("charger").segments[1].name


@pytest.fixture
async def started(make_config: Callable[..., Config], peer_for: Callable[[Config], Peer]
                  ) -> AsyncIterator[Started]:
    config = make_config()
    bus = create_sample_bus(config.buses[0])
    assert isinstance(bus, DbcBus)
    await bus.open()
    driver = bus.attach(config.device("charger"))
    sink = Recorder()
    await driver.start(sink)
    yield Started(bus, driver, sink, peer_for(config), config)
    await driver.close()
    await bus.close()


async def test_each_frame_is_published_at_once_with_its_stamp(started: Started) -> None:
    """A ChargerStatus frame alone in its wake-up becomes one publish of all its signals, physical values, the
    frame's time."""
    before = time.time()
    started.peer.send(STATUS, STATUS_VALUES)
    await started.sink.wait(1)
    started.peer.send(STATUS, {**STATUS_VALUES, "Counter": 8})
    await started.sink.wait(2)
    (first, stamp), (second, _) = started.sink.samples
    assert first["ChargerStatus.OutputVoltage"] == pytest.approx(403.2)
    assert first["ChargerStatus.OutputCurrent"] == pytest.approx(-12.5)
    assert (first["ChargerStatus.Temperature"], first["ChargerStatus.Counter"]) == (31, 7)
    assert second["ChargerStatus.Counter"] == 8
    assert stamp is not None and before - 1 <= stamp <= time.time()
    assert started.driver.status()["received"]["ChargerStatus"] == 2
    assert started.driver.status()["coalesced"] == 0


async def test_a_batch_of_frames_publishes_once_latest_wins(started: Started) -> None:
    """Frames the link delivers as one batch (one wake-up) are one publish carrying the last frame's values;
    the others are counted as coalesced, all as received."""
    frames = [can.Message(arbitration_id=STATUS.frame_id, is_extended_id=False, timestamp=1000.0 + n,
                          data=STATUS.encode({**STATUS_VALUES, "Counter": n})) for n in range(10)]
    started.bus.link.deliver_batch(frames)
    await started.sink.wait(1)
    assert len(started.sink.samples) == 1
    values, stamp = started.sink.samples[0]
    assert (values["ChargerStatus.Counter"], stamp) == (9, 1009.0)
    status = started.driver.status()
    assert (status["received"]["ChargerStatus"], status["coalesced"]) == (10, 9)
    assert started.bus.status()["coalesced"] == 9 and started.bus.status()["frames_in"] == 10


async def test_wrong_length_frames_are_counted_never_published(started: Started) -> None:
    """A 7-byte or 3-byte ChargerStatus is counted and dropped; the good frame after it still arrives."""
    good = STATUS.encode(STATUS_VALUES)
    started.peer.send(STATUS, {}, data=good[:7])
    started.peer.send(STATUS, {}, data=good[:3])
    started.peer.send(STATUS, STATUS_VALUES)
    await started.sink.wait(1)
    assert len(started.sink.samples) == 1
    assert started.driver.status()["wrong_length"] == 2


async def test_extended_ids_and_unknown_frames(started: Started) -> None:
    """ElconStatus (29-bit id) is received; a frame nobody listens to is only counted by the started.bus."""
    started.peer.bus.send(can.Message(arbitration_id=0x7AB, data=b"\x01", is_extended_id=False))
    started.peer.bus.send(can.Message(arbitration_id=0x620, data=bytes(8), is_extended_id=True))  # not ChargerStatus
    elcon = DB.get_message_by_name("ElconStatus")
    started.peer.send(elcon, {"PackVoltage": 51.2, "PackCurrent": 20.0, "StatusFlags": 3, "Energy": 1.5})
    await started.sink.wait(1)
    values, _ = started.sink.samples[0]
    assert values["ElconStatus.PackVoltage"] == pytest.approx(51.2)
    assert started.bus.status()["unknown_frames"] == 2


async def test_command_goes_out_at_once_then_every_cycle(started: Started) -> None:
    """command() sends ChargerControl now; the latest values are resent every cycle (20 ms)."""
    cmd = started.cmd
    result = await started.driver.command(cmd, {"ChargerControl.Enable": True, "ChargerControl.Mode": 2,
                                        "ChargerControl.VoltageLimit": 400.0, "ChargerControl.CurrentLimit": 12.5})
    assert result is Result.APPLIED
    frames = [await started.peer.control() for _ in range(4)]
    assert all(f == {"Enable": 1, "Mode": 2, "VoltageLimit": 400.0, "CurrentLimit": 12.5} for f in frames)
    await started.driver.command(cmd, {"ChargerControl.CurrentLimit": 3.0})  # a partial command keeps the rest
    assert (await started.peer.control()) == {"Enable": 1, "Mode": 2, "VoltageLimit": 400.0, "CurrentLimit": 3.0}
    assert started.driver.status()["sent"] >= 5


async def test_nothing_is_sent_before_the_first_command(started: Started) -> None:
    """A command segment that was never commanded stays silent (a charger without control stays off)."""
    with pytest.raises(TimeoutError):
        await started.peer.control(timeout=0.2)
    assert started.driver.status()["sent"] == 0


async def test_halt_sends_the_current_values_at_once(started: Started) -> None:
    """halt() sends the (runtime's safe) values immediately, beside the cycle."""
    cmd = started.cmd
    await started.driver.command(cmd, {"ChargerControl.Enable": False, "ChargerControl.CurrentLimit": 0.0})
    await started.peer.control()
    sent = started.driver.status()["sent"]
    await started.driver.halt("test")
    assert started.driver.status()["sent"] >= sent + 1
    assert (await started.peer.control())["Enable"] == 0


async def test_a_value_beyond_the_bits_is_refused(started: Started) -> None:
    """A value the frame cannot carry is REFUSED and nothing is sent (the runtime's range check comes first)."""
    cmd = started.cmd
    assert await started.driver.command(cmd, {"ChargerControl.VoltageLimit": 7000.0}) is Result.REFUSED
    assert started.driver.status()["sent"] == 0


# ---------------------------------------------------------------------------------------------------------------
# under the real runtime: Gateway, segments, quality


def read(config: Config, index: int) -> tuple[dict[str, Value], client.Meta]:
    segment = config.devices[0].segments[index]
    reading = client.read(segment.name, layout_of(segment))
    return layout_of(segment).unpack(reading.data), reading.meta


async def until(ok: Callable[[], bool], timeout: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            if ok():
                return
        except (KeyError, FileNotFoundError, OSError):
            pass
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.01)


async def watched(config: Config) -> None:
    """Until the daemon has looked at the command segment (two heartbeats: its startup baseline is taken, so
    what the test writes next is a command)."""
    cmd = config.devices[0].segments[1]
    beats: set[int] = set()

    def beat() -> bool:
        beats.add(client.read_meta(cmd.name).heartbeat_mono_ns)
        return len(beats - {0}) >= 2

    await until(beat, what="the daemon's heartbeat on the command segment")


@pytest.fixture
async def gateway_for() -> AsyncIterator[Callable[[Config], Any]]:
    gateways: list[Gateway] = []

    async def start(config: Config) -> Gateway:
        gateway = Gateway(config)
        await gateway.start()
        gateways.append(gateway)
        return gateway

    yield start
    for gateway in gateways:
        await gateway.stop()


async def test_frames_reach_the_segment_good_then_stale(make_config: Callable[..., Config],
                                                        peer_for: Callable[[Config], Peer],
                                                        gateway_for: Any) -> None:
    """A status frame makes the state segment GOOD with its values; silence for stale_after makes it STALE."""
    config = make_config(stale="150ms")
    peer = peer_for(config)
    await gateway_for(config)
    await until(lambda: client.read(config.devices[0].segments[0].name,
                                    layout_of(config.devices[0].segments[0])) is not None, what="segment")
    for counter in range(3):
        await asyncio.sleep(0.03)  # the charger's own period (the test's pace, not a wait for an outcome)
        peer.send(STATUS, {**STATUS_VALUES, "Counter": counter})
    await until(lambda: read(config, 0)[0]["Counter"] == 2, what="the third frame in the segment")
    values, meta = read(config, 0)
    assert meta.quality is Quality.GOOD
    assert values["OutputVoltage"] == pytest.approx(403.2) and values["State"] == 2
    await until(lambda: read(config, 0)[1].quality is Quality.STALE, what="STALE after silence")
    peer.send(STATUS, STATUS_VALUES)
    await until(lambda: read(config, 0)[1].quality is Quality.GOOD, what="GOOD again")


async def test_a_command_written_to_the_segment_reaches_the_charger(make_config: Callable[..., Config],
                                                                    peer_for: Callable[[Config], Peer],
                                                                    gateway_for: Any) -> None:
    """ROS writes the command segment; ChargerControl frames carry it, clamped to the DBC's range."""
    config = make_config()
    peer = peer_for(config)
    await gateway_for(config)
    cmd = config.devices[0].segments[1]
    await watched(config)
    client.write(cmd.name, layout_of(cmd), {"Enable": True, "Mode": 1, "VoltageLimit": 420.0,
                                            "CurrentLimit": 200.0})
    deadline = time.monotonic() + 5
    while True:
        frame = await peer.control()
        if frame["Enable"] == 1:
            break
        assert time.monotonic() < deadline
    assert frame == {"Enable": 1, "Mode": 1, "VoltageLimit": 420.0, "CurrentLimit": 150.0}  # 200 A clamped
    await until(lambda: read(config, 1)[1].result is Result.CLAMPED, what="CLAMPED reported")


async def test_deadman_sends_the_safe_values(make_config: Callable[..., Config],
                                             peer_for: Callable[[Config], Peer], gateway_for: Any) -> None:
    """No fresh command within the deadman: the DBC's start values (charger off) go out, and keep going."""
    config = make_config(deadman="200ms")
    peer = peer_for(config)
    await gateway_for(config)
    cmd = config.devices[0].segments[1]
    await watched(config)
    client.write(cmd.name, layout_of(cmd), {"Enable": True, "Mode": 1, "VoltageLimit": 420.0,
                                            "CurrentLimit": 10.0})
    seen_on = False
    deadline = time.monotonic() + 5
    while True:
        frame = await peer.control()
        seen_on = seen_on or frame["Enable"] == 1
        if seen_on and frame["Enable"] == 0:
            break
        assert time.monotonic() < deadline, "the deadman never turned the charger off"
    assert frame == {"Enable": 0, "Mode": 0, "VoltageLimit": 0.0, "CurrentLimit": 0.0}
    assert (await peer.control())["Enable"] == 0  # the cycle carries on with the safe values
