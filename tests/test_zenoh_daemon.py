"""The daemon with `zenoh:` on: the real gatewayd process publishes a Modbus device's segment on its rmw_zenoh
key with the attachment, and `gatewayctl --remote ROBOT dump/status` answers from it across zenoh.

A zenoh router listens on a free 127.0.0.1 port in the test (multicast scouting off, as in every session
here); the daemon is a client of it; the "ROS side" is a peer of the router (tests/test_zenoh_publisher.py).
"""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_typestore

from gatewayd.model import Encoding, Register, Table
from gatewayd.zenoh import attachment
from tests.rig import Rig, until
from tests.test_zenoh_publisher import F64, Net
from tests.test_zenoh_publisher import net as net_fixture  # noqa: F401 -- the `net` fixture, shared
from tools.sim.server import SimServer

REPO = Path(__file__).resolve().parent.parent
SPEED = Register(Table.HOLDING, 0, Encoding.FLOAT32)

MAP = """\
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}}}
devices:
  drive:
    bus: plc
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          speed: {{type: REAL, from: {{holding: 0, encoding: float32}}}}
        ros: {{topic: drive_speed, type: std_msgs/Float64}}
zenoh:
  connect: [tcp/127.0.0.1:{zport}]
  ros2: {{namespace: /robot1}}
  fleet: {{robot: robot1}}
"""


@pytest.fixture
async def plc() -> AsyncIterator[SimServer]:
    async with SimServer() as server:
        await server.set(SPEED, 3.25)
        yield server


async def test_daemon_publishes_over_zenoh_and_answers_remote_dump(
    tmp_path: Path, plc: SimServer, net_fixture: Net  # noqa: F811 -- pytest passes the imported fixture by name
) -> None:
    rig = Rig(tmp_path, MAP, port=plc.port, zport=net_fixture.port)
    ros = net_fixture.ros_side()
    heard = ros.hear("0/robot1/drive_speed/" + F64)
    await rig.start()
    try:
        await until(lambda: len(heard) >= 2, 15.0, "samples of /robot1/drive_speed from the daemon")
        payload, attached = heard[-1]
        store = get_typestore(Stores.ROS2_JAZZY)
        assert store.deserialize_cdr(payload, "std_msgs/msg/Float64").data == pytest.approx(3.25)
        assert attached is not None and len(attached) == 33  # compact attachment: seq, stamp, GID
        first_seq = struct.unpack_from("<q", heard[0][1] or b"")[0]
        assert first_seq >= 1 and attachment.decode(attached, "compact").seq > first_seq

        def remote(*args: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                [sys.executable, "-m", "gatewayd.ctl.main", "--config", str(rig.map_path), "--remote", "robot1",
                 "--connect", net_fixture.locator, *args],
                capture_output=True, text=True, timeout=30, cwd=REPO)

        dumped = await asyncio.to_thread(remote, "dump", "drive", "--json")
        assert dumped.returncode == 0, dumped.stderr
        state = json.loads(dumped.stdout)
        segment = state["segments"][rig.name("state")]
        assert segment["quality"] == "GOOD" and segment["fields"]["speed"]["value"] == pytest.approx(3.25)
        status = await asyncio.to_thread(remote, "status", "--json")
        assert status.returncode == 0, status.stderr
        assert json.loads(status.stdout)["devices"]["drive"]["state"] == "GOOD"
        unknown = await asyncio.to_thread(remote, "dump", "nosuch", "--json")
        assert unknown.returncode != 0
    finally:
        try:
            assert await rig.stop() == 0, rig.log()
        finally:
            rig.clean()  # the daemon never unlinks its segments: the test does
