"""The one device task (gatewayd/runtime/device.py) with a register device, in-process: a real Gateway, the
real MBAP master and a pymodbus server on loopback.

What the register driver's `reconnects_in_place` promises: a Modbus TCP connection that the server drops
between two polls (a PLC closing an idle connection, a restart quicker than a poll) is re-made at the next
poll under the running driver. The device is not lost for it: its segment never says COMM_LOST, and its
outputs are not restored (a restore would write the safe value and the command again)."""

from __future__ import annotations

import asyncio
import os

import pytest

from gatewayd.config import loads
from gatewayd.model import Encoding, Quality, Register, Table
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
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
        config = loads(MAP.format(port=plc.port, tag=tag), "device-task.yaml")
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
                await published.wait()  # the first poll: outputs restored (safe 0), the command segment seen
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
            for _, segment in config.segments():
                client.unlink(segment.name)
