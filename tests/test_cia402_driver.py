"""The CiA 402 driver against simulated drives (canopen LocalNodes) on a python-can virtual bus, in one process.

Each test gets its own virtual channel. The sink is a small real one that keeps what it is given; the runtime
that normally owns it (gatewayd/runtime/device.py) is tested through the daemon in test_canopen_daemon.py.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest

from gatewayd.codecs.cia402 import to_counts
from gatewayd.drivers.canopen_bus import CanopenNetwork
from gatewayd.drivers.cia402 import DriveGroup, canopen_network
from gatewayd.errors import DeviceError, DeviceTimeout
from gatewayd.model import CanopenBus, Device, DeviceProtocol, Quality, Result, Value
from gatewayd.protocols.cia402 import DriveSettings, NodeSpec, SdoPoll
from tests.rig import until
from tools.sim.cia402 import EDS, SimDrives

ACME = Path(__file__).parent / "data" / "acme_servo402.eds"
_count = itertools.count()


@dataclass
class Sink:
    """Keeps the latest value of every key, each publish call, and each loss."""

    values: dict[str, Any] = field(default_factory=dict)
    calls: list[dict[str, Any]] = field(default_factory=list)
    losses: list[tuple[Quality, str]] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)

    def publish(self, values: Mapping[str, Value], stamp: float | None = None) -> None:
        self.values.update(values)
        self.calls.append(dict(values))

    def lost(self, quality: Quality, reason: str) -> None:
        self.losses.append((quality, reason))

    def outputs_dropped(self, reason: str) -> None:
        self.dropped.append(reason)


@dataclass
class Bench:
    """Simulated drives, gatewayd's network and driver on one virtual channel."""

    sim: SimDrives
    net: CanopenNetwork
    driver: DriveGroup
    sink: Sink
    channel: str


def channel() -> str:
    return f"t_cia402_{os.getpid()}_{next(_count)}"


def device(options: dict[str, Any] | None = None, kind: str = "diff_drive") -> Device:
    """A device with these DriveSettings (`options`: fields to change)."""
    settings = DriveSettings(kind, (NodeSpec("left", 2), NodeSpec("right", 3, invert=True)), gear_ratio=20.0,
                             encoder_cpr=4096, wheel_radius=0.1, track_width=0.5, boot_timeout=0.5,
                             heartbeat_timeout=0.3)
    return Device("wheels", "can0", 0, 0.1, (),
                  protocol=DeviceProtocol(kind, dataclasses.replace(settings, **(options or {}))))


async def bench(options: dict[str, Any] | None = None, sync: float | None = None, eds: Path = EDS,
                nodes: tuple[int, ...] = (2, 3), start: bool = True, kind: str = "diff_drive") -> Bench:
    ch = channel()
    sim = SimDrives(ch, nodes, eds)
    sim.start()
    net = canopen_network(CanopenBus("can0", "virtual", ch, sync=sync, timeout=0.2))
    await net.open()
    driver = net.attach(device(options, kind))
    assert isinstance(driver, DriveGroup)
    sink = Sink()
    if start:
        await driver.start(sink)
    return Bench(sim, net, driver, sink, ch)


@pytest.fixture
async def rig() -> AsyncIterator[Bench]:
    b = await bench()
    yield b
    await close(b)


async def close(b: Bench) -> None:
    await b.driver.close()
    await b.net.close()
    await b.sim.stop()


async def enable(b: Bench) -> None:
    assert await b.driver.command("wheel_ctl", {"enable": True}) is Result.APPLIED
    await until(lambda: b.sink.values.get("enabled") is True, 3, "both drives enabled")


# ---------------------------------------------------------------------------------------------------------------


