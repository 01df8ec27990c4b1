"""ROS 2 over zenoh to a simulated Modbus device and back, through a real Gateway and the real TCP driver.

A pymodbus server (tools.sim.server) holds a drive's registers; gatewayd polls its speed into a segment
published as std_msgs/Float64, and a Float64 command from the ROS-like peer ends up in the device's holding
register - through the segment, the writer sequence and the runtime's range check, as any command does.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import AsyncIterator

import pytest

from gatewayd import health
from gatewayd.config import loads
from gatewayd.model import Encoding, Register, Table
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm import client
from gatewayd.zenoh import attachment, liveliness
from gatewayd.zenoh.publisher import ZenohPublisher
from tests.rig import own_health
from tests.test_zenoh_publisher import F64, Net, until
from tests.test_zenoh_publisher import net as net_fixture  # noqa: F401 -- the `net` fixture, shared
from tools.sim.server import SimServer

SPEED = Register(Table.HOLDING, 0, Encoding.FLOAT32)
SETPOINT = Register(Table.HOLDING, 10, Encoding.FLOAT32)

MAP = """\
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}}}
devices:
  drive:
    bus: plc
    poll: 20ms
    segments:
      {tag}_state:
        direction: to_ros
        fields:
          speed: {{type: REAL, from: {{holding: 0, encoding: float32}}}}
        ros: {{topic: drive_speed, type: std_msgs/Float64}}
      {tag}_cmd:
        direction: to_device
        remote_write: true
        fields:
          setpoint: {{type: REAL, to: {{holding: 10, encoding: float32}}, min: -100, max: 100}}
        ros: {{topic: drive_setpoint, type: std_msgs/Float64}}
zenoh:
  connect: [tcp/127.0.0.1:{zport}]
  ros2: {{namespace: /robot1}}
"""


@pytest.fixture
async def plc() -> AsyncIterator[SimServer]:
    async with SimServer() as server:
        await server.set(SPEED, 12.5)
        yield server


async def test_ros_command_reaches_the_modbus_register_and_state_comes_back(
    plc: SimServer, net_fixture: Net  # noqa: F811 -- pytest passes the imported fixture by its name
) -> None:
    """Float64 on /robot1/drive_setpoint → segment → FC16 into holding 10; holding 0 → /robot1/drive_speed."""
    from rosbags.typesys import Stores, get_typestore

    ros_store = get_typestore(Stores.ROS2_JAZZY)
    tag = f"t_zmb{os.getpid()}"
    config = loads(own_health(MAP.format(port=plc.port, zport=net_fixture.port, tag=tag), tag), "zenoh-modbus.yaml")
    publisher = ZenohPublisher(config, retry_min=0.05, retry_max=0.2)
    await publisher.start()
    gateway = Gateway(config, observer=publisher.observe)
    await gateway.start()
    try:
        ros = net_fixture.ros_side()
        speed_key = "0/robot1/drive_speed/" + F64
        heard = ros.hear(speed_key)
        await until(lambda: len(heard) >= 1)
        assert ros_store.deserialize_cdr(heard[-1][0], "std_msgs/msg/Float64").data == 12.5
        token = f"@ros2_lv/0/{ros.session.zid()}/0/1/MP/%/%robot1/teleop/%robot1%drive_setpoint/{F64}/1:2:1,10:,:,:,,"
        ros.declared[token] = ros.session.liveliness().declare_token(token)
        payload = bytes(ros_store.serialize_cdr(ros_store.types["std_msgs/msg/Float64"](data=42.0),
                                                "std_msgs/msg/Float64"))
        for seq in range(1, 500):  # bounded: until the register holds it (the first may precede the route)
            att = attachment.encode(attachment.Attachment(seq, time.time_ns(), liveliness.gid(token)))
            ros.session.put("0/robot1/drive_setpoint/" + F64, payload, attachment=att)
            await asyncio.sleep(0.02)
            if await plc.get(SETPOINT) == 42.0:
                break
        assert await plc.get(SETPOINT) == 42.0
        assert client.read_meta(f"{tag}_cmd").writer_seq >= 1
        await plc.set(SPEED, 41.5)
        await until(lambda: ros_store.deserialize_cdr(heard[-1][0], "std_msgs/msg/Float64").data == 41.5)
    finally:
        await gateway.stop()
        await publisher.stop()
        for name in (*(segment.name for _, segment in config.segments()), *health.segment_names(config)):
            client.unlink(name)
