"""Serial devices in the map: the issue's form becomes a BatteryState-shaped segment and a frames segment."""

from __future__ import annotations

from pathlib import Path

from gatewayd.codecs.frames import BinaryField
from gatewayd.config import load, loads
from gatewayd.model import Array, Direction, Point, Prim, Scalar, String
from gatewayd.protocols.bms import BmsSettings
from gatewayd.protocols.frames import BinaryRecord, FramesSettings, TextRecord
from gatewayd.shm.layout import layout_of

MAPS = Path(__file__).parent / "maps"
EXAMPLE = MAPS / "good" / "serial_issue_example.yaml"


def test_issue_example_builds_the_bms_segment_from_cells_and_temperatures() -> None:
    """cells: 16 sizes the cell arrays (cell_temperature too, as BatteryState has it), temperatures: 3 the
    sensors'; every field is its own point; BatteryState is the type."""
    config = load(EXAMPLE)
    bms = config.device("bms")
    assert bms.protocol is not None and bms.protocol.kind == "jbd"
    assert isinstance(bms.protocol.settings, BmsSettings)
    assert bms.protocol.settings.cells == 16 and bms.protocol.settings.overcurrent == 60.0
    assert bms.poll == 1.0 and bms.bus == "bms_uart"
    (segment,) = bms.segments
    assert segment.name == "bms_state" and segment.direction is Direction.TO_ROS
    assert segment.field("cell_voltage").type == Array(Scalar(Prim.REAL), 0, 15)
    assert segment.field("cell_temperature").type == Array(Scalar(Prim.REAL), 0, 15)
    assert segment.field("sensor_temperature").type == Array(Scalar(Prim.REAL), 0, 2)
    assert segment.field("sensor_temperature").unit == "degC"
    assert segment.field("cell_balancing").type == Array(Scalar(Prim.BOOL), 0, 15)
    assert segment.field("serial_number").type == String(32)
    assert segment.field("energy_total").unit == "Wh" and segment.field("cell_delta").unit == "V"
    assert all(f.point == Point(f.name) for f in segment.fields)
    assert segment.ros is not None and segment.ros.type == "sensor_msgs/BatteryState"
    assert ("cell_voltage", "cell_voltage") in segment.ros.fields and len(segment.ros.fields) == 15
    assert ("cell_temperature", "cell_temperature") in segment.ros.fields
    assert not any("sensor_temperature" in pair for pair in segment.ros.fields)  # no BatteryState field for it
    assert layout_of(segment).size == 312


def test_issue_example_frames_fields_by_index_and_regex() -> None:
    """The frames device keeps its own segment; points carry index or regex, keys qualified by segment."""
    aux = load(EXAMPLE).device("aux_bms")
    assert aux.protocol is not None
    assert aux.protocol.settings == FramesSettings(TextRecord("\r\n", "#", ",", "xor8"))
    (segment,) = aux.segments
    voltage, current, soc = segment.fields
    assert voltage.point == Point("aux_bms_state.voltage", index=0) and voltage.scale == 0.01
    assert current.point == Point("aux_bms_state.current", index=1) and current.unit == "A"
    assert soc.point == Point("aux_bms_state.soc", regex=r"SOC=(\d+)") and soc.type == Scalar(Prim.USINT)


def test_options_state_file_relative_to_the_map_and_spellings(tmp_path: Path) -> None:
    """state_file is resolved against the map's folder; CRC-16/MODBUS and lifepo4 are accepted spellings."""
    text = """
buses:
  u: {kind: serial, device: /dev/ttyUSB0}
  v: {kind: serial, device: /dev/ttyUSB1}
devices:
  pack:
    bus: u
    protocol: daly
    cells: 8
    technology: LiFePO4
    state_file: state/pack.json
  meter:
    bus: v
    protocol: frames
    request: "?"
    frame: {end: "\\n", separator: ";", checksum: CRC-16/MODBUS, checksum_separator: "*"}
    segments:
      meter_state:
        direction: to_ros
        stale_after: 5s
        fields:
          cells: {type: "ARRAY[0..3] OF UINT", from: {index: 2}, unit: mV}
          name: {type: "STRING[12]", from: {index: 0}}
"""
    config = loads(text, str(tmp_path / "map.yaml"))
    pack = config.device("pack")
    assert pack.protocol is not None and isinstance(pack.protocol.settings, BmsSettings)
    assert pack.protocol.settings.state_file == str(tmp_path / "state" / "pack.json")
    assert pack.protocol.settings.technology == "life" and pack.protocol.settings.technology_code == 4
    assert pack.segments[0].name == "bms_state"
    meter = config.device("meter")
    assert meter.protocol is not None and isinstance(meter.protocol.settings, FramesSettings)
    assert isinstance(meter.protocol.settings.record, TextRecord)
    assert meter.protocol.settings.record.checksum == "crc16_modbus"
    assert meter.protocol.settings.request == "?" and meter.segments[0].stale_after == 5.0


