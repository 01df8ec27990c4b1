"""The generated ROS 2 packages: complete, compilable, importable without rclpy, sane metadata, byte-identical.

ROS 2 is not installable here, so colcon cannot build them: the Python compiles, imports (rclpy only in the
entry point), passes pyflakes-level lint, the bindings agree with the map's layouts, package.xml/setup.py/
setup.cfg say what ament_python and `ros2 run` need, and the .msg files parse as ROS 2 messages (rosbags).
"""

from __future__ import annotations

import ast
import json
import os
import py_compile
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from gatewayd.codegen.ros2 import default_package, render_ros2
from gatewayd.config import load
from gatewayd.model import Config
from gatewayd.shm.layout import layout_of
from tests.rig import REPO
from tests.test_codegen_ros2_cdr import build, store

CELL_MAP = """\
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  line:
    bus: plc
    poll: 100ms
    segments:
      conveyor_state:
        direction: to_ros
        ros: {topic: /line1/conveyor, type: std_msgs/Float64MultiArray, qos: {depth: 1, durability: transient_local}}
        fields:
          belt_speed:  {type: REAL, from: {holding: 10, encoding: float32}}
          parts_count: {type: UDINT, from: {input: 4, encoding: uint32}}
      pack_state:
        direction: to_ros
        ros:
          topic: /battery/state
          type: sensor_msgs/BatteryState
          fields: {voltage: volts, current: amps, percentage: soc}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}, unit: V}
          amps:  {type: REAL, from: {holding: 2, encoding: float32}, unit: A}
          soc:   {type: REAL, from: {holding: 4, encoding: float32}, scale: 0.01}
      wheel_cmd:
        direction: to_device
        deadman: 500ms
        ros: {topic: cmd_vel, type: geometry_msgs/Twist, fields: {linear.x: v, angular.z: w}}
        fields:
          v: {type: REAL, to: {holding: 20, encoding: float32}, safe: 0}
          w: {type: REAL, to: {holding: 22, encoding: float32}, safe: 0}
      lamp_cmd:
        direction: to_device
        fields:
          lamp: {type: BOOL, to: {coil: 3}}
          note: {type: "STRING[8]", to: {holding: 30}}
"""

STRUCTS_MAP = REPO / "tests" / "maps" / "good" / "structs.yaml"


@pytest.fixture
def cell(tmp_path: Path) -> Config:
    path = tmp_path / "cell.yaml"
    path.write_text(CELL_MAP)
    return load(path)


def rendered(config: Config, out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in render_ros2(config, out)}


def test_package_files_and_metadata(cell: Config, tmp_path: Path) -> None:
    """Both packages with every file ament_python/rosidl need; package.xml depends on every message package used."""
    out = tmp_path / "src"
    files = rendered(cell, out)
    pkg = default_package(cell)
    assert pkg == "gatewayd_cell"
    assert set(files) == {
        f"{pkg}/package.xml", f"{pkg}/setup.py", f"{pkg}/setup.cfg", f"{pkg}/resource/{pkg}",
        f"{pkg}/{pkg}/__init__.py", f"{pkg}/{pkg}/node.py", f"{pkg}/{pkg}/bindings.py",
        f"{pkg}/launch/bridge.launch.py",
        f"{pkg}_msgs/package.xml", f"{pkg}_msgs/CMakeLists.txt", f"{pkg}_msgs/msg/LampCmd.msg",
    }
    manifest = ET.fromstring(files[f"{pkg}/package.xml"])
    assert manifest.get("format") == "3" and manifest.findtext("name") == pkg
    assert manifest.findtext("export/build_type") == "ament_python"
    assert manifest.find("maintainer") is not None and manifest.find("maintainer").get("email")  # type: ignore[union-attr]
    depends = {e.text for e in manifest.findall("exec_depend")}
    assert {"rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs", f"{pkg}_msgs"} <= depends
    msgs = ET.fromstring(files[f"{pkg}_msgs/package.xml"])
    assert msgs.findtext("name") == f"{pkg}_msgs" and msgs.findtext("member_of_group") == "rosidl_interface_packages"
    assert msgs.findtext("export/build_type") == "ament_cmake"
    assert {e.text for e in msgs.findall("buildtool_depend")} == {"ament_cmake", "rosidl_default_generators"}
    cmake = files[f"{pkg}_msgs/CMakeLists.txt"].decode()
    assert f"project({pkg}_msgs)" in cmake and '"msg/LampCmd.msg"' in cmake and "rosidl_generate_interfaces" in cmake
    assert files[f"{pkg}/setup.cfg"].decode().split() == [
        "[develop]", f"script_dir=$base/lib/{pkg}", "[install]", f"install_scripts=$base/lib/{pkg}"
    ]
    assert files[f"{pkg}/resource/{pkg}"] == b""


