"""The four shipped profiles end to end: a real gatewayd on a map of profile devices against their simulators.

The I/O module and the zone selector share one RTU line (a pty, units 3 and 4 as in the issue's map); the
HC10 and the conveyor PLC are Modbus TCP servers on loopback. Every device takes `prefix: t<suffix>_` (the
conveyor `line1_<suffix>_`), so segment names are unique per test. The last section checks the simulators'
own rules (the ones their register-map docs promise) without the daemon.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Awaitable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from gatewayd.codecs.modbus import ReadRequest, WriteRequest, pack_raw
from gatewayd.ctl import write
from gatewayd.drivers.modbus_rtu import ModbusRtuDriver
from gatewayd.drivers.modbus_tcp import ModbusTcpDriver
from gatewayd.errors import DeviceError
from gatewayd.model import ModbusRtuBus, ModbusTcpBus, Parity, Table
from tests.rig import Rig, until
from tools.sim import conveyor, hc10
from tools.sim.conveyor import ConveyorSim
from tools.sim.hc10 import Hc10Model, Hc10Sim
from tools.sim.io8 import WATCHDOG_REGISTER, Io8Model, Io8Sim, ModuleLine
from tools.sim.zones import ZoneModel

pytestmark = pytest.mark.timeout(30)

SHM = 'gateway:\n  shm: {{mode: "0660", group: null, lock_timeout: 50ms}}\n'

LINE_MAP = SHM + """
buses:
  rs485: {{kind: modbus_rtu, device: "{link}", baudrate: 115200, parity: N, stopbits: 1, timeout: 100ms,
          backoff: {{min: 50ms, max: 200ms}}}}
devices:
  io1:   {{bus: rs485, unit_id: 3, profile: modbus_io_8di8do, poll: 20ms, prefix: "t{sfx}_", deadman: {io_deadman}}}
  zones: {{bus: rs485, unit_id: 4, profile: safety_zone_selector, prefix: "t{sfx}_", deadman: {zone_deadman}}}
"""

IO_TCP_MAP = SHM + """
buses:
  io: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 300ms}}
devices:
  io1: {{bus: io, unit_id: 1, profile: modbus_io_8di8do, poll: 200ms, watchdog_ms: 50, deadman: 10s,
        prefix: "t{sfx}_"}}
"""

HC10_MAP = SHM + """
buses:
  arm: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  hc10: {{bus: arm, unit_id: 1, profile: yaskawa_hc10_modbus, poll: 20ms, prefix: "t{sfx}_", deadman: 30s}}
"""

CONVEYOR_MAP = SHM + """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 300ms}}
devices:
  conveyor: {{bus: plc, unit_id: 1, profile: conveyor_plc_modbus, poll: 50ms, prefix: "line1_{sfx}_",
             deadman: 10s, overrides: {{conveyor_state: {{belt_speed: {{scale: 0.001}}}}}}}}