def test_binary_frames_keep_their_layout_for_the_driver(tmp_path: Path) -> None:
    """format: binary gives the driver the start bytes, length, checksum and each field's offset and encoding."""
    text = """
buses:
  u: {kind: serial, device: /dev/ttyUSB0}
devices:
  meter:
    bus: u
    protocol: frames
    frame: {format: binary, start: "aa 55", length: 12, checksum: CRC-16/MODBUS, checksum_order: little}
    segments:
      meter_state:
        direction: to_ros
        fields:
          voltage: {type: REAL, from: {offset: 2, encoding: uint16}, scale: 0.01, unit: V}
          cells: {type: "ARRAY[0..1] OF UINT", from: {offset: 6, encoding: uint8}}
"""
    meter = loads(text, str(tmp_path / "map.yaml")).device("meter")
    assert meter.protocol is not None
    assert meter.protocol.settings == FramesSettings(BinaryRecord(
        b"\xaa\x55", 12, "crc16_modbus", "little",
        (BinaryField("meter_state.voltage", 2, "uint16", "big", 1),
         BinaryField("meter_state.cells", 6, "uint8", "big", 2)),
    ))
    assert meter.segments[0].field("voltage").point == Point("meter_state.voltage", index=2)


def test_validate_expand_writes_serial_devices_back_to_equal_devices(tmp_path: Path) -> None:
    """render_device of every serial kind (jbd with options, text and binary frames with ros) parses back equal."""
    from dataclasses import replace

    from gatewayd.config.render import render_map

    text = """
buses:
  u: {kind: serial, device: /dev/ttyUSB0}
  v: {kind: serial, device: /dev/ttyUSB1}
  w: {kind: serial, device: /dev/ttyUSB2}
devices:
  pack:
    bus: u
    protocol: jbd
    poll: 250ms
    timeout: 300ms
    cells: 8
    temperatures: 2
    segment: pack_state
    overcurrent: 42.5
    design_capacity: 90
    technology: life
    location: rear
    serial_number: SN1
    state_file: state/pack.json
    stale_after: 2s
  meter:
    bus: v
    protocol: frames
    request: "?\\r"
    frame: {start: "$", end: "\\r\\n", separator: ",", checksum: xor8, checksum_separator: "*", max_length: 80}
    segments:
      meter_state:
        direction: to_ros
        stale_after: 5s
        ros: {topic: meter, type: std_msgs/Float32, fields: {data: volts}}
        fields:
          volts: {type: REAL, from: {index: 1}, scale: 0.01, offset: -1, unit: V}
          soc: {type: USINT, from: {regex: "SOC=(\\\\d+)"}}
          name: {type: "STRING[8]", from: {index: 0}}
  bin:
    bus: w
    protocol: frames
    frame: {format: binary, start: "AA 55", length: 12, checksum: crc16_modbus, checksum_order: little}
    segments:
      bin_state:
        direction: to_ros
        fields:
          volts: {type: REAL, from: {offset: 2, encoding: uint16, byte_order: little}, scale: 0.01}
          cells: {type: "ARRAY[0..1] OF UINT", from: {offset: 6, encoding: uint8}}
"""
    config = loads(text, str(tmp_path / "map.yaml"))
    again = loads(render_map(config), str(tmp_path / "expanded.yaml"))
    assert replace(again, path=config.path) == config
