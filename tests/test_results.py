"""A result code is a promise: APPLIED means the device has that value now (real daemon, real peers).

Modbus cases run against a pymodbus server on loopback; CANopen cases against the drive simulator over slcan on
a pty (tools/sim/cia402.py). Each case failed before the fix it names.
"""

from __future__ import annotations

import asyncio
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gatewayd.ctl import write
from gatewayd.model import Encoding, Register, Table
from tests.rig import REPO, Rig, until
from tests.test_canopen_daemon import start_sim
from tools.sim.server import SimServer

MODBUS_MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          belt_speed: {{type: REAL, from: {{holding: 10, encoding: float32}}}}
      cmd_{sfx}:
        direction: to_device
        deadman: {deadman}
        fields:
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, on_range: clamp,
                           safe: 0}}
          target:         {{type: REAL, to: {{holding: 60, encoding: float32}}, min: -3.14, max: 3.14,
                           on_range: refuse, safe: 0}}
"""

SETPOINT = Register(Table.HOLDING, 40, Encoding.FLOAT32)
TARGET = Register(Table.HOLDING, 60, Encoding.FLOAT32)



def modbus_rig(tmp_path: Path, plc: SimServer, deadman: str = "30s") -> Rig:
    return Rig(tmp_path, MODBUS_MAP, plc=plc.port, deadman=deadman)


async def cmd(rig: Rig, segment: str, *assignments: str) -> int:
    """`gatewayctl write` in-process on a thread: 0 for APPLIED/CLAMPED, 1 otherwise."""
    return await asyncio.to_thread(write.run, rig.config, segment, list(assignments), 5.0)


def result(rig: Rig, device: str, segment: str) -> str:
    return str(rig.dump(device)["segments"][segment]["result"])


async def polling(rig: Rig) -> None:
    await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 10, "the conveyor polled")


@pytest.mark.timeout(60)
async def test_value_refused_by_the_device_is_sent_again_when_re_commanded(tmp_path: Path, plc: SimServer) -> None:
    """Exception 4 to sp=1.5 is DEVICE_ERROR; the same 1.5 re-sent with a new writer sequence once the device is
    healthy reaches the device and only then is APPLIED (it used to be APPLIED with nothing written)."""
    async with modbus_rig(tmp_path, plc) as rig:
        await polling(rig)
        name = rig.name("cmd")
        plc.exception_code = 4
        assert await cmd(rig, name, "speed_setpoint=1.5") == 1
        assert result(rig, "conveyor", name) == "DEVICE_ERROR"
        assert await plc.get(SETPOINT) == 0.0
        plc.exception_code = None
        await polling(rig)
        assert await cmd(rig, name, "speed_setpoint=1.5") == 0
        assert result(rig, "conveyor", name) == "APPLIED"
        assert await plc.get(SETPOINT) == 1.5


@pytest.mark.timeout(60)
async def test_clamped_value_re_sent_is_answered_clamped_every_time(tmp_path: Path, plc: SimServer) -> None:
    """speed_setpoint 3.0 (max 2.5, clamp) re-sent with new sequences: CLAMPED on every advance, never APPLIED."""
    async with modbus_rig(tmp_path, plc) as rig:
        await polling(rig)
        name = rig.name("cmd")
        for _ in range(4):
            assert await cmd(rig, name, "speed_setpoint=3.0") == 0
            assert result(rig, "conveyor", name) == "CLAMPED"
        assert await plc.get(SETPOINT) == 2.5
        status = await rig.status()
        assert status["devices"]["conveyor"]["clamped"] >= 1


@pytest.mark.timeout(60)
async def test_real_maximum_is_compared_as_a_real(tmp_path: Path, plc: SimServer) -> None:
    """A REAL field's own maximum (3.14, held as 3.1400001 in float32) is APPLIED, not refused as out of range;
    a value above it is still refused."""
    async with modbus_rig(tmp_path, plc) as rig:
        await polling(rig)
        name = rig.name("cmd")
        assert await cmd(rig, name, "target=3.14") == 0
        assert result(rig, "conveyor", name) == "APPLIED"
        assert await plc.get(TARGET) == pytest.approx(3.14, abs=1e-6)
        assert await cmd(rig, name, "target=3.15") == 1
        assert result(rig, "conveyor", name) == "REFUSED"
        assert await plc.get(TARGET) == pytest.approx(3.14, abs=1e-6)


@pytest.mark.timeout(60)
async def test_dump_shows_what_the_device_has_after_the_deadman(tmp_path: Path, plc: SimServer) -> None:
    """After the deadman fired, dump says the device holds the safe values (and which), not the writer's 1.2 as
    APPLIED; a new command clears it."""
    async with modbus_rig(tmp_path, plc, deadman="300ms") as rig:
        await polling(rig)
        name = rig.name("cmd")
        assert await cmd(rig, name, "speed_setpoint=1.2") == 0
        seg = rig.dump("conveyor")["segments"][name]
        assert seg["holding_safe"] is False and "device" not in seg["fields"]["speed_setpoint"]
        await until(lambda: rig.dump("conveyor")["segments"][name]["holding_safe"], 5, "the deadman fired")
        assert await plc.get(SETPOINT) == 0.0
        seg = rig.dump("conveyor")["segments"][name]
        assert seg["fields"]["speed_setpoint"] == {"value": pytest.approx(1.2), "unit": None, "device": 0}
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "gatewayd.ctl.main", "--config", str(rig.map_path), "dump", "conveyor",
            stdout=asyncio.subprocess.PIPE, cwd=REPO)
        out, _ = await asyncio.wait_for(proc.communicate(), 20)
        text = out.decode()
        assert "THE DEVICE HOLDS THE SAFE VALUES" in text and "(device has 0)" in text, text
        assert await cmd(rig, name, "speed_setpoint=1.2") == 0
        assert rig.dump("conveyor")["segments"][name]["holding_safe"] is False
        assert await plc.get(SETPOINT) == pytest.approx(1.2)


# -- CANopen drives --------------------------------------------------------------------------------------------

CAN_MAP = """\
gateway:
  control_socket: {socket}
