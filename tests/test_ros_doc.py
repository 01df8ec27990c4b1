"""docs/ros.md cannot drift: its ROS 1 walk-through runs here as written, and its ROS 2 commands name only what
the generated package has.

Section 2's four `sh` blocks are run in order, each as its own shell (as a reader would, in four terminals),
from the repository, with HOME in a temporary directory (so `~/ws` is the test's) and Debian's PATH (the venv's
Python must not reach catkin): `make demo-devices` (the demo's simulated devices and gatewayd, no writers),
gatewayctl validate and codegen, catkin_make, roslaunch of the generated node (its own roscore, on a free
port through ROS_MASTER_URI), rostopic echo and pub. Commands that run until stopped (make demo-devices,
roslaunch, rostopic pub -r) go to the background of their shell; every other command must succeed. Then the
outcome the doc promises is checked on the segments: the drives enabled through /wheel_ctl and turning at
2 rad/s under the /wheel_cmd twist, the JointState naming its joints, the diagnostics and the dump.

ROS 2 is not installed here: section 4's `ros2 topic` commands are checked against the bindings of the package
`gatewayctl codegen ros2` generates for the demo map (topic, message type, direction).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import time
import xmlrpc.client
from collections.abc import Iterator
from pathlib import Path

import pytest

from gatewayd.config import load
from gatewayd.errors import GatewayError
from gatewayd.model import Quality
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from tests.test_codegen_ros1_e2e import MISSING

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "ros.md"
MAP = REPO / "etc" / "gatewayd.yaml"
LONG_RUNNING = ("make demo-devices", "roslaunch ", "rostopic pub -r")


def section(title: str, text: str) -> str:
    """The text of the `## ` section whose heading starts with `title`, up to the next one."""
    start = text.index(f"\n## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end != -1 else None]


def sh_blocks(text: str) -> list[list[str]]:
    """The command lines of every ```sh block (indented blocks of numbered steps included), comments removed."""
    blocks = []
    for match in re.finditer(r"^( *)```sh\n(.*?)^\1```", text, re.M | re.S):
        lines = [line.strip() for line in match.group(2).splitlines()]
        blocks.append([re.sub(r"\s+#\s.*$", "", line) for line in lines if line and not line.startswith("#")])
    return blocks


def test_the_walk_through_has_the_shape_this_test_runs() -> None:
    """Four shells, the long-running commands where a reader leaves them running."""
    blocks = sh_blocks(section("2. ROS 1", DOC.read_text()))
    assert [b[0] for b in blocks] == ["make demo-devices", ".venv/bin/gatewayctl validate etc/gatewayd.yaml",
                                      ". ~/ws/devel/setup.bash", ". ~/ws/devel/setup.bash"]
    assert [line for b in blocks for line in b if line.startswith(LONG_RUNNING)] == [
        "make demo-devices", "roslaunch demo_bridge bridge.launch",
        "rostopic pub -r 20 /wheel_cmd geometry_msgs/Twist '{linear: {x: 0.2}, angular: {z: 0.0}}'"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Shells:
    """The walk-through's shells: each block runs in a session of its own, its long-running commands left in
    its background; everything is stopped (SIGTERM, then SIGKILL) at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp), "LANG": "C.UTF-8", "ROS_HOME": str(tmp / "ros"),
                    "ROS_LOG_DIR": str(tmp / "ros" / "log"), "ROS_IP": "127.0.0.1",
                    "ROS_MASTER_URI": f"http://127.0.0.1:{_free_port()}"}
        self.sessions: list[int] = []
        self.outputs: list[str] = []

    def run(self, n: int, lines: list[str], timeout: float) -> str:
        script = ["set -e"]
        for i, line in enumerate(lines):
            if line.startswith(LONG_RUNNING):
                script.append(f"{line} >{self.tmp}/shell{n}.bg{i}.log 2>&1 &")
            else:
                script.append(line)
        proc = subprocess.Popen(["bash", "-c", "\n".join(script)], cwd=REPO, env=self.env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        self.sessions.append(proc.pid)
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            raise AssertionError(f"shell {n} did not finish in {timeout} s:\n{out[-4000:]}\n{self.logs()}") from None
        assert proc.returncode == 0, f"shell {n} failed ({proc.returncode}):\n{out[-4000:]}\n{self.logs()}"
        self.outputs.append(out)
        return out

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
                         for p in sorted(self.tmp.glob("shell*.log")))

    def stop(self) -> None:
        for pgid in reversed(self.sessions):  # the writers first, then the node, then gatewayd and the devices
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(pgid, sig)
                except ProcessLookupError:
                    break
                deadline = time.monotonic() + 15
                while time.monotonic() < deadline and _alive(pgid):
                    time.sleep(0.1)
                if not _alive(pgid):
                    break


def _alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def shells(tmp_path: Path) -> Iterator[Shells]:
    s = Shells(tmp_path)
    try:
        yield s
    finally:
        s.stop()
        subprocess.run([str(REPO / ".venv" / "bin" / "gatewayctl"), "--config", str(MAP), "clean"], cwd=REPO,
                       capture_output=True, timeout=30, check=False)


def _wait(cond: object, timeout: float, what: str, shells: Shells) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            if callable(cond) and cond():
                return
        except (GatewayError, OSError, KeyError, ValueError):
            pass  # not there yet
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{shells.logs()}")
        time.sleep(0.1)


@pytest.mark.timeout(600)
@pytest.mark.skipif(bool(MISSING), reason=f"ROS 1 not installed here (missing {', '.join(MISSING)}; "
                    "tools/deps.sh installs Debian's ROS 1)")
@pytest.mark.skipif(shutil.which("make", path="/usr/bin:/bin") is None, reason="no make")
def test_the_ros1_walk_through_runs_as_written(shells: Shells) -> None:
    config = load(MAP)

    def segment(name: str) -> tuple[dict[str, object], client.Meta]:
        seg = next(s for _, s in config.segments() if s.name == name)
        reading = client.read(seg.name, layout_of(seg))
        return layout_of(seg).unpack(reading.data), reading.meta

    def good(name: str) -> bool:
        return segment(name)[1].quality is Quality.GOOD

    one, two, three, four = sh_blocks(section("2. ROS 1", DOC.read_text()))
    shells.run(1, one, 30)
    _wait(lambda: all(good(n) for n in ("conveyor_state", "bms_state", "wheel_state")), 60,
          "make demo-devices: every device GOOD", shells)
    out = shells.run(2, two, 420)
    assert "ok —" in out  # validate

    def published(topic: str) -> bool:  # the reader waits for roslaunch to bring the node up
        code, _, state = xmlrpc.client.ServerProxy(shells.env["ROS_MASTER_URI"]).getSystemState("/doc_test")
        return code == 1 and any(name == topic and nodes for name, nodes in state[0])

    _wait(lambda: published("/conveyor_state") and published("/wheel_state"), 60, "the bridge node up", shells)
    out = shells.run(3, three, 120)
    assert "belt_speed" in out and "cell_voltage" in out  # the two echoes
    _wait(lambda: segment("wheel_state")[0]["enabled"] is True, 30, "the drives enabled through /wheel_ctl", shells)
    _wait(lambda: all(abs(float(segment("wheel_state")[0][f"{side}_velocity"]) - 2.0) < 0.05  # type: ignore[arg-type]
                      for side in ("left", "right")), 30, "both wheels at 2 rad/s under /wheel_cmd", shells)
    out = shells.run(4, four, 120)
    joint = out[:out.index("---")]
    assert "left_wheel_joint" in joint and "right_wheel_joint" in joint  # JointState names its joints
    assert "gatewayd/wheels/wheel_cmd" in out  # /diagnostics
    assert "operation_enabled" in out  # the dump


def test_the_ros2_commands_name_what_the_generated_package_has() -> None:
    """Every `ros2 topic echo/pub` of section 4: the topic is one the demo map's ROS 2 package has, in that
    direction (echo: a to_ros segment; pub: a to_device one), with the message type the command names."""
    from gatewayd.codegen.ros2 import binding, default_package
    from gatewayd.model import Direction
    from gatewayd.ros.mapping import resolve
    from gatewayd.ros.msgdefs import ROS2

    config = load(MAP)
    package = default_package(config)
    assert package == "gatewayd_gatewayd"  # the package the section names
    topics = {}
    for device, seg in config.segments():
        b = binding(device, seg, resolve(device, seg, f"{package}_msgs", ROS2), f"{package}_msgs")
        topics[b.topic.lstrip("/")] = b
    commands = [line for block in sh_blocks(section("4. ROS 2", DOC.read_text())) for line in block
                if line.startswith("ros2 topic ")]
    assert len(commands) >= 5
    for command in commands:
        words = command.split()
        verb, topic = words[2], next(w for w in words[3:] if w.startswith("/")).lstrip("/")
        if topic == "diagnostics":
            continue
        assert topic in topics, (command, "the demo map has no such topic", sorted(topics))
        b = topics[topic]
        assert b.direction is (Direction.TO_ROS if verb == "echo" else Direction.TO_DEVICE), command
        if verb == "pub":
            assert words[words.index("/" + topic) + 1] == b.type, (command, b.type)
