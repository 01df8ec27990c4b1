"""The device-task boundary: a task that crashes (a bug, not a device fault) stops its device before backing off.

In-process Gateway against a real pymodbus server on loopback; the bug is injected by wrapping the real Modbus
driver (our own driver interface, not the protocol library) so that a read raises what no driver may raise.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from gatewayd import drivers, health
from gatewayd.codecs.modbus import ReadRequest, RegisterImage, WriteRequest
from gatewayd.config import loads
from gatewayd.model import Bus, Encoding, Register, Table
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.types import RegisterDriver, TrafficStats
from tests.rig import own_health, suffix, until
from tools.sim.server import SimServer

MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 300ms}}
devices:
  conveyor:
    bus: plc
    poll: 50ms
    segments:
      {tag}_state:
        direction: to_ros
        fields:
          belt_speed: {{type: REAL, from: {{holding: 10, encoding: float32}}}}
      {tag}_cmd:
        direction: to_device
        fields:
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, safe: 0}}
"""
SETPOINT = Register(Table.HOLDING, 40, Encoding.FLOAT32)


class Buggy:
    """The real driver, whose reads raise a plain RuntimeError (a bug) while `broken` is set."""

    def __init__(self, inner: RegisterDriver) -> None:
        self.inner = inner
        self.broken = False

    @property
    def connected(self) -> bool:
        return self.inner.connected

    @property
    def stats(self) -> TrafficStats:
        return self.inner.stats

    async def connect(self) -> None:
        await self.inner.connect()

    async def read(self, unit: int, plan: Sequence[ReadRequest], *, timeout: float | None = None) -> RegisterImage:
        if self.broken:
            raise RuntimeError("injected bug")
        return await self.inner.read(unit, plan, timeout=timeout)

    async def write(self, unit: int, batch: Sequence[WriteRequest], *, timeout: float | None = None) -> None:
        await self.inner.write(unit, batch, timeout=timeout)

    async def close(self) -> None:
        await self.inner.close()



@pytest.mark.timeout(30)
async def test_crashed_task_writes_safe_values_before_its_backoff(plc: SimServer, tmp_path: Path) -> None:
    """A standing 1.5 (no deadman: nothing else would stop it) goes to the safe 0 as soon as the task crashes,
    not after the supervisor's backoff and restart; the crash is logged and the device polls again after."""
    tag = f"t_sup{suffix()}"
    config = loads(own_health(MAP.format(port=plc.port, tag=tag), tag), str(tmp_path / "sup.yaml"))
    made: list[Buggy] = []

    def factory(bus: Bus) -> RegisterDriver:
        made.append(Buggy(drivers.create(bus)))
        return made[-1]

    gateway = Gateway(config, driver_factory=factory)
    await gateway.start()
    try:
        cmd = next(s for _, s in config.segments() if s.name == f"{tag}_cmd")
        await until(lambda: client.read_meta(f"{tag}_state").quality.name == "GOOD", 5.0)
        client.write(cmd.name, layout_of(cmd), {"speed_setpoint": 1.5})
        await until(lambda: _at(plc, 1.5), 5.0)
        with capture_logs() as logs:
            made[0].broken = True
            await until(lambda: _at(plc, 0.0), 2.0)
            assert any(e["event"] == "device task crashed" for e in logs)
            made[0].broken = False
            seq = client.read_meta(f"{tag}_state").seq
            await until(lambda: client.read_meta(f"{tag}_state").seq > seq, 5.0)  # restarted after its backoff
    finally:
        await gateway.stop()
        for name in (*(segment.name for _, segment in config.segments()), *health.segment_names(config)):
            client.unlink(name)


async def _at(plc: SimServer, value: float) -> bool:
    await asyncio.sleep(0)
    return await plc.get(SETPOINT) == value
