"""The real daemon drives the simulated wheel drives across processes, over slcan on a pseudo-terminal.

The simulator (`python -m tools.sim.cia402 --slcan LINK`) hosts both drives behind the pty's master end;
gatewayd opens the slave end with python-can's slcan interface. Commands go in through the segments with
`gatewayctl write`; what the drives do comes back through the state segment. SIGUSR1 to the simulator
injects a fault into node 2, SIGUSR2 reboots node 3.
"""

from __future__ import annotations

import asyncio
import shutil
import signal
import subprocess
import sys
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

from gatewayd.ctl import write
from tests.rig import REPO, Rig, until

EDS = REPO / "gatewayd" / "data" / "drives" / "servo.eds"

MAP = """\
gateway:
  control_socket: {socket}
buses:
  can0: {{kind: canopen, interface: slcan, channel: {link}, bitrate: 1000000, timeout: 300ms}}
devices:
  wheels:
    bus: can0
    profile: diff_drive
    prefix: wheel_{sfx}
    drives: {{left: {{node: 2, eds: drives/servo.eds}}, right: {{node: 3, eds: drives/servo.eds, invert: true}}}}
    wheel_radius: 0.1
    track_width: 0.5
    gear_ratio: 20
    encoder_cpr: 4096
    deadman: 1500ms
    poll: 50ms
"""


@pytest.fixture
def sim(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """The drive simulator on a fresh pty pair, until the test ends."""
    link = tmp_path / "slcan0"
    proc = start_sim(link)
    try:
        yield proc, link
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)


@pytest.fixture
async def rig(tmp_path: Path, sim: tuple[subprocess.Popen[bytes], Path]) -> AsyncIterator[Rig]:
    (tmp_path / "drives").mkdir()
    shutil.copy(EDS, tmp_path / "drives" / "servo.eds")
    async with Rig(tmp_path, MAP, socket=tmp_path / "control.sock", link=sim[1]) as r:
        yield r


def state(rig: Rig) -> dict[str, Any]:
    seg: dict[str, Any] = rig.dump("wheels")["segments"][f"{rig.name('wheel')}_state"]
    return seg


async def booted(rig: Rig) -> None:
    """The drives are up and the daemon has looked at the command segments (what they held then is no command)."""
    segments = rig.dump("wheels")["segments"]
    await until(lambda: state(rig)["quality"] == "GOOD" and value(rig, "left_state") == "switch_on_disabled"
                and all(rig.dump("wheels")["segments"][n]["quality"] == "GOOD" for n in segments), 10,
                "the drives booted")


def value(rig: Rig, name: str) -> Any:
    return state(rig)["fields"][name]["value"]


async def ctl(rig: Rig, segment: str, *assignments: str) -> int:
    """`gatewayctl write` in-process, on a thread (it waits for the daemon's verdict)."""
    return await asyncio.to_thread(write.run, rig.config, f"{rig.name('wheel')}_{segment}", list(assignments), 5.0)


def logged(rig: Rig, event: str, **fields: Any) -> bool:
    return any(e.get("event") == event and all(e.get(k) == v for k, v in fields.items()) for e in rig.events())


async def test_wheel_state_names_its_joints_for_ros(rig: Rig) -> None:
    """The published wheel_state carries the joints' names (segment constants), so that the JointState a ROS
    node makes of it has `name` filled: serialised to ROS 2 CDR with rosbags and read back."""
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    from gatewayd.codegen.ros2 import binding
    from gatewayd.ros.convert import to_message
    from gatewayd.ros.mapping import resolve
    from gatewayd.ros.msgdefs import ROS2
    from gatewayd.shm import client
    from gatewayd.shm.layout import layout_of

    await booted(rig)
    assert (value(rig, "left_joint"), value(rig, "right_joint")) == ("left_wheel_joint", "right_wheel_joint")
    device = rig.config.device("wheels")
    segment = device.segments[2]
    reading = client.read(segment.name, layout_of(segment))
    message = to_message(binding(device, segment, resolve(device, segment, "t_msgs", ROS2), "t_msgs"),
                         layout_of(segment).unpack(reading.data), reading.meta.update_wall_ns)
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](**message["header"]["stamp"])
    joint_state = types["sensor_msgs/msg/JointState"](
        header=types["std_msgs/msg/Header"](stamp=stamp, frame_id=""), name=message["name"],
        position=np.array(message["position"], dtype=np.float64),
        velocity=np.array(message["velocity"], dtype=np.float64), effort=np.array([], dtype=np.float64))
    cdr = store.serialize_cdr(joint_state, "sensor_msgs/msg/JointState")
    back = store.deserialize_cdr(bytes(cdr), "sensor_msgs/msg/JointState")
    assert list(back.name) == ["left_wheel_joint", "right_wheel_joint"]
    assert len(back.position) == len(back.velocity) == 2