def setup_kwargs(source: str) -> dict[str, object]:
    """The literal keyword arguments of the setup() call in a setup.py, `package_name` substituted."""
    tree = ast.parse(source)
    names = {t.id: ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
             for t in n.targets if isinstance(t, ast.Name)}
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")

    def value(node: ast.expr) -> object:
        if isinstance(node, ast.Name):
            return names[node.id]
        if isinstance(node, ast.BinOp):
            return value(node.left) + value(node.right)  # type: ignore[operator]
        if isinstance(node, ast.List | ast.Tuple):
            return [value(e) for e in node.elts]
        if isinstance(node, ast.Dict):
            return {value(k): value(v) for k, v in zip(node.keys, node.values, strict=True)}  # type: ignore[arg-type]
        return ast.literal_eval(node)

    return {k.arg: value(k.value) for k in call.keywords if k.arg}


def test_setup_py_installs_what_ros2_run_and_launch_need(cell: Config, tmp_path: Path) -> None:
    """setup.py: the package, the ament index marker, package.xml, the launch file, `bridge` -> node:main."""
    out = tmp_path / "src"
    render_ros2(cell, out)
    pkg = default_package(cell)
    kwargs = setup_kwargs((out / pkg / "setup.py").read_text())
    assert kwargs["name"] == pkg and kwargs["packages"] == [pkg]
    assert kwargs["entry_points"] == {"console_scripts": [f"bridge = {pkg}.node:main"]}
    data = {d: files for d, files in kwargs["data_files"]}  # type: ignore[attr-defined]
    assert data == {
        "share/ament_index/resource_index/packages": [f"resource/{pkg}"],
        f"share/{pkg}": ["package.xml"],
        f"share/{pkg}/launch": ["launch/bridge.launch.py"],
    }
    for files in data.values():
        for f in files:
            assert (out / pkg / f).exists(), f
    launch = (out / pkg / "launch" / "bridge.launch.py").read_text()
    assert f'package="{pkg}"' in launch and 'executable="bridge"' in launch


@pytest.mark.parametrize("which", ["cell", "structs"])
def test_generated_python_compiles_lints_and_imports_without_rclpy(which: str, cell: Config, tmp_path: Path) -> None:
    """Every generated .py compiles and has no undefined name; the node imports with no rclpy (only main() needs
    it) and no daemon dependency, and its bindings carry exactly the map's layouts."""
    config = cell if which == "cell" else load(STRUCTS_MAP)
    out = tmp_path / "src"
    written = render_ros2(config, out)
    for path in written:
        if path.suffix == ".py":
            py_compile.compile(str(path), doraise=True)
    ruff = Path(sys.executable).with_name("ruff")
    if ruff.exists():
        lint = subprocess.run([str(ruff), "check", "--isolated", "--select", "F", str(out)],
                              capture_output=True, text=True, timeout=60, check=False)
        assert lint.returncode == 0, lint.stdout + lint.stderr
    pkg = default_package(config)
    probe = f"""
import importlib.abc, json, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {{"rclpy", "rosidl_runtime_py", "pymodbus", "structlog", "yaml", "canopen", "can",
                                   "cantools", "serial", "rosbags"}}:
            raise ImportError(name)
sys.meta_path.insert(0, Block())
sys.path.insert(0, {str(out / pkg)!r})
import {pkg}.node as node
from {pkg}.bindings import BINDINGS, LAYOUT_HASHES, SEGMENTS
node.check_layouts()
topics = [[b.segment, b.topic, b.type, b.qos.durability] for b in BINDINGS]
print(json.dumps({{"hashes": LAYOUT_HASHES, "topics": topics, "main": callable(node.main)}}))
"""
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=60,
                          check=False)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["main"] is True
    assert report["hashes"] == {s.name: layout_of(s).hash for _, s in config.segments()}
    if which == "cell":
        assert report["topics"] == [
            ["conveyor_state", "/line1/conveyor", "std_msgs/msg/Float64MultiArray", "transient_local"],
            ["pack_state", "/battery/state", "sensor_msgs/msg/BatteryState", "volatile"],
            ["wheel_cmd", "cmd_vel", "geometry_msgs/msg/Twist", "volatile"],
            ["lamp_cmd", "lamp_cmd", "gatewayd_cell_msgs/msg/LampCmd", "volatile"],
        ]


