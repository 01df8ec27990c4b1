"""The ROS mappings that protocol devices build themselves are right for the real message definitions.

A BMS's segment maps to sensor_msgs/BatteryState, the diff drive's to JointState and Twist: built by our config
modules, not written in the map, so they are checked here (against rosbags' ROS 1 and ROS 2 type stores) once,
instead of at every load of every map (which would put rosbags into the daemon).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gatewayd.config import loads
from gatewayd.config.reading import Report
from gatewayd.config.rosmap import check_default_mapping
from gatewayd.config.yamlmarks import ScalarNode

REPO = Path(__file__).resolve().parent.parent

MAPS = {
    "demo": (REPO / "etc" / "gatewayd.yaml").read_text(),
    "daly": """
buses: {u: {kind: serial, device: /dev/ttyS9}}
devices: {pack: {bus: u, protocol: daly, cells: 8, temperatures: 2}}
""",
    "single_drive": """
buses: {c: {kind: canopen, interface: virtual, channel: t}}
devices: {lift: {bus: c, profile: cia402_drive, node: 5}}
""",
}


@pytest.mark.parametrize("name", sorted(MAPS))
def test_driver_built_mappings_check_clean(name: str) -> None:
    config = loads(MAPS[name], f"{name}.yaml")
    mapped = [s for _, s in config.segments() if s.ros is not None and s.ros.type is not None]
    if name != "single_drive":
        assert mapped, "the map has driver-built segments with a standard ROS type"
    report = Report(f"{name}.yaml")
    for segment in mapped:
        check_default_mapping(report, ScalarNode(1, 1, None, ""), segment.name, segment)
    assert report.problems == []


def test_a_wrong_default_would_be_caught() -> None:
    """The check is not vacuous: the same segment with a misspelt message field is reported."""
    from dataclasses import replace

    config = loads(MAPS["demo"], "demo.yaml")
    segment = next(s for _, s in config.segments() if s.ros is not None and s.ros.type == "geometry_msgs/Twist")
    assert segment.ros is not None
    broken = replace(segment, ros=replace(segment.ros, fields=(("linear.xx", segment.fields[0].name),)))
    report = Report("demo.yaml")
    check_default_mapping(report, ScalarNode(1, 1, None, ""), broken.name, broken)
    assert any("linear.xx" in p.message or "xx" in p.message for p in report.problems), report.problems