"""


def name(rig: Rig, base: str) -> str:
    """A profile segment's name with the test's prefix."""
    return f"t{rig.sfx}_{base}"


def seg(rig: Rig, device: str, base: str) -> dict[str, Any]:
    state: dict[str, Any] = rig.dump(device)["segments"][name(rig, base)]
    return state


def value(rig: Rig, device: str, base: str, field: str) -> Any:
    return seg(rig, device, base)["fields"][field]["value"]


def good(rig: Rig, device: str, base: str) -> bool:
    return bool(seg(rig, device, base)["quality"] == "GOOD")


async def ctl_write(rig: Rig, segment: str, *assignments: str) -> int:
    """`gatewayctl write` in-process (it advances the writer sequence and awaits the daemon's verdict), on a
    thread so the simulators on this loop keep answering."""
    return await asyncio.to_thread(write.run, rig.config, segment, list(assignments), 5.0)


async def equals(value: Awaitable[object], expected: object) -> bool:
    return await value == expected


def fired(rig: Rig, segment: str) -> bool:
    return any(e.get("event") == "deadman fired" and e.get("segment") == segment for e in rig.events())


# ---------------------------------------------------------------------------------------------------------------
# The I/O module and the zone selector on one RTU line


@dataclass
class Line:
    sim: ModuleLine
    io: Io8Model
    zones: ZoneModel
    link: Path


@pytest.fixture
async def line(tmp_path: Path) -> AsyncIterator[Line]:
    link = tmp_path / "ttyRTU"
    bus = ModbusRtuBus("rs485", str(link), baudrate=115200, parity=Parity.NONE)
    io, zones = Io8Model(), ZoneModel()
    async with ModuleLine(bus, {3: io, 4: zones}) as sim:
        yield Line(sim, io, zones, link)


def line_rig(tmp_path: Path, line: Line, io_deadman: str = "10s", zone_deadman: str = "10s") -> Rig:
    return Rig(tmp_path, LINE_MAP, link=line.link, io_deadman=io_deadman, zone_deadman=zone_deadman)


async def coils(sim: ModuleLine, unit: int) -> tuple[int, ...]:
    return await sim.get_words(Table.COIL, 0, 8, unit=unit)


async def test_io8_rtu_watchdog_set_at_startup_and_again_after_the_line_returns(tmp_path: Path, line: Line) -> None:
    """Two modules on one pty: watchdogs written at startup; line pulled: outputs drop; back: watchdog re-set,
    outputs restored."""
    line.io.set_input(1, True)
    async with line_rig(tmp_path, line) as rig:
        await until(lambda: good(rig, "io1", "io_state") and value(rig, "io1", "io_state", "di1") is True,
                    what="inputs of unit 3 in io_state")
        await until(lambda: good(rig, "zones", "zone_state"), what="unit 4 polled on the same line")
        assert line.io.watchdog_writes == [500] and line.zones.watchdog_writes == [300]
        assert await line.sim.get_words(Table.HOLDING, WATCHDOG_REGISTER, unit=3) == (500,)
        assert await ctl_write(rig, name(rig, "io_cmd"), "do0=true", "do5=true") == 0
        assert await coils(line.sim, 3) == (1, 0, 0, 0, 0, 1, 0, 0)
        await until(lambda: value(rig, "io1", "io_state", "do5") is True, what="output image read back")

        line.sim.unplug()
        await until(lambda: line.io.expired and line.io.outputs == 0, 3.0, "the module's watchdog to drop outputs")
        await until(lambda: seg(rig, "io1", "io_state")["quality"] == "COMM_LOST", what="COMM_LOST")
        # Meanwhile the module is power-cycled: its (volatile) watchdog setting is gone.
        line.io.power_up(asyncio.get_running_loop().time())
        await until(lambda: equals(line.sim.get_words(Table.HOLDING, WATCHDOG_REGISTER, unit=3), (0,)),
                    what="the watchdog register back at 0")

        before = len(line.io.output_history)
        line.sim.plug()
        await until(lambda: line.io.watchdog_writes == [500, 500], 5.0, "the watchdog written again")
        assert await line.sim.get_words(Table.HOLDING, WATCHDOG_REGISTER, unit=3) == (500,)
        await until(lambda: line.zones.watchdog_writes == [300, 300], what="unit 4's watchdog written again")
        # The level command was replayed after the safe values (the deadman did not fire).
        await until(lambda: good(rig, "io1", "io_state") and value(rig, "io1", "io_state", "do0") is True,
                    what="outputs restored")
        assert await coils(line.sim, 3) == (1, 0, 0, 0, 0, 1, 0, 0)
        assert value(rig, "io1", "io_state", "watchdog_expired") is False
        await line.sim.settled()
        restored = line.io.output_history[before:]
        assert restored[0] == 0 and restored[-1] == 0b100001  # safe values first, then the command


async def test_io8_rtu_gatewayctl_write_reaches_coils_and_deadman_switches_off(tmp_path: Path, line: Line) -> None:
    """`gatewayctl write` sets coils of unit 3 (APPLIED, writer seq advanced); 300 ms quiet: every output off."""
    async with line_rig(tmp_path, line, io_deadman="300ms") as rig:
        await until(lambda: good(rig, "io1", "io_state"), what="daemon polling")
        await line.sim.settled()
        assert line.io.output_history == [0]  # the safe values went out at startup
        assert await ctl_write(rig, name(rig, "io_cmd"), "do2=true", "do7=true") == 0
        await line.sim.settled()
        cmd = seg(rig, "io1", "io_cmd")
        assert cmd["result"] == "APPLIED" and cmd["writer_seq"] >= 1
        assert 0b10000100 in line.io.output_history
        await until(lambda: line.io.outputs == 0 and fired(rig, name(rig, "io_cmd")), 3.0, "deadman: outputs off")
        assert line.io.output_history[-1] == 0
        await until(lambda: value(rig, "io1", "io_state", "do7") is False, what="outputs off in io_state")
        assert line.io.expired is False  # the deadman, not the watchdog, switched them off


async def test_zones_rtu_field_request_refusal_and_deadman_to_largest(tmp_path: Path, line: Line) -> None:
    """A field request reaches the module (the scanner switches); code 5 is REFUSED; quiet ROS: field 0."""
    line.zones.obstacle = 1.5  # inside the largest field (2.0 m), outside field 2's (0.6 m protective, 1.0 m warning)
    async with line_rig(tmp_path, line, zone_deadman="1s") as rig:
        await until(lambda: good(rig, "zones", "zone_state"), what="daemon polling")
        assert value(rig, "zones", "zone_state", "scanner_ok") is True
        assert value(rig, "zones", "zone_state", "protective_clear") is False
        assert await ctl_write(rig, name(rig, "zone_request"), "field=2") == 0
        await line.sim.settled()
        assert line.zones.code == 2 and line.zones.active == line.zones.fields[2]

        def switched() -> bool:
            state = seg(rig, "zones", "zone_state")["fields"]
            return bool(state["requested_field"]["value"] == 2 and state["protective_clear"]["value"]
                        and state["warning_clear"]["value"])

        await until(switched, what="field 2 requested and the scanner clear")
        history = list(line.zones.output_history)
        assert await ctl_write(rig, name(rig, "zone_request"), "field=5") == 1
        await line.sim.settled()
        assert seg(rig, "zones", "zone_request")["result"] == "REFUSED"
        assert line.zones.output_history == history and line.zones.code == 2  # never reached the module
        await until(lambda: line.zones.code == 0 and fired(rig, name(rig, "zone_request")), 3.0, "largest field")
        await until(lambda: value(rig, "zones", "zone_state", "requested_field") == 0, what="field 0 read back")
        assert value(rig, "zones", "zone_state", "protective_clear") is False


# ---------------------------------------------------------------------------------------------------------------
# The I/O module over TCP


async def test_io8_tcp_watchdog_shorter_than_the_poll_shows_as_expired(tmp_path: Path) -> None:
    """A 50 ms watchdog polled every 200 ms: the module drops the output between polls, io_state says why, and
    gatewayd restores the outputs because the profile marks that bit `restores_outputs`."""
    async with Io8Sim() as sim, Rig(tmp_path, IO_TCP_MAP, port=sim.port) as rig:
        await until(lambda: good(rig, "io1", "io_state"), what="daemon polling")
        assert sim.model.watchdog_writes == [50]
        assert await ctl_write(rig, name(rig, "io_cmd"), "do3=true") == 0
        await sim.settled()
        assert 0b1000 in sim.model.output_history
        await until(lambda: value(rig, "io1", "io_state", "watchdog_expired") is True, 3.0, "watchdog_expired")
        assert value(rig, "io1", "io_state", "do3") is False
        # `restores_outputs`: the expired bit makes gatewayd restore the module: watchdog, safe values, then the
        # standing command again, so the segment's APPLIED stays true to the outputs.
        await until(lambda: sim.model.output_history.count(0b1000) >= 2 and len(sim.model.watchdog_writes) >= 2,
                    3.0, "outputs restored after the module dropped them")
        assert any(e.get("event") == "device dropped its outputs; restoring them" for e in rig.events())


# ---------------------------------------------------------------------------------------------------------------
# The HC10 arm


async def test_hc10_command_handshake_and_no_replay_across_reconnect(tmp_path: Path) -> None:
    """A command block with cmd_id 7 is accepted, then done (in hc10_status); after a reconnect it is not
    written again, and a new id still works."""
    async with Hc10Sim(tick=0.02) as arm, Rig(tmp_path, HC10_MAP, port=arm.port) as rig:
        # The safe values went out at startup; the controller takes them at its next cycle.
        await until(lambda: good(rig, "hc10", "hc10_status") and value(rig, "hc10", "hc10_status", "hold") is True,
                    what="daemon polling, arm held")
        assert await ctl_write(rig, name(rig, "hc10_cmd"), "servo_on=true", "speed_override=50", "hold=false") == 0
        await until(lambda: value(rig, "hc10", "hc10_status", "servo_on") is True, what="servos on")
        assert await ctl_write(rig, name(rig, "hc10_motion"), "cmd_action=1", "cmd_target=1.5,0,0,0,0,0",
                               "cmd_id=7") == 0

        def status() -> dict[str, Any]:
            return {k: v["value"] for k, v in seg(rig, "hc10", "hc10_status")["fields"].items()}

        await until(lambda: status()["accepted_id"] == 7 and status()["cmd_state"] == hc10.EXECUTING
                    and status()["busy"], what="command 7 accepted and busy")
        assert status()["done_id"] == 0
        await until(lambda: status()["done_id"] == 7 and status()["cmd_state"] == hc10.DONE, 5.0, "command 7 done")
        state = {k: v["value"] for k, v in seg(rig, "hc10", "hc10_state")["fields"].items()}
        assert state["joints"][0] == pytest.approx(1.5, abs=1e-6) and state["joints"][1:] == [0.0] * 5
        pose = hc10.tcp_pose([1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
        assert [state["tcp"][k] for k in ("x", "y", "z", "rx", "ry", "rz")] == pytest.approx(pose, abs=1e-6)
        assert math.hypot(pose[0], pose[1]) == pytest.approx(0.662)  # reach at L = U = B = 0
        assert arm.cmd_id_writes == [7]

        await arm.stop()
        await until(lambda: seg(rig, "hc10", "hc10_status")["quality"] == "COMM_LOST", what="COMM_LOST")
        # The controller reboots: it forgets the last id and the arm is back at home. A replayed block would
        # start the motion again.
        arm.model.accepted_id, arm.model.joints = 0, [0.0] * 6
        await arm.set(hc10.HOLD, 7)  # a marker the gateway's restore (safe hold, then the replayed level) overwrites
        await arm.start()
        await until(lambda: good(rig, "hc10", "hc10_status"), 5.0, "GOOD after reconnect")
        await until(lambda: equals(arm.get(hc10.HOLD), 0), what="level commands restored (hold released)")
        polls = (await rig.status())["devices"]["hc10"]["polls"]

        async def later() -> bool:
            return bool((await rig.status())["devices"]["hc10"]["polls"] > polls + 10)

        await until(later, what="polls after the reconnect")
        assert arm.cmd_id_writes == [7]  # `once`: the command block was never written again
        assert arm.model.goal is None and arm.model.joints == [0.0] * 6

        assert await ctl_write(rig, name(rig, "hc10_motion"), "cmd_action=3", "cmd_id=8") == 0
        await until(lambda: status()["done_id"] == 8 and status()["cmd_state"] == hc10.DONE, what="command 8 done")
        assert arm.cmd_id_writes == [7, 8]


# ---------------------------------------------------------------------------------------------------------------
# The conveyor PLC


async def test_conveyor_prefix_override_scale_and_packing_handshake(tmp_path: Path) -> None:
    """Prefixed segments; the belt_speed override scales the raw value; setpoint clamped; packing counted once."""
    async with ConveyorSim(tick=None) as plc, Rig(tmp_path, CONVEYOR_MAP, port=plc.port) as rig:
        prefix = f"line1_{rig.sfx}_"
        assert sorted(s.name for _, s in rig.config.segments()) == [prefix + "conveyor_cmd", prefix + "conveyor_state"]

        def state(field: str) -> Any:
            return rig.dump("conveyor")["segments"][prefix + "conveyor_state"]["fields"][field]["value"]

        await plc.set(conveyor.BELT_SPEED, 1250.0)  # a PLC reporting mm/s: the override's scale makes it m/s
        await until(lambda: state("belt_speed") == pytest.approx(1.25), what="scaled belt speed")
        assert state("label") == "CONVEYOR-01" and state("temperature") == pytest.approx(25.0)

        assert await ctl_write(rig, prefix + "conveyor_cmd", "speed_setpoint=9") == 0
        assert await plc.get(conveyor.SPEED_SETPOINT) == 2.5  # the profile's max_speed
        assert rig.dump("conveyor")["segments"][prefix + "conveyor_cmd"]["result"] == "CLAMPED"

        plc.model.parts = [plc.model.length]  # a part waits at the station
        await plc.publish()
        await until(lambda: state("part_present") is True, what="part_present")
        assert await ctl_write(rig, prefix + "conveyor_cmd", "packing_done=true") == 0
        await plc.settled()
        await until(lambda: state("parts_count") == 1 and state("part_present") is False, what="part packed")


# ---------------------------------------------------------------------------------------------------------------
# The simulators' own rules, without the daemon


async def test_io8_line_map_watchdog_ignores_broadcasts_and_clears_on_output_write(tmp_path: Path) -> None:
    """On the line: identity registers, exception 2 off the map; broadcasts do not feed the watchdog; an output
    write after expiry clears watchdog_expired."""
    bus = ModbusRtuBus("line", str(tmp_path / "tty"), baudrate=115200, parity=Parity.NONE, turnaround=0.01)
    io = Io8Model()
    async with ModuleLine(bus, {3: io}) as sim:
        driver = ModbusRtuDriver(bus)
        await driver.connect()
        try:
            image = await driver.read(3, [ReadRequest(Table.INPUT, 8, 2)], timeout=0.5)
            assert (image[(Table.INPUT, 8)], image[(Table.INPUT, 9)]) == (0x0808, 0x0102)
            with pytest.raises(DeviceError) as refused:
                await driver.read(3, [ReadRequest(Table.INPUT, 3, 1)], timeout=0.5)
            assert refused.value.code == 2
            await driver.write(3, [WriteRequest(Table.HOLDING, WATCHDOG_REGISTER, (200,), single=True),
                                   WriteRequest(Table.COIL, 0, (1, 1))], timeout=0.5)
            await sim.settled()
            assert io.outputs == 0b11 and io.watchdog_ms == 200
            loop = asyncio.get_running_loop()
            end = loop.time() + 0.6
            while loop.time() < end and not io.expired:  # broadcasts only, for longer than the watchdog
                await driver.write(0, [WriteRequest(Table.COIL, 4, (1,), single=True)], timeout=0.5)
            assert io.expired and io.outputs == 0
            await driver.write(3, [WriteRequest(Table.COIL, 2, (1,), single=True)], timeout=0.5)
            await sim.settled()
            assert not io.expired and io.outputs == 0b100
        finally:
            await driver.close()


def test_zones_model_unknown_code_is_a_scanner_fault() -> None:
    """A code with no field set (or a failed scanner) reads scanner not ok and both fields not clear."""
    zones = ZoneModel(obstacle=2.5)
    zones.power_up(0.0)
    assert zones.inputs & 0b111 == 0b101  # field 0: 2.5 m is inside the warning field, outside the protective one
    zones.write(Table.HOLDING, 0, (5,))
    assert zones.code == 5 and zones.active is None and zones.inputs & 0b111 == 0
    zones.write(Table.HOLDING, 0, (3,))
    assert zones.inputs & 0b111 == 0b111
    zones.fault = True
    zones.step(0.1)
    assert zones.inputs & 0b111 == 0


def test_hc10_command_block_states() -> None:
    """Rejections (no alarm raised), replacement without a done_id, completion, and the three abort causes."""
    arm = Hc10Model()
    target = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
    arm.submit(1, hc10.MOVE, 0, target)  # servos off
    assert (arm.accepted_id, arm.done_id, arm.cmd_state, arm.cmd_error, arm.alarm) == (1, 1, hc10.REJECTED, 4100, 0)
    arm.servo_request, arm.override = True, 100
    arm.step(0.02)
    for cmd_id, action, job, error in ((2, hc10.RUN_JOB, 0, 4102), (3, 9, 0, 4103), (4, hc10.MOVE, 0, 4101)):
        arm.submit(cmd_id, action, job, [4.0] * 6)
        assert (arm.done_id, arm.cmd_state, arm.cmd_error) == (cmd_id, hc10.REJECTED, error)
    arm.submit(5, hc10.MOVE, 0, target)
    assert arm.executing and arm.status >> hc10.BUSY_BIT & 1
    arm.submit(6, hc10.RUN_JOB, 2, [])  # replaces 5, which never gets a done_id
    assert (arm.accepted_id, arm.done_id, arm.cmd_state) == (6, 4, hc10.EXECUTING)
    for _ in range(100):
        arm.step(0.02)
    assert (arm.done_id, arm.cmd_state) == (6, hc10.DONE) and arm.joints == list(hc10.JOBS[2])
    for cause, error in (("estop", 4104), ("legacy", 4105), ("alarm", 4101)):
        arm.submit(arm.accepted_id + 1, hc10.RUN_JOB, 1, [])
        if cause == "estop":
            arm.estop = True
            arm.step(0.02)
            arm.estop = False
            arm.step(0.02)
        else:
            arm.start(3 if cause == "legacy" else 0, [4.0] * 6)
        assert (arm.done_id, arm.cmd_state, arm.cmd_error) == (arm.accepted_id, hc10.ABORTED, error), cause
    assert arm.alarm == 4101  # only the legacy start raised the alarm


async def test_hc10_sim_takes_a_changed_id_only() -> None:
    """Writing cmd_id again with the same value, or 0, submits nothing; a new id does."""
    async with Hc10Sim(tick=None) as sim:
        driver = ModbusTcpDriver(ModbusTcpBus("arm", "127.0.0.1", sim.port, timeout=1.0))
        await driver.connect()
        try:
            for i, cmd_id in enumerate((7, 7, 0, 8)):
                block = pack_raw(hc10.CMD_ACTION, hc10.STOP) + pack_raw(hc10.CMD_ID, cmd_id)
                await driver.write(1, [WriteRequest(Table.HOLDING, hc10.CMD_ACTION.address, block[:1]),
                                       WriteRequest(Table.HOLDING, hc10.CMD_ID.address, block[1:])])
                await sim.settled()
                if i == 0:
                    assert (sim.model.done_id, sim.model.cmd_state) == (7, hc10.DONE)
                    sim.model.done_id = 0  # so that a second submission of 7 would show
                elif i < 3:
                    assert sim.model.done_id == 0
            assert sim.cmd_id_writes == [7, 7, 0, 8]
            assert (sim.model.accepted_id, sim.model.done_id) == (8, 8)
        finally:
            await driver.close()


async def test_rtu_mute_unit_backed_off_alone_and_status_shows_the_line(tmp_path: Path, line: Line) -> None:
    """Unit 4 goes mute: only it is backed off (COMM_LOST after its misses), unit 3 keeps its poll rate, and
    `status` shows the line's utilisation, transactions/s and the timeouts per unit; CRC errors are counted."""
    async with line_rig(tmp_path, line) as rig:
        await until(lambda: good(rig, "io1", "io_state") and good(rig, "zones", "zone_state"), what="both polling")
        line.sim.mute_units = {4}
        await until(lambda: seg(rig, "zones", "zone_state")["quality"] == "COMM_LOST", 10.0, "unit 4 lost")
        seq = seg(rig, "io1", "io_state")["seq"]
        # The mute unit is backed off on its own and costs io1 at most one timeout per try: over a 2 s window
        # io1 loses no more polls than the line time those timeouts took (plus one poll of slack).
        before = (await rig.status())["buses"]["rs485"]["traffic"]["timeouts"].get("4", 0)
        await asyncio.sleep(2.0)  # the measurement window itself: samples counted over a fixed time
        gained = seg(rig, "io1", "io_state")["seq"] - seq
        after = (await rig.status())["buses"]["rs485"]["traffic"]["timeouts"].get("4", 0)
        period, timeout = 0.020, 0.100  # io1's poll and the line's timeout in LINE_MAP
        assert gained >= (2.0 - (after - before) * timeout) / period - 5, (gained, after - before)
        # While unit 4's request holds the line for its 100 ms timeout, io1's sample outlives its 60 ms
        # stale_after and honestly reads STALE; it is GOOD again as soon as its next read lands.
        await until(lambda: good(rig, "io1", "io_state"), what="io1 GOOD between unit 4's tries")
        history = list(line.io.output_history)
        failures = [e for e in rig.events() if e.get("device") == "io1" and e.get("event") == "device failed"]
        line.sim.corrupt_next(1)
        status = await rig.status()
        bus = status["buses"]["rs485"]
        traffic = bus["traffic"]
        assert traffic["timeouts"].get("4", 0) >= 3 and "3" not in traffic["timeouts"]
        assert 0 < traffic["utilisation"] < 1 and traffic["transactions_per_s"] > 10
        assert status["devices"]["io1"]["state"] == "GOOD"

        async def corrupt_counted() -> bool:
            t = (await rig.status())["buses"]["rs485"]["traffic"]
            return bool(t["crc_errors"] >= 1)

        await until(corrupt_counted, 3.0, "the corrupted reply counted")
        seq = seg(rig, "io1", "io_state")["seq"]
        await until(lambda: seg(rig, "io1", "io_state")["seq"] > seq + 5, 3.0, "io1 polling after the bad reply")
        # One corrupt reply is a miss, not a loss of contact: no safe values, no output toggling, no failure.
        assert line.io.output_history == history
        assert [e for e in rig.events() if e.get("device") == "io1" and e.get("event") == "device failed"] == failures
        await until(lambda: good(rig, "io1", "io_state"), what="io1 GOOD (a lone miss only ages the data)")
        line.sim.mute_units = set()
        await until(lambda: good(rig, "zones", "zone_state"), 10.0, "unit 4 back")


BROADCAST_MAP = SHM + """
buses:
  rs485: {{kind: modbus_rtu, device: "{link}", baudrate: 115200, parity: N, stopbits: 1, timeout: 100ms,
          turnaround: 20ms}}
devices:
  all_modules:
    bus: rs485
    unit_id: 0
    poll: 50ms
    segments:
      t{sfx}_all_cmd:
        direction: to_device
        fields:
          lamp: {{type: BOOL, to: {{coil: 7}}}}
"""


async def test_broadcast_command_reaches_every_module_on_the_line(tmp_path: Path, line: Line) -> None:
    """A unit-0 device's command is one broadcast frame: both modules switch DO7, no reply is awaited."""
    async with Rig(tmp_path, BROADCAST_MAP, link=line.link) as rig:
        segment = f"t{rig.sfx}_all_cmd"
        # A broadcast address never answers: nothing but a write sent proves the line (no GOOD before one).
        await until(lambda: rig.dump("all_modules")["segments"][segment]["quality"] == "NOT_YET", what="line up")
        assert await ctl_write(rig, segment, "lamp=true") == 0
        await until(lambda: line.io.outputs & 0x80 and line.zones.outputs & 0x80, 3.0, "DO7 on both modules")
        await until(lambda: rig.dump("all_modules")["segments"][segment]["quality"] == "GOOD", what="sent: GOOD")
        traffic = (await rig.status())["buses"]["rs485"]["traffic"]
        assert traffic["broadcasts"] >= 1 and traffic["timeouts"] == {}
