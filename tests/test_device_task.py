"""The one device task (gatewayd/runtime/device.py) with register devices, in-process: a real Gateway, the
real MBAP master and a pymodbus server on loopback.

- What the register driver's `reconnects_in_place` promises: a Modbus TCP connection that the server drops
  between two polls (a PLC closing an idle connection, a restart quicker than a poll) is re-made at the next
  poll under the running driver. The device is not lost for it: its segment never says COMM_LOST, and its
  outputs are not restored (a restore would write the safe value and the command again).
- A command-only module (nothing to read) is judged by its writes: unanswered, it goes COMM_LOST, and when it
  answers again its settings (a watchdog constant) are written again; once a write of a look went unanswered,
  the look's other segments are not sent to it (a dead unit costs one timeout per look)."""

from __future__ import annotations

import asyncio
import os
from typing import Any

import pytest

from gatewayd.config import loads
from gatewayd.model import Encoding, Quality, Register, Table
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
from tests.rig import own_health
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(30)

SPEED = Register(Table.HOLDING, 0, Encoding.FLOAT32)
SETPOINT = Register(Table.HOLDING, 10, Encoding.FLOAT32)

MAP = """\
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}}}
devices:
  drive:
    bus: plc
    poll: 1s
    segments:
      {tag}_state:
        direction: to_ros
        fields:
          speed: {{type: REAL, from: {{holding: 0, encoding: float32}}}}
      {tag}_cmd:
        direction: to_device
        fields:
          setpoint: {{type: REAL, to: {{holding: 10, encoding: float32}}, min: -100, max: 100, safe: 0}}
"""


class RecordingServer(SimServer):
    """Remembers every write a client made, in order."""

    def __init__(self) -> None:
        super().__init__()
        self.writes: list[tuple[Table, int, tuple[int, ...]]] = []

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        self.writes.append((table, address, values))


async def test_a_connection_dropped_between_polls_is_remade_in_place_without_a_loss() -> None:
    tag = f"t_dtk{os.getpid()}"
    async with RecordingServer() as plc:
        await plc.set(SPEED, 3.5)
        config = loads(own_health(MAP.format(port=plc.port, tag=tag), tag), "device-task.yaml")
        qualities: list[Quality] = []
        published = asyncio.Event()

        def observe(segment: Segment) -> None:
            qualities.append(segment.quality)
            published.set()

        gateway = Gateway(config, observer=observe)
        await gateway.start()
        try:
            cmd = config.devices[0].segments[1]
            async with asyncio.timeout(10):
                for _ in range(2):  # by the second poll, the first has restored (safe 0) and seen the command segment
                    published.clear()
                    await published.wait()
                client.write(cmd.name, layout_of(cmd), {"setpoint": 1.5})  # a command: the writer advances
                while await plc.get(SETPOINT) != 1.5:
                    published.clear()
                    await published.wait()
                await plc.settled()
                writes = len(plc.writes)
                published.clear()
                await published.wait()  # a poll just ended: the next is a second away
                await plc.stop()  # every client connection closed, then listening again on the same port
                await plc.start()
                before = len(qualities)
                published.clear()
                await published.wait()  # the next poll, on a connection made again
            assert qualities[before:] == [Quality.GOOD]
            assert Quality.COMM_LOST not in qualities
            status = gateway.status()
            assert status["buses"]["plc"]["reconnects"] == 1
            assert status["devices"]["drive"]["state"] == "GOOD"
            assert status["devices"]["drive"]["driver"] == {"unit": 1, "reads_per_poll": 1}
            await plc.settled()
            assert len(plc.writes) == writes  # not restored: neither the safe value nor the command again
            assert await plc.get(SETPOINT) == 1.5
        finally:
            await gateway.stop()
            for name in (*(segment.name for _, segment in config.segments()), f"gatewayd_health_{tag}"):
                client.unlink(name)


MODULE_MAP = """\
buses:
  io: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 100ms, backoff: {{min: 50ms, max: 100ms}}}}
devices:
  module:
    bus: io
    poll: 50ms
    segments:
      {tag}_a:
        direction: to_device
        fields:
          watchdog: {{type: UINT, to: {{holding: 20, encoding: uint16}}, value: 500}}
          lamp: {{type: UINT, to: {{holding: 30, encoding: uint16}}, safe: 0}}
      {tag}_b:
        direction: to_device
        fields:
          horn: {{type: UINT, to: {{holding: 40, encoding: uint16}}, safe: 0}}
"""
WATCHDOG, LAMP, HORN = 20, 30, 40


class CountingServer(RecordingServer):
    """Also counts every request by the first address it touches (answered or held)."""

    def __init__(self) -> None:
        super().__init__()
        self.asked: list[int] = []

    async def _action(self, unit: int, function_code: int, start: int, address: int, *rest: Any) -> Any:
        if not self._internal:
            self.asked.append(address)
        return await super()._action(unit, function_code, start, address, *rest)


async def test_a_command_only_module_is_judged_by_its_writes() -> None:
    tag = f"t_dtm{os.getpid()}"
    async with CountingServer() as module:
        config = loads(own_health(MODULE_MAP.format(port=module.port, tag=tag), tag), "module.yaml")
        a, b = config.devices[0].segments
        gateway = Gateway(config)
        await gateway.start()

        def state() -> str:
            return str(gateway.status()["devices"]["module"]["state"])

        def watchdog_writes() -> int:
            return sum(1 for table, address, _ in module.writes if (table, address) == (Table.HOLDING, WATCHDOG))

        try:
            async with asyncio.timeout(15):
                while state() != "GOOD":  # the startup restore's writes were answered
                    await asyncio.sleep(0.01)
                await module.settled()
                assert watchdog_writes() == 1
                module.set_half_open(True)  # connected, never answering: every write times out
                asked = len(module.asked)
                for i in range(1, 200):  # a live writer: both segments advance every 20 ms
                    client.write(a.name, layout_of(a), {"lamp": i})
                    client.write(b.name, layout_of(b), {"horn": i})
                    if state() == "COMM_LOST":
                        break
                    await asyncio.sleep(0.02)
                assert state() == "COMM_LOST"
                during = module.asked[asked:]
                assert during and HORN not in during  # segment b never sent once a's write went unanswered
                module.set_half_open(False)
                while state() != "GOOD" or watchdog_writes() < 2:  # answered again: the settings written again
                    await module.settled()
                    await asyncio.sleep(0.01)
        finally:
            await gateway.stop()
            for name in (*(segment.name for _, segment in config.segments()), f"gatewayd_health_{tag}"):
                client.unlink(name)
