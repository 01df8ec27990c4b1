"""`gatewayctl codegen ros1`: the catkin package's files, byte-identical regeneration, refusals, the CLI.

The package is built and run against real roscpp in tests/test_codegen_ros1_e2e.py; these tests need no ROS.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest

from gatewayd.codegen.header import render_header
from gatewayd.codegen.ros1 import default_package, files_ros1, render_ros1
from gatewayd.config import load, loads
from gatewayd.ctl.main import main
from gatewayd.errors import ConfigError
from tests.rig import REPO
from tests.test_rosmap import ISSUE

DEMO = REPO / "etc" / "gatewayd.yaml"


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_regenerating_an_unchanged_map_gives_identical_bytes(tmp_path: Path) -> None:
    """Two runs (and a run into a folder that already has the package) write the same bytes, files untouched."""
    config = load(DEMO)
    first = render_ros1(config, tmp_path / "a")
    render_ros1(load(DEMO), tmp_path / "b")
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    mtimes = {p: p.stat().st_mtime_ns for p in first}
    assert render_ros1(load(DEMO), tmp_path / "a") == first
    assert {p: p.stat().st_mtime_ns for p in first} == mtimes


def test_package_layout_of_the_issue_map() -> None:
    """msg files for generated types only, the map's header, the node, CMake, package.xml with every msg package."""
    config = loads(ISSUE, "issue.yaml")
    files = files_ros1(config, "gw")
    assert sorted(f for f in files if f.startswith("msg/")) == ["msg/ArmPose.msg", "msg/Axis.msg"]
    assert files["include/gw/structs.h"] == render_header(config)
    assert files["include/gw/gatewayd_meta.h"] == (REPO / "gatewayd" / "shm" / "gatewayd_meta.h").read_text()
    assert {"CMakeLists.txt", "package.xml", "launch/bridge.launch", "src/bridge_node.cpp",
            "src/shm_segment.cpp", "include/gw/shm_segment.h", "include/gw/bridge.h"} <= set(files)
    xml = ET.fromstring(files["package.xml"])
    depends = {d.text for d in xml.iter("depend")}
    assert {"roscpp", "std_msgs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs"} <= depends
    assert xml.findtext("name") == "gw"
    assert "  ArmPose.msg\n  Axis.msg\n" in files["CMakeLists.txt"]
    assert all("@PKG@" not in text for text in files.values())


def test_node_wires_a_publisher_per_to_ros_and_a_subscriber_per_to_device_segment() -> None:
    """One bridge.publish per to_ros segment, one bridge.subscribe per to_device segment, with their topics."""
    config = loads(ISSUE, "issue.yaml")
    node = files_ros1(config, "gw")["src/bridge_node.cpp"]
    assert node.count("bridge.publish<") == 4 and node.count("bridge.subscribe<") == 2
    assert ('bridge.publish<::conveyor_state, std_msgs::Float64MultiArray>("conveyor_state", "conveyor", '
            '"/line1/conveyor", 1, true, CONVEYOR_STATE_LAYOUT_HASH, &fill_conveyor_state);') in node
    assert '"wheel_cmd", "conveyor", "wheel_cmd", 1, WHEEL_CMD_LAYOUT_HASH, &take_wheel_cmd' in node
    assert "  m.data.resize(5);" in node  # belt_speed, 3 temps, parts_count
    assert "  put(s.speed, m.linear.x);" in node and "  put(s.turn, m.angular.z);" in node
    assert "  put(m.cell_temperature[1], s.amps);" in node
    assert "void convert(const ::Axis& s, gw::Axis& m);" in node  # the nested struct's own message


def test_refusals_are_value_errors_naming_the_problem() -> None:
    """A package name catkin refuses, and two segments on one topic, stop the generator."""
    config = loads(ISSUE, "issue.yaml")
    with pytest.raises(ValueError, match="catkin"):
        files_ros1(config, "Bad-Name")
    # validate refuses two segments on one topic (tests/maps/bad/ros_topics.yaml); the generator keeps its own
    # check for a Config built in code, without validate.
    with pytest.raises(ConfigError, match="already uses"):
        loads(ISSUE.replace("topic: offset", "topic: /battery/state"), "clash.yaml")
    device = next(d for d in config.devices if any(s.name == "offset_cmd" for s in d.segments))
    segments = tuple(replace(s, ros=replace(s.ros, topic="/battery/state")) if s.name == "offset_cmd" and s.ros
                     else s for s in device.segments)
    clash = replace(config, devices=tuple(replace(d, segments=segments) if d is device else d
                                          for d in config.devices))
    with pytest.raises(ValueError, match="pack_state and offset_cmd both use topic /battery/state"):
        files_ros1(clash, "gw")


def test_cli_codegen_ros1_and_its_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """gatewayctl codegen ros1 MAP -o DIR writes DIR/<package>; without -o it is a usage error."""
    assert main(["codegen", "ros1", str(DEMO), "-o", str(tmp_path)]) == 0
    pkg = default_package(load(DEMO))
    assert pkg == "gatewayd_gatewayd"
    assert (tmp_path / pkg / "package.xml").exists()
    assert main(["codegen", "ros1", str(DEMO), "-o", str(tmp_path), "--package", "line_one"]) == 0
    assert (tmp_path / "line_one" / "src" / "bridge_node.cpp").exists()
    assert main(["codegen", "ros1", str(DEMO)]) == 64
    assert "needs -o DIR" in capsys.readouterr().err
    assert main(["codegen", "ros1", str(DEMO), "-o", str(tmp_path), "--package", "9lives"]) == 78
    assert "catkin" in capsys.readouterr().err
