"""The ROS mappings that protocol devices build themselves are right for the real message definitions.

A BMS's segment maps to sensor_msgs/BatteryState, the diff drive's to JointState and Twist: built by our config
modules, not written in the map, so they are checked here (against rosbags' ROS 1 and ROS 2 type stores) once,
instead of at every load of every map (which would put rosbags into the daemon).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_typestore

from gatewayd.config import loads
from gatewayd.config.reading import Report
from gatewayd.config.rosmap import check_default_mapping
from gatewayd.config.yamlmarks import ScalarNode
from gatewayd.drivers.bms import DalyDriver, Reading, serial_line
from gatewayd.model import SerialBus
from gatewayd.ros.convert import to_message
from gatewayd.shm.layout import layout_of
from gatewayd.zenoh.topics import plan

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


BMS_OVER_ZENOH = """
buses: {{u: {{kind: serial, device: /dev/ttyS9}}}}
devices: {{pack: {{bus: u, protocol: daly, cells: 8, temperatures: 2, state_file: "{state}"}}}}
zenoh:
  mode: client
  connect: [tcp/127.0.0.1:7447]
  ros2: {{domain_id: 0, node: gatewayd, distro: jazzy}}
"""


def test_battery_state_has_one_nan_cell_temperature_per_cell(tmp_path: Path) -> None:
    """A driver-filled BMS sample, through the segment's bytes and gatewayd.ros.convert into BatteryState (as
    the zenoh publisher and the ROS 2 node send it): as many cell_temperature entries as cell_voltage, all NaN;
    `temperature` is the warmest sensor."""
    config = loads(BMS_OVER_ZENOH.format(state=tmp_path / "energy.json"), "daly.yaml")
    assert config.zenoh is not None and config.zenoh.ros2 is not None
    device = config.device("pack")
    (segment,) = device.segments
    bus = config.buses[0]
    assert isinstance(bus, SerialBus)
    driver = serial_line(bus).attach(device)  # no IO: values() only turns a reading into the segment's values
    assert isinstance(driver, DalyDriver)
    reading = Reading(26.4, -3.0, 40.0, 50.0, 50.0, 80.0, 12, 0, True, True, 0, (3.3,) * 8, (24.0, 25.5))
    values = driver.values(reading, time.monotonic(), time.time())
    layout = layout_of(segment)
    sample = layout.unpack(layout.pack(values))  # what a reader of the segment gets
    store, topics, skipped = plan(config, config.zenoh.ros2)
    assert skipped == []
    (topic,) = topics
    cdr = store.serialize(topic.type, to_message(topic.binding, sample, time.time_ns()))
    msg = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(cdr, "sensor_msgs/msg/BatteryState")
    assert len(msg.cell_voltage) == 8 and len(msg.cell_temperature) == len(msg.cell_voltage)
    assert all(math.isnan(t) for t in msg.cell_temperature)
    assert msg.temperature == 25.5
    assert sample["sensor_temperature"] == (24.0, 25.5)  # the sensors stay in the segment
