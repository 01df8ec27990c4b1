"""The JBD and Daly BMS protocols: their settings, how the map gives them, the BatteryState-shaped segment they
fill, and how `validate --expand` writes them back.

The driver (gatewayd/drivers/bms.py) takes a device's `BmsSettings` as they are; what each key means is in
docs/devices/bms.md. The serial bus's device parser (gatewayd/config/serial_devices.py) picks this module for
`protocol: jbd` and `protocol: daly`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gatewayd.config.durations import duration
from gatewayd.config.names import check_name
from gatewayd.config.reading import Report, get_duration, get_int, get_number, get_str, join, value_of
from gatewayd.config.yamlmarks import MapNode, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import (
    Array,
    CType,
    Device,
    Direction,
    Field,
    Point,
    Prim,
    RosMapping,
    Scalar,
    Segment,
    String,
)

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

PROTOCOLS = ("jbd", "daly")
COMMON_KEYS = ("bus", "protocol", "poll", "timeout")
# In the order `validate --expand` writes them.
SETTING_KEYS = ("cells", "temperatures", "technology", "overcurrent", "design_capacity", "location", "serial_number",
                "state_file")
KEYS = (*COMMON_KEYS, "cells", "temperatures", "segment", "overcurrent", "design_capacity", "technology",
        "location", "serial_number", "state_file", "stale_after")
MAX_CELLS = {"jbd": 32, "daly": 48}
MAX_TEMPERATURES = {"jbd": 16, "daly": 16}
DEFAULT_SEGMENT = "bms_state"
TECHNOLOGIES = ("unknown", "nimh", "lion", "lipo", "life", "nicd", "limn")  # BatteryState's order, 0..6
TECHNOLOGY_ALIASES = {"lifepo4": "life", "lfp": "life", "li-ion": "lion", "liion": "lion"}
TEXT_LENGTH = 32

REAL = Scalar(Prim.REAL)

# sensor_msgs/BatteryState's fields, each carried by the segment field of the same name.
BATTERY_STATE = (
    "voltage", "temperature", "current", "charge", "capacity", "design_capacity", "percentage",
    "power_supply_status", "power_supply_health", "power_supply_technology", "present", "cell_voltage",
    "cell_temperature", "location", "serial_number",
)


@dataclass(frozen=True, slots=True)
class BmsSettings:
    """A JBD or Daly BMS as the map gives it: `cells` and `temperatures` sensors (the segment's sizes), the
    BatteryState constants (`technology` one of TECHNOLOGIES, `design_capacity` Ah, `location`,
    `serial_number`), the `overcurrent` alarm limit (A), and the energy counter's `state_file` (absolute)."""

    cells: int
    temperatures: int = 1
    technology: str = "unknown"
    overcurrent: float | None = None
    design_capacity: float | None = None
    location: str | None = None
    serial_number: str | None = None
    state_file: str | None = None

    @property
    def technology_code(self) -> int:
        """BatteryState's power_supply_technology number."""
        return TECHNOLOGIES.index(self.technology)


def parse_bms(
    report: Report, node: MapNode, path: str, protocol: str, context: Context
) -> tuple[tuple[Segment, ...], BmsSettings] | None:
    """A JBD or Daly device's segment (BatteryState-shaped, from `cells:`) and settings; None when wrong."""
    cells = get_int(report, node, "cells", path, 1, MAX_CELLS[protocol], required=True)
    temps = get_int(report, node, "temperatures", path, 1, MAX_TEMPERATURES[protocol])
    temps = 1 if temps is None else temps
    segment = _segment_name(report, node, path, context)
    overcurrent = _positive(report, node, "overcurrent", path)
    design = _positive(report, node, "design_capacity", path)
    technology = _technology(report, node, path)
    location = _text(report, node, "location", path)
    serial = _text(report, node, "serial_number", path)
    state_file = get_str(report, node, "state_file", path)
    stale_after = get_duration(report, node, "stale_after", path)
    if cells is None or segment is None or technology is None:
        return None
    path_of_state = None if state_file is None else str(context.base / state_file)
    settings = BmsSettings(cells, temps, technology, overcurrent, design, location, serial, path_of_state)
    return (bms_segment(segment, cells, temps, stale_after),), settings


def bms_segment(name: str, cells: int, temperatures: int, stale_after: float | None = None) -> Segment:
    """The BatteryState-shaped segment of a JBD or Daly BMS: each field's point key is its own name.

    BatteryState wants one `cell_temperature` per cell (NaN when unknown), so it is sized by `cells` like
    `cell_voltage`; the BMS's `temperatures` NTC sensors, which are not per cell, get `sensor_temperature`."""
    cell_reals = Array(REAL, 0, cells - 1)
    spec: list[tuple[str, CType, str | None]] = [
        ("voltage", REAL, "V"), ("temperature", REAL, "degC"), ("current", REAL, "A"), ("charge", REAL, "Ah"),
        ("capacity", REAL, "Ah"), ("design_capacity", REAL, "Ah"), ("percentage", REAL, None),
        ("power_supply_status", Scalar(Prim.USINT), None), ("power_supply_health", Scalar(Prim.USINT), None),
        ("power_supply_technology", Scalar(Prim.USINT), None), ("present", Scalar(Prim.BOOL), None),
        ("cell_voltage", cell_reals, "V"), ("cell_temperature", cell_reals, "degC"),
        ("location", String(TEXT_LENGTH), None), ("serial_number", String(TEXT_LENGTH), None),
        ("sensor_temperature", Array(REAL, 0, temperatures - 1), "degC"),
        ("cycles", Scalar(Prim.UINT), None), ("protection", Scalar(Prim.UINT), None),
        ("charge_fet", Scalar(Prim.BOOL), None), ("discharge_fet", Scalar(Prim.BOOL), None),
        ("cell_balancing", Array(Scalar(Prim.BOOL), 0, cells - 1), None),
        ("cell_min", REAL, "V"), ("cell_max", REAL, "V"), ("cell_delta", REAL, "V"),
        ("cell_min_index", Scalar(Prim.USINT), None), ("cell_max_index", Scalar(Prim.USINT), None),
        ("power", REAL, "W"), ("overcurrent", Scalar(Prim.BOOL), None), ("overcurrent_limit", REAL, "A"),
        ("energy_today", Scalar(Prim.LREAL), "Wh"), ("energy_total", Scalar(Prim.LREAL), "Wh"),
    ]  # fmt: skip
    fields = tuple(Field(n, t, unit=u, point=Point(n)) for n, t, u in spec)
    ros = RosMapping(type="sensor_msgs/BatteryState", fields=tuple((f, f) for f in BATTERY_STATE))
    return Segment(name, Direction.TO_ROS, fields, stale_after=stale_after, ros=ros)


def _segment_name(report: Report, node: MapNode, path: str, context: Context) -> str | None:
    at = value_of(report, node, "segment", path)
    if at is None:
        key = ScalarNode(node.line, node.column, DEFAULT_SEGMENT, DEFAULT_SEGMENT, node.file)
        context.sites.segments.append((key, join(path, "segment")))
        return DEFAULT_SEGMENT
    where = join(path, "segment")
    if not (isinstance(at, ScalarNode) and isinstance(at.value, str)):
        report.error(at, where, "expected a segment name")
        return None
    if not check_name(report, at, where, "segment"):
        return None
    context.sites.segments.append((at, where))
    return at.value


def _positive(report: Report, node: MapNode, key: str, path: str) -> float | None:
    number = get_number(report, node, key, path)
    at = value_of(report, node, key, path)
    if number is not None and number <= 0 and at is not None:
        report.error(at, join(path, key), f"{key} {number} must be above 0")
        return None
    return None if number is None else float(number)


def _technology(report: Report, node: MapNode, path: str) -> str | None:
    text = get_str(report, node, "technology", path)
    at = value_of(report, node, "technology", path)
    if text is None:
        return None if at is not None else "unknown"
    text = TECHNOLOGY_ALIASES.get(text.lower(), text)
    if text not in TECHNOLOGIES:
        assert at is not None
        report.error(at, join(path, "technology"), f"technology '{text}' is not one of {', '.join(TECHNOLOGIES)}",
                     did_you_mean(text, TECHNOLOGIES))
        return None
    return text


def _text(report: Report, node: MapNode, key: str, path: str) -> str | None:
    text = get_str(report, node, key, path)
    at = value_of(report, node, key, path)
    if text is not None and at is not None and len(text.encode()) > TEXT_LENGTH:
        report.error(at, join(path, key), f"{key} is {len(text.encode())} bytes long, at most {TEXT_LENGTH} fit")
        return None
    return text


def render_bms(device: Device, settings: BmsSettings) -> dict[str, Any]:
    """The map keys of a JBD or Daly device after bus, protocol, poll and timeout (parse back to an equal one)."""
    out: dict[str, Any] = {}
    for key in SETTING_KEYS:
        value = getattr(settings, key)
        if value is not None:
            out[key] = value
    segment = device.segments[0]
    out["segment"] = segment.name
    if segment.stale_after is not None:
        out["stale_after"] = duration(segment.stale_after)
    return out