async def test_boot_configures_pdos_heartbeats_and_mode_and_reads_them_back(rig: Bench) -> None:
    """After start every drive is operational with gatewayd's PDO mapping, timing and heartbeat consumer."""
    for node in (2, 3):
        d = rig.sim[node]
        assert d.node.nmt.state == "OPERATIONAL"
        assert [d.raw(0x1600, s) for s in range(3)] == [2, 0x60400010, 0x60FF0020]
        assert [d.raw(0x1A00, s) for s in range(3)] == [2, 0x60410010, 0x606C0020]
        assert [d.raw(0x1A01, s) for s in range(2)] == [1, 0x60640020]
        assert d.raw(0x1800, 1) == 0x180 + node and d.raw(0x1801, 1) == 0x280 + node
        assert d.raw(0x1800, 2) == 255 and d.raw(0x1800, 5) == 20 and d.raw(0x1800, 3) == 10
        assert d.raw(0x1401, 1) & 0x80000000  # the unused RPDO2 is switched off
        assert d.raw(0x1016, 1) == (127 << 16) | 500
        assert d.raw(0x1017, 0) == 100 and d.raw(0x6060, 0) == 3
    assert rig.sink.values["left.state"] == "switch_on_disabled"
    assert rig.sink.values["enabled"] is False
    assert rig.driver.status()["drives"]["left"]["boots"] == 1


async def test_velocity_command_turns_into_encoder_feedback_with_the_inverted_drive_hidden(rig: Bench) -> None:
    """0.5 m/s straight ahead: both wheels report +5 rad/s and growing positions; the right motor runs backwards."""
    await enable(rig)
    assert await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0}) is Result.APPLIED
    await until(lambda: abs(float(rig.sink.values["left.velocity"]) - 5.0) < 0.05
                and abs(float(rig.sink.values["right.velocity"]) - 5.0) < 0.05, 3, "both wheels at 5 rad/s")
    assert rig.sim[2].model.target == to_counts(5.0, 4096, 20.0)
    assert rig.sim[3].model.target == -rig.sim[2].model.target
    first = float(rig.sink.values["right.position"])
    await until(lambda: float(rig.sink.values["right.position"]) > first + 0.2, 3, "the right wheel moving forward")


async def test_turning_in_place_and_wheel_limit(rig: Bench) -> None:
    """Angular only: the wheels turn opposite ways, as ROS expects with the right drive mounted mirrored."""
    await enable(rig)
    await rig.driver.command("wheel_cmd", {"linear": 0.0, "angular": 1.0})
    await until(lambda: float(rig.sink.values["right.velocity"]) > 2.4
                and float(rig.sink.values["left.velocity"]) < -2.4, 3, "turning left on the spot")
    assert rig.sim[2].model.target < 0 and rig.sim[3].model.target < 0  # mirrored motor: same sign on the wire


async def test_motion_is_refused_while_disabled(rig: Bench) -> None:
    """A speed sent before `enable` is refused and moves nothing; zero is always accepted."""
    assert await rig.driver.command("wheel_cmd", {"linear": 0.3, "angular": 0.0}) is Result.REFUSED
    assert await rig.driver.command("wheel_cmd", {"linear": 0.0, "angular": 0.0}) is Result.APPLIED
    assert rig.sim[2].model.target == 0 and rig.sim[3].model.target == 0


async def test_halt_is_zero_velocity_and_quick_stop_and_stays_off(rig: Bench) -> None:
    """halt (the deadman's and shutdown's) stops both wheels by quick stop; they stay off until enabled again."""
    await enable(rig)
    await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0})
    await until(lambda: float(rig.sink.values["left.velocity"]) > 4.0, 3, "moving")
    await rig.driver.halt("deadman")
    await until(lambda: rig.sink.values["left.state"] == "switch_on_disabled"
                and rig.sink.values["right.state"] == "switch_on_disabled", 3, "both switched off")
    assert rig.sim[2].model.velocity == 0.0 and rig.sim[3].model.velocity == 0.0
    assert "quick_stop_active" in [s.value for s in rig.sim[2].model.history]
    assert await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0}) is Result.REFUSED
    await enable(rig)  # an explicit enable brings them back


async def test_heartbeat_loss_of_one_drive_quick_stops_the_other(rig: Bench) -> None:
    """A drive that falls silent makes the device COMM_LOST and the other wheel quick-stops."""
    await enable(rig)
    await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0})
    await until(lambda: float(rig.sink.values["left.velocity"]) > 4.0, 3, "moving")
    rig.sim[3].vanish()
    await until(lambda: rig.sink.losses, 3, "the loss reported")
    quality, reason = rig.sink.losses[0]
    assert quality is Quality.COMM_LOST and "node 3" in reason and "heartbeat" in reason
    await until(lambda: rig.sim[2].model.state.value == "switch_on_disabled", 3, "the left wheel stopped")
    assert rig.sim[2].model.velocity == 0.0


