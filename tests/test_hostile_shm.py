"""/dev/shm is world-writable: whatever a local user puts at a segment's names costs that segment, never the
daemon, another device or a deadman (real daemon, pymodbus server on loopback)."""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest

from gatewayd.model import Table
from tests.rig import Rig, until
from tests.test_results import SETPOINT, cmd
from tools.sim.server import SimServer

MAP = """
gateway:
  shm: {{mode: "0660", group: null, lock_timeout: 50ms}}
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
        fields:
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, safe: 0}}
  meter:
    bus: plc
    poll: 50ms
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          energy: {{type: UDINT, from: {{input: 0, encoding: uint32}}}}
"""
SHM = Path("/dev/shm")



def squat(path: Path) -> None:
    """Put a directory where an object belongs, as any local user can."""
    if path.is_dir():
        return
    path.unlink(missing_ok=True)
    path.mkdir()


def clear(*paths: Path) -> None:
    for path in paths:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


async def polling(rig: Rig, device: str, base: str) -> None:
    """The device's segment is GOOD and its sequence keeps advancing."""
    await until(lambda: rig.segment(device, base)["quality"] == "GOOD", 10, f"{device} GOOD")
    seq = rig.segment(device, base)["seq"]
    await until(lambda: rig.segment(device, base)["seq"] > seq + 3, 10, f"{device} polling")


async def seg_status(rig: Rig, base: str) -> dict[str, object]:
    status = await rig.status()
    entry: dict[str, object] = status["devices"]["conveyor"]["segments"][rig.name(base)]
    return entry


@pytest.mark.timeout(60)
async def test_squatted_names_at_start_cost_only_their_segment(tmp_path: Path, plc: SimServer) -> None:
    """A directory at the state segment's name and an empty file at the command segment's semaphore (glibc would
    map it and die of SIGBUS): gatewayd starts, says what is wrong where, polls the rest, and opens both
    segments within a second or two of the squatters going (it used to exit 1 at start)."""
    rig = Rig(tmp_path, MAP, plc=plc.port)
    state, sem = SHM / rig.name("state"), SHM / f"sem.{rig.name('cmd')}"
    squat(state)
    sem.touch()
    try:
        async with rig:
            await polling(rig, "meter", "meter")
            entry = await seg_status(rig, "state")
            assert "is a directory" in str(entry["error"]), entry
            assert "empty file" in str((await seg_status(rig, "cmd"))["error"])
            assert (await rig.status())["devices"]["meter"]["state"] == "GOOD"
            clear(state, sem)
            await polling(rig, "conveyor", "state")
            await until(lambda: rig.segment("conveyor", "cmd")["quality"] == "GOOD", 5, "the command segment open")
            assert await cmd(rig, rig.name("cmd"), "speed_setpoint=1.0") == 0
            assert await plc.get(SETPOINT) == 1.0
            assert rig.proc is not None and rig.proc.poll() is None
    finally:
        clear(state, sem)


@pytest.mark.timeout(60)
async def test_lost_command_segment_writes_the_safe_values_at_once(tmp_path: Path, plc: SimServer) -> None:
    """The command segment replaced by a directory mid-run: the device gets its safe value at once (no deadman
    configured: nothing else would ever stop it), the device keeps polling, and the segment comes back."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        await polling(rig, "conveyor", "state")
        name = rig.name("cmd")
        assert await cmd(rig, name, "speed_setpoint=1.5") == 0
        assert await plc.get(SETPOINT) == 1.5
        data = SHM / name
        try:
            squat(data)
            await until(lambda: _at(plc, 0.0), 3, "the safe value at the PLC")
            await polling(rig, "conveyor", "state")
            assert any(e.get("event") == "command segment unavailable: safe values written" for e in rig.events())
        finally:
            clear(data)
        await until(lambda: rig.segment("conveyor", "cmd")["quality"] == "GOOD", 5, "the command segment back")
        assert await plc.get(SETPOINT) == 0.0  # what the new segment holds is no command
        assert await cmd(rig, name, "speed_setpoint=1.2") == 0
        assert await plc.get(SETPOINT) == pytest.approx(1.2)


async def _at(plc: SimServer, value: float) -> bool:
    return await plc.get(SETPOINT) == value


@pytest.mark.timeout(60)
async def test_mode_is_set_back_and_counters_outlive_a_reopen(tmp_path: Path, plc: SimServer) -> None:
    """chmod 000 on a segment is set back to the map's 0660; a re-creation counted before the segment was lost
    and reopened is still counted after (counters used to reset)."""
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        await polling(rig, "conveyor", "state")
        data = SHM / rig.name("state")
        os.chmod(data, 0)
        await until(lambda: stat.S_IMODE(data.stat().st_mode) == 0o660, 3, "the mode set back")
        assert (await seg_status(rig, "state"))["modes_restored"] == 1
        data.unlink()
        await until(lambda: data.exists(), 3, "the data object re-created")
        await until(lambda: _count(rig, "recreations"), 3, "the re-creation counted")
        meta = SHM / f"{rig.name('state')}.meta"
        try:
            squat(meta)
            await until(lambda: _failed(rig), 3, "the segment lost")
        finally:
            clear(meta)
        await polling(rig, "conveyor", "state")
        entry = await seg_status(rig, "state")
        assert entry["recreations"] == 1 and entry["modes_restored"] == 1 and entry["failures"] >= 1, entry


async def _count(rig: Rig, key: str) -> bool:
    return bool((await seg_status(rig, "state"))[key])


async def _failed(rig: Rig) -> bool:
    return bool((await seg_status(rig, "state"))["error"])


class Recording(SimServer):
    """The PLC simulator, remembering every value written to the setpoint register, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.setpoints: list[float] = []

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        if table is Table.HOLDING and address == SETPOINT.address:
            self.setpoints.append(await self.get(SETPOINT))


@pytest.mark.timeout(60)
async def test_command_segment_lost_while_offline_is_not_replayed(tmp_path: Path) -> None:
    """The command segment lost while the PLC is unreachable: when the PLC answers again it gets the safe value
    only; the old 1.5, which no writer can refresh any more, is never replayed (it used to be, for a moment)."""
    async with Recording() as plc, Rig(tmp_path, MAP, plc=plc.port) as rig:
        await polling(rig, "conveyor", "state")
        name = rig.name("cmd")
        assert await cmd(rig, name, "speed_setpoint=1.5") == 0
        await plc.stop()
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "COMM_LOST", 10, "COMM_LOST")
        data = SHM / name
        try:
            squat(data)
            await until(lambda: any(e.get("event") == "command segment unavailable: safe values written"
                                    for e in rig.events()), 5, "the loss noticed while offline")
            plc.setpoints.clear()
            await plc.start()
            await polling(rig, "conveyor", "state")
            await until(lambda: plc.setpoints, 5, "the restore's writes")
        finally:
            clear(data)
        assert 1.5 not in plc.setpoints and plc.setpoints[-1] == 0.0, plc.setpoints