def test_msg_files_are_valid_ros2_messages(tmp_path: Path) -> None:
    """The rosidl package's .msg files parse as ROS 2 messages, reference each other, and serialise."""
    config = load(STRUCTS_MAP)
    out = tmp_path / "src"
    render_ros2(config, out)
    msgs = f"{default_package(config)}_msgs"
    texts = {p.stem: p.read_text() for p in sorted((out / msgs / "msg").glob("*.msg"))}
    assert set(texts) == {"Arm", "Joint", "Hc10State", "Hc10Cmd"}
    cmake = (out / msgs / "CMakeLists.txt").read_text()
    assert all(f'"msg/{name}.msg"' in cmake for name in texts)
    typestore = store(texts, msgs)
    for name in texts:
        msgtype = f"{msgs}/msg/{name}"
        message = build(typestore, msgtype, {})
        assert typestore.deserialize_cdr(typestore.serialize_cdr(message, msgtype), msgtype) is not None


def test_regeneration_is_byte_identical(cell: Config, tmp_path: Path) -> None:
    """An unchanged map gives the same bytes in every file, loaded again and written to another directory."""
    first = rendered(cell, tmp_path / "a")
    copy = tmp_path / "elsewhere"
    copy.mkdir()
    shutil.copyfile(cell.path, copy / cell.path.name)
    assert rendered(load(copy / cell.path.name), tmp_path / "b") == first
    assert rendered(load(STRUCTS_MAP), tmp_path / "c") == rendered(load(STRUCTS_MAP), tmp_path / "d")


def test_gatewayctl_codegen_writes_both_outputs(cell: Config, tmp_path: Path) -> None:
    """`gatewayctl codegen ros2 MAP -o DIR --package P` and `codegen plcopen MAP -o FILE` write what the
    generators give; a rerun leaves unchanged files untouched (colcon does not rebuild them)."""
    from gatewayd.codegen.plcopen import render_plcopen
    from gatewayd.ctl.main import main

    out = tmp_path / "src"
    assert main(["codegen", "ros2", str(cell.path), "-o", str(out), "--package", "cell_bridge"]) == 0
    node = out / "cell_bridge" / "cell_bridge" / "node.py"
    assert node.exists() and (out / "cell_bridge_msgs" / "msg" / "LampCmd.msg").exists()
    os.utime(node, ns=(10**18, 10**18))  # a mark a rewrite would replace
    assert main(["codegen", "ros2", str(cell.path), "-o", str(out), "--package", "cell_bridge"]) == 0
    assert node.stat().st_mtime_ns == 10**18
    xml = tmp_path / "cell.xml"
    assert main(["codegen", "plcopen", str(cell.path), "-o", str(xml)]) == 0
    assert xml.read_bytes() == render_plcopen(cell)


def test_names_ros2_refuses_are_errors(tmp_path: Path) -> None:
    """An upper-case field or a bad package name is a ValueError, not a package colcon would reject later."""
    path = tmp_path / "m.yaml"
    path.write_text(CELL_MAP.replace("lamp: {type: BOOL", "Lamp: {type: BOOL"))
    with pytest.raises(ValueError, match="ros2"):
        render_ros2(load(path), tmp_path / "src")
    path.write_text(CELL_MAP)
    with pytest.raises(ValueError, match="package name"):
        render_ros2(load(path), tmp_path / "src", package="Bad__name")