buses:
  can0: {{kind: canopen, interface: slcan, channel: {link}, bitrate: 1000000, timeout: 300ms}}
devices:
  wheels:
    bus: can0
    profile: diff_drive
    prefix: wheel_{sfx}
    drives: {{left: {{node: 2, eds: drives/{eds}}}, right: {{node: 3, eds: drives/{eds}, invert: true}}}}
    wheel_radius: 0.1
    track_width: 0.5
    gear_ratio: 20
    encoder_cpr: 4096
    deadman: {deadman}
    poll: 50ms
"""
SHIPPED_EDS = REPO / "gatewayd" / "data" / "drives" / "servo.eds"


@pytest.fixture
def drive_sim(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """The two-drive simulator behind an slcan pty (SIGUSR1 faults node 2, the left drive)."""
    link = tmp_path / "slcan0"
    proc = start_sim(link)
    try:
        yield proc, link
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def drives(drive_sim: tuple[subprocess.Popen[bytes], Path]) -> Path:
    return drive_sim[1]


def can_rig(tmp_path: Path, link: Path, *, deadman: str = "1500ms", eds: Path = SHIPPED_EDS) -> Rig:
    (tmp_path / "drives").mkdir(exist_ok=True)
    shutil.copy(eds, tmp_path / "drives" / eds.name)
    return Rig(tmp_path, CAN_MAP, socket=tmp_path / "control.sock", link=link, deadman=deadman, eds=eds.name)


def wheel(rig: Rig, name: str) -> Any:
    return rig.dump("wheels")["segments"][f"{rig.name('wheel')}_state"]["fields"][name]["value"]


async def booted(rig: Rig) -> None:
    await until(lambda: all(s["quality"] == "GOOD" for s in rig.dump("wheels")["segments"].values())
                and wheel(rig, "left_state") == "switch_on_disabled", 15, "the drives booted")


async def enable(rig: Rig) -> None:
    assert await cmd(rig, f"{rig.name('wheel')}_ctl", "enable=true") == 0
    await until(lambda: wheel(rig, "enabled") in (True, 1), 5, "both drives enabled")


async def hold_twist(rig: Rig, linear: str, until_cond: Any, what: str, timeout: float = 8.0) -> list[int]:
    """Re-send the same twist with new writer sequences, as a ROS node publishing cmd_vel does, until
    `until_cond()`; the return codes of every write."""
    codes: list[int] = []

    async def resend() -> None:
        while True:
            codes.append(await cmd(rig, f"{rig.name('wheel')}_cmd", f"linear={linear}", "angular=0"))

    sender = asyncio.create_task(resend())
    try:
        await until(until_cond, timeout, what)
    finally:
        sender.cancel()
        await asyncio.gather(sender, return_exceptions=True)
    return codes


@pytest.mark.timeout(90)
async def test_twist_refused_before_enable_is_applied_once_enabled(tmp_path: Path, drives: Path) -> None:
    """A constant twist published before the drives are enabled is REFUSED (counted); after `enable`, the same
    twist with new sequences reaches the drives (it used to stay APPLIED at target 0 until the value changed)."""
    async with can_rig(tmp_path, drives) as rig:
        await booted(rig)
        name = f"{rig.name('wheel')}_cmd"
        assert await cmd(rig, name, "linear=0.1", "angular=0") == 1
        assert result(rig, "wheels", name) == "REFUSED"
        assert (await rig.status())["devices"]["wheels"]["refused"] >= 1
        await enable(rig)
        # `enable` again: the once field already holds true, so no edge and nothing sent, and the write says so.
        assert await cmd(rig, f"{rig.name('wheel')}_ctl", "enable=true") == 1
        await hold_twist(rig, "0.1", lambda: abs(wheel(rig, "left_velocity") - 1.0) < 0.05
                         and abs(wheel(rig, "right_velocity") - 1.0) < 0.05, "both wheels at 1 rad/s")
        assert result(rig, "wheels", name) == "APPLIED"


@pytest.mark.timeout(90)
async def test_huge_twist_is_clamped_to_the_drive_limit_and_never_kills_the_task(tmp_path: Path,
                                                                                  drives: Path) -> None:
    """linear=1e6 (no max_wheel_speed in the map) is CLAMPED to the EDS's max profile velocity (0x607F: 204800
    increments/s = 15.7 rad/s at the wheel); linear=1e308 is REFUSED with the wheels set to zero; the task lives
    on and the deadman still stops the drives."""
    async with can_rig(tmp_path, drives, deadman="400ms") as rig:
        await booted(rig)
        await enable(rig)
        name = f"{rig.name('wheel')}_cmd"
        codes = await hold_twist(rig, "1e6", lambda: abs(wheel(rig, "left_velocity") - 15.708) < 0.05,
                                 "the wheels at the EDS limit")
        assert 0 in codes and result(rig, "wheels", name) == "CLAMPED"
        await hold_twist(rig, "1e308", lambda: result(rig, "wheels", name) == "REFUSED"
                         and wheel(rig, "left_velocity") == 0.0, "the overflowing twist refused, wheels at zero")
        status = await rig.status()
        assert not any(e.get("event") == "device task crashed" for e in rig.events())
        assert status["devices"]["wheels"]["refused"] >= 1
        # The task is alive: the deadman (armed by the writes above) fires and halts the drives.
        await until(lambda: (rig.dump("wheels")["segments"][name]["holding_safe"]), 5, "the deadman fired")
        await until(lambda: wheel(rig, "right_state") == "switch_on_disabled", 5, "the quick stop")


def without_speed_limit(tmp_path: Path) -> Path:
    """The shipped EDS less its 0x607F entry: a drive that states no speed limit."""
    text = SHIPPED_EDS.read_text()
    start = text.index("[607F]")
    end = text.index("\n[", start + 1)
    eds = tmp_path / "nolimit.eds"
    eds.write_text(text[:start] + text[end + 1:])
    return eds


@pytest.mark.timeout(90)
async def test_twist_beyond_int32_without_any_limit_is_refused(tmp_path: Path, drives: Path) -> None:
    """With neither max_wheel_speed nor 0x607F/0x6080 in the EDS, a twist whose counts overflow int32 is REFUSED
    and the wheels stop (they used to keep their previous speed while the result said APPLIED)."""
    async with can_rig(tmp_path, drives, eds=without_speed_limit(tmp_path)) as rig:
        await booted(rig)
        await enable(rig)
        name = f"{rig.name('wheel')}_cmd"
        await hold_twist(rig, "0.2", lambda: abs(wheel(rig, "left_velocity") - 2.0) < 0.05, "wheels at 2 rad/s")
        await hold_twist(rig, "1e6", lambda: result(rig, "wheels", name) == "REFUSED"
                         and wheel(rig, "left_velocity") == 0.0, "refused and stopped")


@pytest.mark.timeout(90)
async def test_one_drive_faulted_stops_both_instead_of_spinning(
        tmp_path: Path, drive_sim: tuple[subprocess.Popen[bytes], Path]) -> None:
    """The left drive faults while both run at 1 rad/s: the next twist is REFUSED and the right wheel goes to zero
    with it (it used to keep 1 rad/s, the left having refused first: the robot spun, the result said REFUSED)."""
    proc, link = drive_sim
    async with can_rig(tmp_path, link) as rig:
        await booted(rig)
        await enable(rig)
        name = f"{rig.name('wheel')}_cmd"
        await hold_twist(rig, "0.1", lambda: abs(wheel(rig, "right_velocity") - 1.0) < 0.05, "both at 1 rad/s")
        proc.send_signal(signal.SIGUSR1)
        await until(lambda: wheel(rig, "left_state") == "fault", 5, "the left drive's fault")
        await hold_twist(rig, "0.2", lambda: result(rig, "wheels", name) == "REFUSED"
                         and wheel(rig, "right_velocity") == 0.0, "refused, and the right wheel stopped too")


@pytest.mark.timeout(60)
async def test_reload_that_drops_a_command_segment_writes_its_safe_values(tmp_path: Path, plc: SimServer) -> None:
    """SIGHUP with a map that drops the command segment of a device: that segment's command (1.5, with a 30 s
    deadman nobody will run any more) is replaced by its safe value (it used to stand unguarded)."""
    async with modbus_rig(tmp_path, plc) as rig:
        await polling(rig)
        assert await cmd(rig, rig.name("cmd"), "speed_setpoint=1.5") == 0
        assert await plc.get(SETPOINT) == 1.5
        without_cmd = MODBUS_MAP[:MODBUS_MAP.index("      cmd_{sfx}:")]
        rig.write_map(without_cmd, plc=plc.port)
        rig.signal(signal.SIGHUP)
        await until(lambda: any(e.get("event") == "map reloaded" for e in rig.events()), 10, "the reload")
        await until(lambda: _setpoint_is(plc, 0.0), 5, "the dropped segment's safe value at the PLC")


async def _setpoint_is(plc: SimServer, value: float) -> bool:
    return await plc.get(SETPOINT) == value