async def test_emcy_fault_is_reported_and_reset_only_on_command(rig: Bench) -> None:
    """A drive fault shows its EMCY code and text; neither enable nor time resets it; fault_reset does, and
    the drive then stays off until enabled."""
    await enable(rig)
    rig.sim[2].fault(0x8611)
    await until(lambda: rig.sink.values.get("left.fault") == 0x8611, 3, "the fault code")
    assert "following error" in str(rig.sink.values["left.fault_text"])
    await until(lambda: rig.sink.values["left.state"] == "fault", 3, "left in FAULT")
    assert await rig.driver.command("wheel_ctl", {"enable": True}) is Result.APPLIED
    assert await rig.driver.command("wheel_cmd", {"linear": 0.2, "angular": 0.0}) is Result.REFUSED
    assert rig.sim[2].model.state.value == "fault"
    await rig.driver.command("wheel_ctl", {"fault_reset": True})
    await until(lambda: rig.sink.values["left.state"] == "switch_on_disabled", 3, "left reset")
    assert rig.sink.values["left.fault"] == 0
    assert rig.driver.drives["left"].goal.value == "off"
    await enable(rig)


async def test_a_rebooted_drive_is_reconfigured_alone_and_not_re_enabled(rig: Bench) -> None:
    """A boot-up mid-run: the other wheel quick-stops, the rebooted drive gets its PDOs back and stays off."""
    await enable(rig)
    await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0})
    await until(lambda: float(rig.sink.values["left.velocity"]) > 4.0, 3, "moving")
    rig.sim[3].reboot()
    await until(lambda: rig.driver.drives["right"].boots == 2, 5, "the right drive reconfigured")
    assert rig.driver.drives["left"].boots == 1  # the left one was not reset
    assert rig.sim[3].raw(0x1A00, 1) == 0x60410010 and rig.sim[3].node.nmt.state == "OPERATIONAL"
    await until(lambda: rig.sim[2].model.state.value == "switch_on_disabled", 3, "the left wheel stopped")
    assert rig.sim[3].model.state.value == "switch_on_disabled"
    assert rig.sink.values["right.state"] == "switch_on_disabled" and rig.sink.values["enabled"] is False
    assert await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0}) is Result.REFUSED


async def test_wrong_length_frames_are_counted_and_ignored(rig: Bench) -> None:
    """Short and long TPDOs, EMCYs and heartbeats change nothing and are counted; the drive carries on."""
    await enable(rig)
    before = rig.sink.values["left.state"]
    with can.Bus(interface="virtual", channel=rig.channel) as rogue:
        for cob, data in ((0x182, b"\x08\x00\x00"), (0x282, bytes(8)), (0x082, b"\x10"), (0x702, b"\x05\x00")):
            rogue.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        await until(lambda: rig.driver.drives["left"].bad_frames == 4, 3, "four bad frames counted")
    assert rig.sink.values["left.state"] == before and rig.sink.values.get("left.fault") == 0
    assert await rig.driver.command("wheel_cmd", {"linear": 0.1, "angular": 0.0}) is Result.APPLIED


async def test_a_node_that_never_answers_sdo_fails_start_with_a_timeout() -> None:
    """Boot-up arrives but SDO requests go unanswered: start raises DeviceTimeout naming node and object."""
    b = await bench(start=False)
    try:
        b.sim[3].mute_sdo()
        with pytest.raises(DeviceTimeout, match=r"node 3 \(right\) SDO"):
            await b.driver.start(b.sink)
    finally:
        await close(b)


async def test_a_setting_that_does_not_take_fails_start() -> None:
    """A drive that keeps its own TPDO event timer whatever is written: the read-back catches it."""
    b = await bench(start=False)
    try:
        b.sim[3].overrides[(0x1800, 5)] = 0
        with pytest.raises(DeviceError, match=r"node 3 \(right\): 0x1800.5 reads 0x0 after writing 0x14"):
            await b.driver.start(b.sink)
    finally:
        await close(b)


