"""`gatewayctl codegen ros1` for real: catkin_make the generated package, run it under a roscore with gatewayd.

Debian 12's own ROS 1 (roscpp, catkin, roscore, rostopic; tools/deps.sh installs them). The package is built
once per module; each test runs gatewayd on a pymodbus server and a simulated JBD BMS (on a pty), the generated
node, and rostopic.
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import signal
import socket
import subprocess
import time
import xmlrpc.client
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from gatewayd import health
from gatewayd.codegen.header import render_header
from gatewayd.codegen.ros1 import render_ros1
from gatewayd.config import loads
from gatewayd.model import Encoding, Register, Table
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import layout_of
from gatewayd.shm.peer import Peer
from tests import cpeer
from tests.rig import Rig, until
from tools.sim.bms import Battery, BmsSim
from tools.sim.server import SimServer

ROS_TOOLS = ("catkin_make", "roscore", "rostopic", "g++", "cmake")
ROSPY_MSGS = ("std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs")  # rostopic needs their Python side


def _missing() -> list[str]:
    missing = [t for t in ROS_TOOLS if shutil.which(t, path="/usr/bin:/bin") is None]
    if os.path.exists("/usr/bin/python3"):
        for pkg in ROSPY_MSGS:
            probe = subprocess.run(["/usr/bin/python3", "-c", f"import {pkg}.msg"], capture_output=True, check=False)
            if probe.returncode != 0:
                missing.append(f"python3-{pkg.replace('_', '-')}")
    return missing


MISSING = _missing()
pytestmark = pytest.mark.skipif(bool(MISSING), reason=f"ROS 1 not installed here (missing {', '.join(MISSING)}; "
                                "tools/deps.sh installs Debian's ROS 1)")

PACKAGE = "gatewayd_r1test"
U = f"{os.getpid()}"  # segment names are baked into the built node, so one suffix for the module

MAP = """
gateway:
  shm: {{mode: "0660", group: null, lock_timeout: 50ms}}
  health: {{segment: r1health_@U@, period: 200ms}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
  bms_uart: {{kind: serial, device: "{bms}", timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
types:
  Tool:
    members:
      x: {{type: REAL, offset: 0}}
      y: {{type: REAL, offset: 2}}
  Vec:
    members:
      x: {{type: REAL, offset: 0}}
      y: {{type: REAL, offset: 2}}
      z: {{type: REAL, offset: 4}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 50ms
    segments:
      r1state_@U@:
        direction: to_ros
        fields:
          part_present: {{type: BOOL,  from: {{coil: 0}}}}
          belt_speed:   {{type: REAL,  from: {{holding: 10, encoding: float32}}, unit: m/s}}
          parts_count:  {{type: UDINT, from: {{input: 4, encoding: uint32}}}}
          label:        {{type: "STRING[16]", from: {{holding: 30, count: 8}}}}
          temps:        {{type: "ARRAY[0..2] OF INT", from: {{input: 10}}}}
      r1conv_@U@:
        direction: to_ros
        ros:
          topic: /t@U@/line1/conveyor
          type: std_msgs/Float64MultiArray
          qos: {{depth: 1, durability: transient_local}}
        fields:
          belt_speed:  {{type: REAL, from: {{holding: 10, encoding: float32}}}}
          parts_count: {{type: UDINT, from: {{input: 4, encoding: uint32}}}}
      r1pack_@U@:
        direction: to_ros
        ros:
          topic: /t@U@/battery/state
          type: sensor_msgs/BatteryState
          fields: {{voltage: volts, current: amps, percentage: soc}}
        fields:
          volts: {{type: REAL, from: {{holding: 0, encoding: float32}}, unit: V}}
          amps:  {{type: REAL, from: {{holding: 2, encoding: float32}}, unit: A}}
          soc:   {{type: REAL, from: {{holding: 4, encoding: float32}}, scale: 0.01}}
      r1pose_@U@:
        direction: to_ros
        fields:
          tool: {{type: Tool, from: {{holding: 100}}}}
          when: {{type: TIME, from: {{holding: 110}}}}
      r1more_@U@:
        direction: to_ros
        fields:
          tools: {{type: "ARRAY[0..1] OF Tool", from: {{holding: 120}}}}
      r1twist_@U@:
        direction: to_ros
        ros: {{type: geometry_msgs/Twist, fields: {{linear: lin, angular.z: turn}}}}
        fields:
          lin:  {{type: Vec, from: {{holding: 130}}}}
          turn: {{type: REAL, from: {{holding: 46, encoding: float32}}}}
      r1joints_@U@:
        direction: to_ros
        ros: {{type: sensor_msgs/JointState, fields: {{position: joints, "velocity[1]": turn}}}}
        fields:
          joints: {{type: "ARRAY[0..1] OF LREAL", from: {{holding: 140, encoding: float64}}}}
          turn:   {{type: REAL, from: {{holding: 46, encoding: float32}}}}
      r1arr_@U@:
        direction: to_device
        ros: {{type: std_msgs/Int32MultiArray}}
        fields:
          a: {{type: DINT, to: {{holding: 200, encoding: int32}}}}
          b: {{type: "ARRAY[0..1] OF DINT", to: {{holding: 202, encoding: int32}}}}
      r1jcmd_@U@:
        direction: to_device
        ros: {{type: sensor_msgs/JointState, fields: {{position: targets}}}}
        fields:
          targets: {{type: "ARRAY[0..1] OF LREAL", to: {{holding: 210, encoding: float64}}}}
      r1cmd_@U@:
        direction: to_device
        deadman: 500ms
        ros: {{topic: /t@U@/cmd_vel, type: geometry_msgs/Twist, fields: {{linear.x: speed, angular.z: turn}}}}
        fields:
          speed: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: -2, max: 2, safe: 0}}
          turn:  {{type: REAL, to: {{holding: 42, encoding: float32}}, safe: 0}}
      r1mode_@U@:
        direction: to_device
        fields:
          mode:  {{type: UINT, to: {{holding: 50}}}}
          label: {{type: "STRING[8]", to: {{holding: 52, count: 4}}}}
          when:  {{type: TIME, to: {{holding: 56}}}}
          names: {{type: "ARRAY[0..1] OF STRING[4]", to: {{holding: 60, count: 2}}}}
  bms:
    bus: bms_uart
    protocol: jbd
    poll: 100ms
    cells: 4
    temperatures: 2
    segment: r1bms_@U@
    state_file: energy.json
""".replace("@U@", U)

BELT = Register(Table.HOLDING, 10, Encoding.FLOAT32)
COUNT = Register(Table.INPUT, 4, Encoding.UINT32)
LABEL = Register(Table.HOLDING, 30, Encoding.STRING, count=8)
PART = Register(Table.COIL, 0, Encoding.BIT)
VOLTS = Register(Table.HOLDING, 0, Encoding.FLOAT32)
AMPS = Register(Table.HOLDING, 2, Encoding.FLOAT32)
SOC = Register(Table.HOLDING, 4, Encoding.FLOAT32)
SPEED = Register(Table.HOLDING, 40, Encoding.FLOAT32)
TURN = Register(Table.HOLDING, 42, Encoding.FLOAT32)
MODE = Register(Table.HOLDING, 50, Encoding.UINT16)
CMD_LABEL = Register(Table.HOLDING, 52, Encoding.STRING, count=4)
CMD_SECS = Register(Table.HOLDING, 56, Encoding.UINT32)
CMD_NAME_1 = Register(Table.HOLDING, 62, Encoding.STRING, count=2)
TURN_IN = Register(Table.HOLDING, 46, Encoding.FLOAT32)  # read only: the command segment writes 42 (safe: 0)
VEC_X = Register(Table.HOLDING, 130, Encoding.FLOAT32)
VEC_Z = Register(Table.HOLDING, 134, Encoding.FLOAT32)
JOINT_1 = Register(Table.HOLDING, 144, Encoding.FLOAT64)
TOOLS_1_Y = Register(Table.HOLDING, 126, Encoding.FLOAT32)
ARR_A = Register(Table.HOLDING, 200, Encoding.INT32)
ARR_B1 = Register(Table.HOLDING, 204, Encoding.INT32)
TARGET_0 = Register(Table.HOLDING, 210, Encoding.FLOAT64)
TARGET_1 = Register(Table.HOLDING, 214, Encoding.FLOAT64)
TOOL_X = Register(Table.HOLDING, 100, Encoding.FLOAT32)
TOOL_Y = Register(Table.HOLDING, 102, Encoding.FLOAT32)
WHEN_SECS = Register(Table.HOLDING, 110, Encoding.UINT32)
WHEN_NSECS = Register(Table.HOLDING, 112, Encoding.UINT32)


def _system_env(tmp: Path) -> dict[str, str]:
    """Debian's python3 and tools first: catkin must not see the test venv's interpreter."""
    return {"PATH": "/usr/bin:/bin", "HOME": str(tmp), "LANG": "C.UTF-8", "ROS_HOME": str(tmp / "ros"),
            "ROS_LOG_DIR": str(tmp / "ros" / "log")}


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Generate the package from MAP and catkin_make it once; the workspace and its sourced environment."""
    tmp = tmp_path_factory.mktemp("ros1")
    config = loads(MAP.format(plc=1502, bms="/dev/null"), filename=str(tmp / "map.yaml"))
    ws = tmp / "ws"
    render_ros1(config, ws / "src", PACKAGE)
    env = _system_env(tmp)
    build = subprocess.run(["catkin_make", "-DPYTHON_EXECUTABLE=/usr/bin/python3"], cwd=ws, env=env,
                           capture_output=True, text=True, timeout=240)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    sourced = subprocess.run(["bash", "-c", f". {ws}/devel/setup.bash && env -0"], env=env, capture_output=True,
                             text=True, check=True, timeout=30).stdout
    env = dict(line.split("=", 1) for line in sourced.split("\0") if "=" in line)
    return {"ws": ws, "env": env, "node": ws / "devel" / "lib" / PACKAGE / "bridge_node", "tmp": tmp,
            "config": config}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(scope="module")
def ros(built: dict[str, Any]) -> Iterator[dict[str, str]]:
    """A roscore of our own on a free loopback port; the environment that talks to it."""
    port = _free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**built["env"], "ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1"}
    log = open(built["tmp"] / "roscore.log", "wb")  # noqa: SIM115 - closed below
    core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                code, _, _ = xmlrpc.client.ServerProxy(uri).getSystemState("/test")
                if code == 1:
                    break
            except OSError:
                pass
            assert core.poll() is None, (built["tmp"] / "roscore.log").read_text()
            assert time.monotonic() < deadline, "roscore did not come up in 30 s"
            time.sleep(0.1)
        yield env
    finally:
        os.killpg(core.pid, signal.SIGINT)  # the session we started: roscore, rosmaster, rosout
        try:
            core.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(core.pid, signal.SIGKILL)
            core.wait()
        log.close()


class Node:
    """The generated bridge_node as a subprocess."""

    def __init__(self, built: dict[str, Any], env: dict[str, str]) -> None:
        self.log_path = built["tmp"] / f"node_{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen([str(built["node"]), "_poll_rate:=200.0"], env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


async def echo(env: dict[str, str], topic: str, timeout: float = 20.0) -> Any:
    """`rostopic echo -n 1 TOPIC`, parsed (YAML)."""
    proc = await asyncio.create_subprocess_exec("rostopic", "echo", "-n", "1", topic, env=env,
                                                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise AssertionError(f"rostopic echo {topic}: nothing in {timeout} s") from None
    assert proc.returncode == 0, err.decode()
    return yaml.safe_load(out.decode().split("\n---")[0])


async def pub(env: dict[str, str], topic: str, msgtype: str, value: str) -> asyncio.subprocess.Process:
    """`rostopic pub -r 20 TOPIC TYPE VALUE` in the background (a writer that keeps its command alive)."""
    return await asyncio.create_subprocess_exec("rostopic", "pub", "-r", "20", topic, msgtype, value, env=env,
                                                stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)


async def stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        proc.send_signal(signal.SIGINT)
        try:
            await asyncio.wait_for(proc.wait(), 10)
        except TimeoutError:
            proc.kill()
            await proc.wait()



@pytest.fixture
async def system(tmp_path: Path, plc: SimServer, built: dict[str, Any], ros: dict[str, str]) -> Any:
    """gatewayd on the simulators, then the generated node (the documented start order)."""
    link = tmp_path / "ttyBMS"
    rig = Rig(tmp_path, MAP, plc=plc.port, bms=link)
    try:
        async with BmsSim("jbd", link, Battery(cells=4, temperatures=2)), rig:
            node = Node(built, ros)
            try:
                yield rig, node
            finally:
                node.stop()
    finally:
        unlink(f"r1health_{U}")  # gatewayd's own segment: not among the map's, which the rig removes


@pytest.mark.timeout(120)
async def test_device_values_arrive_on_ros_topics(plc: SimServer, system: Any, ros: dict[str, str]) -> None:
    """Device values reach rostopic: generated types (a nested struct, TIME), BatteryState, a Float64MultiArray."""
    rig, node = system
    await plc.set(PART, True)
    await plc.set(BELT, 1.25)
    await plc.set(COUNT, 4242)
    await plc.set(LABEL, "BELT-A")
    await plc.set(VOLTS, 48.5)
    await plc.set(AMPS, -3.25)
    await plc.set(SOC, 87.0)
    await plc.set(TOOL_X, 0.5)
    await plc.set(TOOL_Y, -1.0)
    await plc.set(WHEN_SECS, 1234)
    await plc.set(WHEN_NSECS, 5678)
    await until(lambda: _seg(rig, "r1pack")["quality"] == "GOOD", 10, "first sample")

    state = await echo(ros, f"/r1state_{U}")
    assert state["part_present"] is True
    assert state["belt_speed"] == 1.25
    assert state["parts_count"] == 4242
    assert state["label"] == "BELT-A"
    assert state["temps"] == [0, 0, 0]
    stamp = state["header"]["stamp"]["secs"] + state["header"]["stamp"]["nsecs"] / 1e9
    assert abs(stamp - time.time()) < 30, "stamped with the sample's wall time"

    battery = await echo(ros, f"/t{U}/battery/state")
    assert battery["voltage"] == 48.5
    assert battery["current"] == -3.25
    assert math.isclose(battery["percentage"], 0.87, rel_tol=1e-6)
    assert battery["charge"] == 0.0  # unmapped: the message's default

    # The JBD BMS's own mapping: one cell_temperature per cell, each NaN (unknown; it measures 2 NTCs).
    await until(lambda: rig.dump("bms")["segments"][f"r1bms_{U}"]["quality"] == "GOOD", 10, "a BMS sample")
    pack = await echo(ros, f"/r1bms_{U}")
    assert len(pack["cell_voltage"]) == 4 and all(v > 2.0 for v in pack["cell_voltage"])
    assert len(pack["cell_temperature"]) == len(pack["cell_voltage"])
    assert all(math.isnan(float(t)) for t in pack["cell_temperature"])  # rostopic prints nan, YAML's string
    assert 20.0 < pack["temperature"] < 40.0 and pack["power_supply_technology"] == 0

    conveyor = await echo(ros, f"/t{U}/line1/conveyor")
    assert conveyor["data"] == [1.25, 4242.0]

    pose = await echo(ros, f"/r1pose_{U}")
    assert pose["tool"] == {"x": 0.5, "y": -1.0}
    assert pose["when"] == {"secs": 1234, "nsecs": 5678}

    diagnostics = await echo(ros, "/diagnostics")
    by_name = {s["name"]: s for s in diagnostics["status"]}
    ours = by_name[f"gatewayd/conveyor/r1state_{U}"]
    assert ours["message"] == "GOOD" and ours["level"] == 0 and ours["hardware_id"] == "conveyor"
    # No command yet: the device holds the safe values gatewayd wrote at start, and the diagnostics say so.
    assert by_name[f"gatewayd/conveyor/r1cmd_{U}"]["message"] == "GOOD, the device holds the safe values"
    values = {kv["key"]: kv["value"] for kv in by_name[f"gatewayd/conveyor/r1cmd_{U}"]["values"]}
    assert values["age_s"] == "never written" and values["writer_seq"] == "0"
    assert float({kv["key"]: kv["value"] for kv in ours["values"]}["age_s"]) >= 0
    assert node.proc.poll() is None, node.log()


@pytest.mark.timeout(120)
async def test_structs_arrays_and_elements_both_ways(plc: SimServer, system: Any, ros: dict[str, str]) -> None:
    """Arrays of structs, a struct into a sub-message, array and element mappings out; MultiArray and arrays in."""
    rig, node = system
    await plc.set(TOOLS_1_Y, 4.5)
    await plc.set(VEC_X, 0.25)
    await plc.set(VEC_Z, -0.5)
    await plc.set(TURN_IN, 1.5)
    await plc.set(JOINT_1, 3.0)
    await until(lambda: _seg(rig, "r1joints")["fields"]["joints"]["value"] == [0.0, 3.0], 10, "first sample")
    more = await echo(ros, f"/r1more_{U}")
    assert more["tools"] == [{"x": 0.0, "y": 0.0}, {"x": 0.0, "y": 4.5}]
    twist = await echo(ros, f"/r1twist_{U}")
    assert twist["linear"] == {"x": 0.25, "y": 0.0, "z": -0.5} and twist["angular"]["z"] == 1.5
    joints = await echo(ros, f"/r1joints_{U}")
    assert joints["position"] == [0.0, 3.0] and joints["velocity"] == [0.0, 1.5] and joints["name"] == []
    arr = await pub(ros, f"/r1arr_{U}", "std_msgs/Int32MultiArray", "{data: [-7, 8, 9]}")
    jcmd = await pub(ros, f"/r1jcmd_{U}", "sensor_msgs/JointState", "{position: [0.5]}")
    try:
        await until(lambda: _all_equal(plc, {ARR_A: -7, ARR_B1: 9}), 20, "data[0], data[2] into a, b[1]")
        # position[0] into targets[0]; a short message array zero-fills the rest, as robin_bridge does
        await until(lambda: _all_equal(plc, {TARGET_0: 0.5, TARGET_1: 0.0}), 20, "position into targets")
    finally:
        await stop(arr)
        await stop(jcmd)
    assert node.proc.poll() is None, node.log()


@pytest.mark.timeout(120)
async def test_node_reattaches_when_the_segment_is_recreated(plc: SimServer, system: Any, ros: dict[str, str]) -> None:
    """After `gatewayctl clean` unlinks a live segment, gatewayd re-creates it and the node follows to the new one."""
    rig, node = system
    await plc.set(BELT, 0.75)
    await until(lambda: _seg(rig, "r1state")["fields"]["belt_speed"]["value"] == 0.75, 10, "first sample")
    before = os.stat(f"/dev/shm/r1state_{U}").st_ino
    assert unlink(f"r1state_{U}") == 3
    await until(lambda: os.path.exists(f"/dev/shm/r1state_{U}.meta"), 10, "gatewayd to re-create the segment")
    await plc.set(BELT, 2.25)
    await until(lambda: _seg(rig, "r1state")["fields"]["belt_speed"]["value"] == 2.25, 10, "a new sample")
    for _ in range(5):  # the first message may still be one from before the new value
        state = await echo(ros, f"/r1state_{U}")
        if state["belt_speed"] == 2.25:
            break
    assert state["belt_speed"] == 2.25
    assert os.stat(f"/dev/shm/r1state_{U}").st_ino != before
    assert node.proc.poll() is None, node.log()


@pytest.mark.timeout(120)
async def test_a_lost_device_shows_in_diagnostics_and_stops_the_samples(
    plc: SimServer, system: Any, ros: dict[str, str]
) -> None:
    """With the device gone, the topic gets no new samples (no blind copy) and /diagnostics says COMM_LOST."""
    rig, node = system
    await until(lambda: _seg(rig, "r1state")["quality"] == "GOOD", 10, "first sample")
    await plc.stop()
    await until(lambda: _seg(rig, "r1state")["quality"] == "COMM_LOST", 10, "COMM_LOST")
    status: dict[str, Any] = {}
    for _ in range(5):  # an array published before the loss may still be the one rostopic sees first
        array = await echo(ros, "/diagnostics")
        status = {s["name"]: s for s in array["status"]}[f"gatewayd/conveyor/r1state_{U}"]
        if status["message"] == "COMM_LOST":
            break
    assert status["message"] == "COMM_LOST" and status["level"] == 2, status
    values = {kv["key"]: kv["value"] for kv in status["values"]}
    seq = int(values["seq"])
    assert values["quality"] == "COMM_LOST" and seq == _seg(rig, "r1state")["seq"]
    with pytest.raises(AssertionError, match="nothing in"):
        await echo(ros, f"/r1state_{U}", timeout=3.0)  # not latched, and nothing new to publish
    assert node.proc.poll() is None, node.log()


async def _health_of(env: dict[str, str], want: dict[str, str], timeout: float = 15.0) -> dict[str, Any]:
    """The statuses of the first /diagnostics array whose device and bus statuses have the wanted messages."""
    deadline = time.monotonic() + timeout
    while True:
        array = await echo(env, "/diagnostics")
        statuses = {s["name"]: s for s in array["status"]}
        if all(statuses.get(name, {}).get("message", "").startswith(text) for name, text in want.items()):
            return statuses
        assert time.monotonic() < deadline, f"no /diagnostics with {want}: last {statuses}"


@pytest.mark.timeout(120)
async def test_device_and_bus_health_on_diagnostics_while_the_plc_dies_and_returns(
    plc: SimServer, system: Any, built: dict[str, Any], ros: dict[str, str]
) -> None:
    """/diagnostics has one status per device and per bus from the health segment: OK, then ERROR with the
    reason while the PLC simulator is gone, then OK again; names, keys and spellings are gatewayd.health's."""
    _, node = system
    plan = health.plan_of(built["config"])
    assert plan is not None
    statuses = await _health_of(ros, {"gatewayd/conveyor": "GOOD", "gatewayd/bus/plc": "up"})
    conveyor, bus = statuses["gatewayd/conveyor"], statuses["gatewayd/bus/plc"]
    assert conveyor["level"] == health.OK and bus["level"] == health.OK
    assert conveyor["hardware_id"] == f"unit 1 on plc (127.0.0.1:{plc.port})"  # the running map's port
    assert bus["hardware_id"] == f"127.0.0.1:{plc.port}"
    assert statuses["gatewayd/bms"]["hardware_id"].startswith("jbd on bms_uart (")
    # The C++ spells every key as gatewayd.health does (the same picture read here through a peer).
    picture = Peer(plan.segment.name, layout_of(plan.segment)).read()
    python = {s["name"]: s for s in health.diagnostics(plan, picture.values)}
    for name in ("gatewayd/conveyor", "gatewayd/bms", "gatewayd/bus/plc", "gatewayd/bus/bms_uart"):
        assert [kv["key"] for kv in statuses[name]["values"]] == [kv["key"] for kv in python[name]["values"]]
    values = {kv["key"]: kv["value"] for kv in conveyor["values"]}
    assert values["state"] == "GOOD" and values["poll_ms"] == "50" and values["deadman"] in ("unarmed", "armed")
    assert {kv["key"]: kv["value"] for kv in statuses["gatewayd/bms"]["values"]}["protection_bits"] == "0x0000"

    await plc.stop()
    statuses = await _health_of(ros, {"gatewayd/conveyor": "COMM_LOST", "gatewayd/bus/plc": "down"})
    conveyor = statuses["gatewayd/conveyor"]
    assert conveyor["level"] == health.ERROR and statuses["gatewayd/bus/plc"]["level"] == health.ERROR
    reason = {kv["key"]: kv["value"] for kv in conveyor["values"]}["last_error"]
    # The message is the state and the reason, cut like every text of the segment (a long reason loses its end).
    assert reason and conveyor["message"] == f"COMM_LOST: {reason}"[: health.TEXT], conveyor
    assert statuses["gatewayd/bms"]["level"] == health.OK  # the other devices are not touched

    await plc.start()
    statuses = await _health_of(ros, {"gatewayd/conveyor": "GOOD", "gatewayd/bus/plc": "up"})
    values = {kv["key"]: kv["value"] for kv in statuses["gatewayd/conveyor"]["values"]}
    # The outage shows in the counters as a reconnect (a refused connection counts against the bus, not as a
    # device error, so `errors` may stay 0 when the PLC was gone before the next poll).
    assert statuses["gatewayd/conveyor"]["level"] == health.OK and int(values["reconnects"]) >= 1
    assert int({kv["key"]: kv["value"] for kv in statuses["gatewayd/bus/plc"]["values"]}["reconnects"]) >= 1
    assert node.proc.poll() is None, node.log()


@pytest.mark.timeout(120)
async def test_commands_reach_the_device_and_the_deadman_fires_when_they_stop(
    plc: SimServer, system: Any, ros: dict[str, str]
) -> None:
    """rostopic pub of a Twist drives the device; when the publisher stops, the deadman writes the safe value."""
    rig, node = system
    await until(lambda: _seg(rig, "r1cmd")["quality"] == "GOOD", 10, "command segment GOOD")
    writer = await pub(ros, f"/t{U}/cmd_vel", "geometry_msgs/Twist", "{linear: {x: 1.5}, angular: {z: -0.25}}")
    try:
        await until(lambda: _all_equal(plc, {SPEED: 1.5, TURN: -0.25}), 20, "the Twist at the device")
        seg = _seg(rig, "r1cmd")
        assert seg["writer_seq"] > 0 and seg["result"] == "APPLIED", seg
        first = seg["writer_seq"]
        await until(lambda: _seg(rig, "r1cmd")["writer_seq"] > first + 2, 5, "one command per message")
    finally:
        await stop(writer)
    await until(lambda: _all_equal(plc, {SPEED: 0.0, TURN: 0.0}), 5, "the deadman's safe values")
    fired = [e for e in rig.events() if e.get("event") == "deadman fired" and e.get("segment") == f"r1cmd_{U}"]
    assert fired, rig.log()
    assert node.proc.poll() is None, node.log()


@pytest.mark.timeout(120)
async def test_generated_command_type_and_segments_survive_the_node(
    plc: SimServer, system: Any, ros: dict[str, str]
) -> None:
    """A generated command type from rostopic reaches the device; the node leaves gatewayd's segments alone."""
    rig, node = system
    await until(lambda: _seg(rig, "r1mode")["quality"] == "GOOD", 10, "command segment GOOD")
    value = "{mode: 3, label: 'ab', when: {secs: 77, nsecs: 5}, names: ['x', 'cdefg']}"
    writer = await pub(ros, f"/r1mode_{U}", f"{PACKAGE}/R1mode{U}", value)
    try:
        want = {MODE: 3, CMD_LABEL: "ab", CMD_SECS: 77, CMD_NAME_1: "cdef"}  # the name cut to STRING[4]
        await until(lambda: _all_equal(plc, want), 20, "the command at the device")  # one write per register run
    finally:
        await stop(writer)
    inode = os.stat(f"/dev/shm/r1mode_{U}").st_ino
    assert node.stop() == 0, node.log()
    assert os.stat(f"/dev/shm/r1mode_{U}").st_ino == inode
    assert os.path.exists(f"/dev/shm/sem.r1state_{U}")


def _seg(rig: Rig, base: str) -> dict[str, Any]:
    """gatewayctl dump's view of one of MAP's segments."""
    seg: dict[str, Any] = rig.dump("conveyor")["segments"][f"{base}_{U}"]
    return seg


async def _all_equal(server: SimServer, want: dict[Register, object]) -> bool:
    """Whether every register holds its value now."""
    return all([await server.get(r) == v for r, v in want.items()])


@pytest.mark.timeout(120)
async def test_node_first_with_plain_robin_peers_and_no_gatewayd(
    built: dict[str, Any], ros: dict[str, str], tmp_path: Path
) -> None:
    """Node started first, no gatewayd: it creates the objects robin_bridge-style, publishes on change, writes
    commands an unmodified ROBIN peer reads, and on exit unlinks what it created (only that)."""
    config = built["config"]
    names = [s.name for _, s in config.segments()]
    header = tmp_path / "structs.h"
    header.write_text(render_header(config))
    layouts = {s.name: layout_of(s) for _, s in config.segments()}
    state, mode = f"r1state_{U}", f"r1mode_{U}"
    state_peer = await asyncio.to_thread(cpeer.build_peer, tmp_path / "a", header, layouts[state])
    mode_peer = await asyncio.to_thread(cpeer.build_peer, tmp_path / "b", header, layouts[mode])
    node = Node(built, ros)
    try:
        await until(lambda: all(os.path.exists(f"/dev/shm/{n}") for n in names), 10, "the node to create segments")
        assert not os.path.exists(f"/dev/shm/{state}.meta")  # the sidecar is gatewayd's alone
        with cpeer.start_peer(state_peer, state, keep=True) as plc_side, \
                cpeer.start_peer(mode_peer, mode, keep=True) as reader:
            listen = asyncio.ensure_future(echo(ros, f"/{state}"))
            speed = 0.5
            while not listen.done():  # a ROBIN writer changing its variable; each change is one message
                plc_side.write({"belt_speed": speed, "parts_count": 7})
                speed += 0.25
                await asyncio.wait([listen], timeout=0.2)
            got = listen.result()
            assert got["belt_speed"] >= 0.5 and got["parts_count"] == 7
            writer = await pub(ros, f"/{mode}", f"{PACKAGE}/R1mode{U}", "{mode: 2, label: 'robin'}")
            try:
                await until(lambda: reader.read()[0]["mode"] == "2", 20, "the ROBIN peer to see the command")
                assert reader.read()[0]["label"] == "robin"
            finally:
                await stop(writer)
        assert node.stop() == 0, node.log()
        assert not any(os.path.exists(f"/dev/shm/{n}") for n in names), "created by the node: unlinked on exit"
    finally:
        node.stop()
        for n in names:
            unlink(n)
