"""A raw-CAN charger through the real daemon, across processes: the charger simulator behind an slcan pty.

python-can's virtual bus does not cross processes, so the simulator (tools/sim/charger.py) hosts the charger
on a virtual bus of its own and bridges it to a pseudo-terminal in slcan text; gatewayd opens that pty with
python-can's real slcan interface. The state segment is read back by the gcc-built ROBIN reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from gatewayd.codegen.header import render_header
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from tests import cpeer
from tests.rig import REPO, Rig, until

pytestmark = [pytest.mark.timeout(60)]

DBC = Path(__file__).parent / "data" / "charger.dbc"

MAP = """
buses:
  can1: {{kind: can, interface: slcan, channel: "{link}", bitrate: 500000, backoff: {{min: 100ms, max: 300ms}}}}
devices:
  charger:
    bus: can1
    dbc: can/charger.dbc
    poll: 50ms
    segments:
      charger_state_{sfx}: {{direction: to_ros, messages: [ChargerStatus], stale_after: 300ms}}
      charger_cmd_{sfx}:   {{direction: to_device, messages: [ChargerControl], cycle: 100ms, deadman: 30s}}
"""


@contextlib.asynccontextmanager
async def spawn_charger(link: Path) -> AsyncIterator[asyncio.subprocess.Process]:
    """The simulator behind `link`, status frames every 50 ms; SIGTERM (then SIGKILL) on leaving."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "tools.sim.charger", "--slcan", str(link), "--period", "50ms",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=REPO, env=env)
    assert proc.stdout is not None
    try:
        lines: list[str] = []
        while not lines or lines[-1] != "ready":
            line = await asyncio.wait_for(proc.stdout.readline(), 15)
            assert line, f"the charger simulator exited: {lines}"
            lines.append(line.decode().strip())
        yield proc
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 10)
            except TimeoutError:
                proc.kill()
                await proc.wait()


@pytest.fixture
async def charger(tmp_path: Path) -> AsyncIterator[tuple[asyncio.subprocess.Process, Path]]:
    """The simulator on `tmp_path/ttyCAN`, the DBC beside the map."""
    link = tmp_path / "ttyCAN"
    (tmp_path / "can").mkdir()
    shutil.copy(DBC, tmp_path / "can" / "charger.dbc")
    async with spawn_charger(link) as proc:
        yield proc, link


def state(rig: Rig) -> dict[str, Any]:
    seg: dict[str, Any] = rig.segment("charger", "charger_state")
    return seg


def values(rig: Rig) -> dict[str, Any]:
    return {name: f["value"] for name, f in state(rig)["fields"].items()}


async def test_charger_through_the_daemon(tmp_path: Path, charger: Any) -> None:
    """Status frames reach the segment GOOD (the ROBIN reader sees them), a command starts charging,
    short frames are counted and never published, silence turns the segment STALE and speech GOOD again."""
    proc, link = charger
    async with Rig(tmp_path, MAP, link=link) as rig:
        await until(lambda: state(rig)["quality"] == "GOOD", 15.0, "a GOOD status")
        assert values(rig)["AcVoltage"] == pytest.approx(230.0) and values(rig)["State"] == 0

        if cpeer.gcc_available():
            header = tmp_path / "structs.h"
            header.write_text(render_header(rig.config))
            segment = rig.config.device("charger").segments[0]
            reader = await asyncio.to_thread(cpeer.build_peer, tmp_path, header, layout_of(segment))
            fields, _ = await asyncio.to_thread(cpeer.read_once, reader, segment.name, keep=True)
            assert float(fields["AcVoltage"]) == pytest.approx(230.0)
            assert fields["Fault"] == "0"

        cmd = rig.config.device("charger").segments[1]
        client.write(cmd.name, layout_of(cmd), {"Enable": True, "Mode": 2, "VoltageLimit": 400.0,
                                                "CurrentLimit": 12.5})
        await until(lambda: values(rig)["State"] == 2 and values(rig)["OutputVoltage"] > 100, 10.0,
                    "the charger charging towards 400 V")
        assert values(rig)["OutputCurrent"] == pytest.approx(12.5)
        assert client.read_meta(cmd.name).result.name == "APPLIED"

        proc.send_signal(signal.SIGUSR1)  # three status frames 3 bytes short
        async def counted() -> bool:
            return bool((await _driver(rig))["wrong_length"] == 3)

        await until(counted, 10.0, "three short frames counted")
        assert state(rig)["quality"] == "GOOD"  # the good frames around them kept it fresh

        proc.send_signal(signal.SIGUSR2)  # silent
        await until(lambda: state(rig)["quality"] == "STALE", 10.0, "STALE after 300 ms of silence")
        proc.send_signal(signal.SIGUSR2)
        await until(lambda: state(rig)["quality"] == "GOOD", 10.0, "GOOD once frames come back")

        assert await rig.stop() == 0
    # gatewayd's stop sent the safe values (DBC start values: Enable 0) before the charger's own timeout
    assert await _next_event(proc, ("enable 0", "control timeout")) == "enable 0"


async def _next_event(proc: asyncio.subprocess.Process, wanted: tuple[str, ...]) -> str:
    """The simulator's next line among `wanted` (bounded)."""
    assert proc.stdout is not None
    for _ in range(100):
        line = (await asyncio.wait_for(proc.stdout.readline(), 5)).decode().strip()
        assert line, "the simulator exited"
        if line in wanted:
            return line
    raise AssertionError(f"none of {wanted} in 100 lines")


async def _driver(rig: Rig) -> dict[str, Any]:
    status = await rig.status()
    driver: dict[str, Any] = status["devices"]["charger"]["driver"]
    return driver


async def test_adapter_gone_is_comm_lost_and_its_return_recovers(tmp_path: Path, charger: Any) -> None:
    """The slcan adapter vanishes (the simulator killed: its pty closes): COMM_LOST; a new one on the same
    path: the bus is reopened with backoff and the segment is GOOD again."""
    proc, link = charger
    async with Rig(tmp_path, MAP, link=link) as rig:
        await until(lambda: state(rig)["quality"] == "GOOD", 15.0, "a GOOD status")
        proc.kill()
        await proc.wait()
        await until(lambda: state(rig)["quality"] == "COMM_LOST", 10.0, "COMM_LOST once the adapter is gone")
        async with spawn_charger(link):
            await until(lambda: state(rig)["quality"] == "GOOD", 15.0, "GOOD with the adapter back")
        status = await rig.status()
        assert status["devices"]["charger"]["reconnects"] >= 1