async def test_a_missing_node_fails_start_for_want_of_a_boot_up() -> None:
    """No node 3 on the bus: start raises DeviceTimeout about the missing boot-up message."""
    b = await bench(start=False, nodes=(2,))
    try:
        with pytest.raises(DeviceTimeout, match=r"node 3 .*no boot-up"):
            await b.driver.start(b.sink)
    finally:
        await close(b)


async def test_sync_mode_publishes_one_snapshot_per_cycle() -> None:
    """With SYNC, the drives send on SYNC and each publish carries both drives' TPDOs of one cycle."""
    b = await bench(sync=0.01)
    try:
        assert b.sim[2].raw(0x1800, 2) == 1
        await enable(b)
        b.sink.calls.clear()
        await until(lambda: len(b.sink.calls) >= 5, 3, "five snapshots")
        cycle_keys = {"left.velocity", "right.velocity", "left.position", "right.position"}
        full = [call for call in b.sink.calls if cycle_keys <= call.keys()]
        assert len(full) >= 5
        assert b.net.syncs_sent > 5 and b.sim[2].syncs > 5
    finally:
        await close(b)


async def test_cyclic_synchronous_velocity_mode_takes_rpdos_on_sync() -> None:
    """Mode 9 with SYNC: 0x6060 is 9, RPDO1 is synchronous (type 1), and the wheels follow the command."""
    b = await bench(sync=0.01, options={"mode": 9})
    try:
        assert b.sim[2].raw(0x6060, 0) == 9 and b.sim[2].raw(0x1400, 2) == 1 and b.sim[3].raw(0x1801, 2) == 1
        await enable(b)
        assert await b.driver.command("wheel_cmd", {"left": 1.0, "right": 2.0}) is Result.APPLIED
        await until(lambda: abs(b.sink.values["left.velocity"] - 1.0) < 0.05
                    and abs(b.sink.values["right.velocity"] - 2.0) < 0.05, 3, "each wheel at its speed")
    finally:
        await close(b)


async def test_a_third_party_eds_works_the_same() -> None:
    """A vendor EDS (four PDOs each, other spellings, extra objects) boots and drives alike."""
    b = await bench(eds=ACME, options={"drives": (NodeSpec("left", 2, ACME), NodeSpec("right", 3, ACME, True))})
    try:
        assert b.sim[2].raw(0x1A00, 1) == 0x60410010
        assert b.sim[2].raw(0x1803, 1) & 0x80000000 and b.sim[2].raw(0x1403, 1) & 0x80000000
        await enable(b)
    finally:
        await close(b)


async def test_sdo_polled_fields_and_single_drive_profile() -> None:
    """cia402_drive: one drive under role `drive`; an SDO-polled value arrives scaled at each cycle."""
    opts = {"drives": (NodeSpec("drive", 5),), "sdo": (SdoPoll("bus_voltage", "drive", 0x6079, 0, 0.001),)}
    b = await bench(options=opts, nodes=(5,), kind="cia402_drive")
    try:
        await b.driver.cycle()
        assert b.sink.values["sdo.bus_voltage"] == pytest.approx(48.0)
        await enable(b)
        await b.driver.command("drive_cmd", {"drive.velocity": 2.0})
        await until(lambda: abs(float(b.sink.values["drive.velocity"]) - 2.0) < 0.05, 3, "at 2 rad/s")
    finally:
        await close(b)


async def test_a_drive_stops_by_itself_when_gatewayd_heartbeat_stops(rig: Bench) -> None:
    """The drive's heartbeat consumer (0x1016) watches gatewayd: no heartbeat, the drive faults (0x8130)."""
    await enable(rig)
    await rig.driver.command("wheel_cmd", {"linear": 0.5, "angular": 0.0})
    await until(lambda: rig.sim[2].model.velocity > 1000, 3, "moving")
    await until(lambda: rig.sim[2].watching and rig.sim[3].watching, 3, "both consumers armed by a heartbeat")
    await rig.driver.close()
    await rig.net.close()  # gatewayd gone without a word
    await until(lambda: rig.sim[2].model.state.value == "fault" and rig.sim[3].model.state.value == "fault", 3,
                "both drives faulted by their consumers")
    assert rig.sim[2].model.error_code == 0x8130