async def test_enable_drive_deadman_over_slcan(rig: Rig) -> None:
    """Boot over slcan, enable, 0.5 m/s gives 5 rad/s on both wheels, then the deadman stops them by quick stop."""
    await booted(rig)
    assert await ctl(rig, "ctl", "enable=true") == 0
    await until(lambda: value(rig, "enabled") is True or value(rig, "enabled") == 1, 5, "both drives enabled")
    assert await ctl(rig, "cmd", "linear=0.5", "angular=0") == 0
    await until(lambda: abs(value(rig, "left_velocity") - 5.0) < 0.1 and abs(value(rig, "right_velocity") - 5.0) < 0.1,
                5, "both wheels at 5 rad/s")
    assert value(rig, "right_position") > 0  # the inverted drive reads forward too
    await until(lambda: value(rig, "right_state") == "switch_on_disabled" and value(rig, "left_velocity") == 0.0,
                5, "the deadman's quick stop")
    assert logged(rig, "deadman fired") and logged(rig, "drive halt")
    assert value(rig, "enabled") in (False, 0)


async def test_fault_and_reset_and_reboot_over_slcan(rig: Rig, sim: tuple[subprocess.Popen[bytes], Path]) -> None:
    """An injected fault shows its EMCY text and needs fault_reset; a rebooted drive is reconfigured alone."""
    proc, _ = sim
    await booted(rig)
    proc.send_signal(signal.SIGUSR1)
    await until(lambda: value(rig, "left_fault") == 0x8611 and value(rig, "left_state") == "fault", 5, "the fault")
    assert "following error" in value(rig, "left_fault_text")
    assert await ctl(rig, "ctl", "fault_reset=true") == 0
    await until(lambda: value(rig, "left_state") == "switch_on_disabled" and value(rig, "left_fault") == 0, 5,
                "the fault reset")
    proc.send_signal(signal.SIGUSR2)
    await until(lambda: logged(rig, "drive booted", role="right", boots=2), 10, "the right drive reconfigured")
    assert not logged(rig, "drive booted", role="left", boots=2)
    # "drive booted" is logged before the reconfigured drive's snapshot reaches the segment (a batch of frames
    # publishes once it is handed over): wait for it rather than look at one instant.
    await until(lambda: state(rig)["quality"] == "GOOD" and value(rig, "right_state") == "switch_on_disabled", 5,
                "the state segment fresh again, the rebooted drive disabled")


def start_sim(link: Path) -> subprocess.Popen[bytes]:
    """The drive simulator on a fresh pty pair behind `link`, once it says it is ready."""
    proc = subprocess.Popen([sys.executable, "-m", "tools.sim.cia402", "--slcan", str(link), "--nodes", "2,3"],
                            stdout=subprocess.PIPE, cwd=REPO)
    assert proc.stdout is not None
    assert proc.stdout.readline().decode().strip() == f"cia402 {link}"
    assert proc.stdout.readline().decode().strip() == "ready"
    return proc


async def test_adapter_gone_is_comm_lost_then_back_and_shutdown_halts(
        rig: Rig, sim: tuple[subprocess.Popen[bytes], Path]) -> None:
    """The pty closing marks the state COMM_LOST; a new adapter on the same path is reopened with backoff and
    the drives booted again; SIGTERM to gatewayd halts them and exits 0."""
    proc, link = sim
    await booted(rig)
    proc.terminate()
    proc.wait(10)
    await until(lambda: state(rig)["quality"] == "COMM_LOST", 5, "COMM_LOST")
    again = start_sim(link)
    try:
        await until(lambda: state(rig)["quality"] == "GOOD" and logged(rig, "drive booted", role="right", boots=1)
                    and sum(1 for e in rig.events() if e.get("event") == "drive booted") >= 4, 15,
                    "the drives booted on the new adapter")
        assert value(rig, "enabled") in (False, 0)
        assert await rig.stop() == 0
        assert logged(rig, "drive halt", reason="gatewayd stopping")
    finally:
        again.terminate()
        again.wait(10)
