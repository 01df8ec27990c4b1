"""Devices on `kind: serial` buses: a BMS speaking JBD or Daly (its BatteryState segment built from `cells:`),
or a device printing configurable text or binary records (`protocol: frames`, its segments and fields from
the map).

What each protocol accepts is documented in docs/devices/bms.md; the options handed to the driver
(`DeviceProtocol.options`) are read by gatewayd/drivers/bms.py. Longer than the usual module (about 540
lines) because it is the whole of the serial devices' map: three protocols and two record formats, each
part small; it splits naturally into the BMS half and the frames half if it grows.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gatewayd.codecs.checksums import CHECKSUMS
from gatewayd.codecs.frames import ENCODINGS
from gatewayd.config.hints import did_you_mean
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    check_keys,
    describe,
    get_duration,
    get_int,
    get_map,
    get_number,
    get_str,
    join,
    value_of,
)
from gatewayd.config.rosmap import parse_ros
from gatewayd.config.structs import get_type
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.model import (
    Array,
    CType,
    Device,
    DeviceProtocol,
    Direction,
    Field,
    Point,
    Prim,
    RosMapping,
    RosQos,
    Scalar,
    Segment,
    String,
    Value,
    type_name,
)

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

PROTOCOLS = ("jbd", "daly", "frames")
COMMON_KEYS = ("bus", "protocol", "poll", "timeout")
BMS_KEYS = (*COMMON_KEYS, "cells", "temperatures", "segment", "overcurrent", "design_capacity", "technology",
            "location", "serial_number", "state_file", "stale_after")
FRAMES_KEYS = (*COMMON_KEYS, "frame", "request", "segments")
FRAME_KEYS = ("format", "start", "end", "separator", "checksum", "checksum_separator", "max_length")
BINARY_KEYS = ("format", "start", "length", "checksum", "checksum_order")
BINARY_FROM_KEYS = ("offset", "encoding", "byte_order")
SEGMENT_KEYS = ("direction", "fields", "stale_after", "ros")
FIELD_KEYS = ("type", "from", "scale", "offset", "unit")
FROM_KEYS = ("index", "regex")
MAX_CELLS = {"jbd": 32, "daly": 48}
MAX_TEMPERATURES = {"jbd": 16, "daly": 16}
DEFAULT_SEGMENT = "bms_state"
DEFAULT_POLL = 1.0
TECHNOLOGIES = ("unknown", "nimh", "lion", "lipo", "life", "nicd", "limn")  # BatteryState's order, 0..6
TECHNOLOGY_ALIASES = {"lifepo4": "life", "lfp": "life", "li-ion": "lion", "liion": "lion"}
TEXT_LENGTH = 32
_ELSEWHERE = {k: f"'{k}' applies to jbd and daly devices" for k in BMS_KEYS if k not in FRAMES_KEYS}
_NOT_BMS = {k: f"'{k}' applies to frames devices" for k in FRAMES_KEYS if k not in BMS_KEYS}

REAL = Scalar(Prim.REAL)

# sensor_msgs/BatteryState's fields, each carried by the segment field of the same name.
BATTERY_STATE = (
    "voltage", "temperature", "current", "charge", "capacity", "design_capacity", "percentage",
    "power_supply_status", "power_supply_health", "power_supply_technology", "present", "cell_voltage",
    "cell_temperature", "location", "serial_number",
)


def parse_serial_device(
    report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
) -> Device | None:
    """The Device of a map entry on a serial bus, or None when it is wrong (every mistake recorded)."""
    at = value_of(report, node, "protocol", path, required=True)
    protocol = _protocol(report, at, path)
    if protocol is None:
        check_keys(report, node, path, (*BMS_KEYS, *FRAMES_KEYS))
        return None
    if protocol == "frames":
        check_keys(report, node, path, FRAMES_KEYS, _ELSEWHERE)
    else:
        check_keys(report, node, path, BMS_KEYS, _NOT_BMS)
    bus = get_str(report, node, "bus", path, required=True)
    poll = get_duration(report, node, "poll", path) or DEFAULT_POLL
    timeout = get_duration(report, node, "timeout", path)
    if protocol == "frames":
        built = _frames_device(report, node, path, context)
    else:
        built = _bms_device(report, node, path, protocol, context)
    if built is None or bus is None:
        return None
    segments, options = built
    return Device(name, bus, 1, poll, segments, timeout=timeout, protocol=DeviceProtocol(protocol, options))


def _protocol(report: Report, at: Node | None, path: str) -> str | None:
    if at is None:
        return None
    where = join(path, "protocol")
    if not (isinstance(at, ScalarNode) and isinstance(at.value, str)):
        report.error(at, where, f"expected one of {', '.join(PROTOCOLS)}, got {describe(at)}")
        return None
    if at.value not in PROTOCOLS:
        report.error(at, where, f"protocol '{at.value}' is not one of {', '.join(PROTOCOLS)}",
                     did_you_mean(at.value, PROTOCOLS))
        return None
    return at.value


# -- jbd, daly: one BatteryState segment ---------------------------------------------------------------------


def _bms_device(
    report: Report, node: MapNode, path: str, protocol: str, context: Context
) -> tuple[tuple[Segment, ...], tuple[tuple[str, Value], ...]] | None:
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
    options: list[tuple[str, Value]] = [("cells", cells), ("temperatures", temps), ("technology", technology)]
    if overcurrent is not None:
        options.append(("overcurrent", overcurrent))
    if design is not None:
        options.append(("design_capacity", design))
    if location is not None:
        options.append(("location", location))
    if serial is not None:
        options.append(("serial_number", serial))
    if state_file is not None:
        options.append(("state_file", str(context.base / state_file)))
    return (bms_segment(segment, cells, temps, stale_after),), tuple(options)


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


# -- frames: the map's own segments, fields taken from a text or binary record -------------------------------------


def _frames_device(
    report: Report, node: MapNode, path: str, context: Context
) -> tuple[tuple[Segment, ...], tuple[tuple[str, Value], ...]] | None:
    binary = _is_binary(report, node, path)
    options = _binary_frame(report, node, path, binary) if binary is not None else _frame(report, node, path)
    request = get_str(report, node, "request", path)
    segments = get_map(report, node, "segments", path, required=True)
    if segments is None:
        return None
    spath = join(path, "segments")
    if not segments.entries:
        report.error(segments, spath, "a device needs at least one segment")
    parsed: list[Segment] = []
    ok = True
    for entry in segments.entries:
        sub = join(spath, entry.name)
        named = check_name(report, entry.key, sub, "segment")
        if named:
            context.sites.segments.append((entry.key, sub))
        segment = _frames_segment(report, entry.name, entry.value, sub, (context, binary))
        ok = ok and named and segment is not None
        if segment is not None:
            parsed.append(segment)
    if options is None or not ok or not parsed:
        return None
    if request is not None:
        options.append(("request", request))
    if binary is not None:
        options.append(("layout", tuple(binary.layout)))
    return tuple(parsed), tuple(options)


@dataclass(slots=True)
class _Binary:
    """A binary record's size (None: its `frame` is wrong) and the wire layout of its fields, as parsed."""

    length: int | None = None
    start: int = 0
    check_width: int = 0
    layout: list[Value] = field(default_factory=list)  # (point key, offset, encoding, byte order, count)


def _is_binary(report: Report, node: MapNode, path: str) -> _Binary | None:
    frame = node.entry("frame")
    fmt = frame.value.entry("format") if frame is not None and isinstance(frame.value, MapNode) else None
    if fmt is None or not isinstance(fmt.value, ScalarNode) or fmt.value.value in ("text", None):
        return None
    if fmt.value.value != "binary":
        report.error(fmt.value, join(path, "frame.format"), f"format '{fmt.value.text}' is not one of text, binary",
                     did_you_mean(str(fmt.value.value), ("text", "binary")))
    return _Binary()


def _checksum(report: Report, frame: MapNode, fpath: str, options: list[tuple[str, Value]]) -> bool:
    checksum = get_str(report, frame, "checksum", fpath)
    spelled = {re.sub(r"[^a-z0-9]", "", name): name for name in CHECKSUMS}  # CRC-16/MODBUS as crc16_modbus
    if checksum is not None:
        checksum = spelled.get(re.sub(r"[^a-z0-9]", "", checksum.lower()), checksum)
    if checksum is None or checksum == "none":
        return True
    if checksum not in CHECKSUMS:
        at = value_of(report, frame, "checksum", fpath) or frame
        known = ("none", *CHECKSUMS)
        report.error(at, join(fpath, "checksum"), f"checksum '{checksum}' is not one of {', '.join(known)}",
                     did_you_mean(checksum, known))
        return False
    options.append(("checksum", checksum))
    return True


def _binary_frame(report: Report, node: MapNode, path: str, binary: _Binary) -> list[tuple[str, Value]] | None:
    frame = get_map(report, node, "frame", path, required=True)
    if frame is None:
        return None
    fpath = join(path, "frame")
    text_only = {k: f"'{k}' applies to text records (format: text)" for k in FRAME_KEYS if k not in BINARY_KEYS}
    check_keys(report, frame, fpath, BINARY_KEYS, text_only)
    options: list[tuple[str, Value]] = [("format", "binary")]
    start = _hex_bytes(report, frame, fpath)
    length = get_int(report, frame, "length", fpath, 2, 4096, required=True)
    order = get_str(report, frame, "checksum_order", fpath)
    ok = _checksum(report, frame, fpath, options) and start is not None and length is not None
    if order is not None and order not in ("big", "little"):
        at = value_of(report, frame, "checksum_order", fpath) or frame
        report.error(at, join(fpath, "checksum_order"), f"checksum_order '{order}' is not one of big, little")
        ok = False
    checksum = dict(options).get("checksum")
    width = CHECKSUMS[checksum].width if isinstance(checksum, str) else 0
    if ok and start is not None and length is not None and length <= len(start) + width:
        at = value_of(report, frame, "length", fpath) or frame
        report.error(at, join(fpath, "length"), f"length {length} leaves no room after {len(start)} start and "
                     f"{width} checksum byte(s)")
        ok = False
    if not ok or start is None or length is None:
        return None
    binary.length, binary.start, binary.check_width = length, len(start), width
    options += [("start_hex", start.hex()), ("length", length), ("checksum_order", order or "big")]
    return options


def _hex_bytes(report: Report, frame: MapNode, fpath: str) -> bytes | None:
    at = value_of(report, frame, "start", fpath, required=True)
    if at is None:
        return None
    text = at.text if isinstance(at, ScalarNode) else ""
    try:
        start = bytes.fromhex(text)
    except ValueError:
        start = b""
    if not start:
        report.error(at, join(fpath, "start"), "a binary record's start is its first bytes in hex",
                     "e.g. start: \"AA 55\"")
        return None
    return start


def _frame(report: Report, node: MapNode, path: str) -> list[tuple[str, Value]] | None:
    frame = get_map(report, node, "frame", path, required=True)
    if frame is None:
        return None
    fpath = join(path, "frame")
    check_keys(report, frame, fpath, FRAME_KEYS, {k: f"'{k}' applies to binary records (format: binary)"
                                                  for k in BINARY_KEYS if k not in FRAME_KEYS})
    options: list[tuple[str, Value]] = []
    ok = True
    for key in ("start", "end", "separator", "checksum_separator"):
        text = get_str(report, frame, key, fpath, required=key == "end")
        at = value_of(report, frame, key, fpath)
        if text is not None and at is not None and any(ord(c) > 0xFF for c in text):
            report.error(at, join(fpath, key), f"{key} must be Latin-1 text (one byte per character)")
            ok = False
        elif text is not None:
            options.append((key, text))
        elif key == "end":
            ok = False
    ok = _checksum(report, frame, fpath, options) and ok
    max_length = get_int(report, frame, "max_length", fpath, 1, 4096)
    if max_length is not None:
        options.append(("max_length", max_length))
    return options if ok else None


def _frames_segment(
    report: Report, name: str, node: Node, path: str, where: tuple[Context, _Binary | None]
) -> Segment | None:
    if not isinstance(node, MapNode):
        report.error(node, path, "expected a mapping")
        return None
    check_keys(report, node, path, SEGMENT_KEYS, {"deadman": "a frames device only reads: no to_device segments"})
    direction = value_of(report, node, "direction", path, required=True)
    if isinstance(direction, ScalarNode) and direction.value != Direction.TO_ROS.value:
        report.error(direction, join(path, "direction"), f"direction '{direction.text}' is not possible here",
                     "a frames device only reads: its segments are to_ros")
        return None
    stale_after = get_duration(report, node, "stale_after", path)
    fields_node = get_map(report, node, "fields", path, required=True)
    fields: list[Field] = []
    ok = direction is not None
    if fields_node is not None:
        if not fields_node.entries:
            report.error(fields_node, join(path, "fields"), "a segment needs at least one field")
            ok = False
        for entry in fields_node.entries:
            sub = join(join(path, "fields"), entry.name)
            named = check_name(report, entry.key, sub, "field")
            parsed = _frames_field(report, f"{name}.{entry.name}", entry.name, entry.value, sub, where)
            ok = ok and named and parsed is not None
            if parsed is not None:
                fields.append(parsed)
    ros: RosMapping | None = parse_ros(report, node, path, tuple(fields))
    if not ok or fields_node is None:
        return None
    return Segment(name, Direction.TO_ROS, tuple(fields), stale_after=stale_after, ros=ros)


def _frames_field(
    report: Report, key: str, name: str, node: Node, path: str, where: tuple[Context, _Binary | None]
) -> Field | None:
    context, binary = where
    if not isinstance(node, MapNode):
        report.error(node, path, "expected a mapping")
        return None
    check_keys(report, node, path, FIELD_KEYS)
    ctype = get_type(report, node, path, context.structs)
    point = _point(report, node, path, key, ctype) if binary is None else _binary_point(report, node, path, key,
                                                                                        (ctype, binary))
    scale = get_number(report, node, "scale", path)
    offset = get_number(report, node, "offset", path)
    unit = get_str(report, node, "unit", path)
    if ctype is None or point is None or not _scaling_ok(report, node, path, ctype, (scale, offset)):
        return None
    return Field(name, ctype, scale=float(1 if scale is None else scale), offset=float(offset or 0), unit=unit,
                 point=point)


def _element(ctype: CType) -> CType:
    return ctype.element if isinstance(ctype, Array) else ctype


def _point(report: Report, node: MapNode, path: str, key: str, ctype: CType | None) -> Point | None:
    source = get_map(report, node, "from", path, required=True)
    if source is None:
        return None
    fpath = join(path, "from")
    check_keys(report, source, fpath, FROM_KEYS)
    index = get_int(report, source, "index", fpath, 0, 1023)
    regex = get_str(report, source, "regex", fpath)
    given = [k for k in FROM_KEYS if value_of(report, source, k, fpath) is not None]
    if len(given) != 1:
        report.error(source, fpath, "give exactly one of index, regex" if given else "missing 'index' or 'regex'",
                     "index: the field's position after splitting at the separator; regex: a pattern with a group")
        return None
    element = _element(ctype) if ctype is not None else None
    if ctype is not None and not (isinstance(element, String) or (isinstance(element, Scalar) and element.prim
                                                                 is not Prim.CHAR)):
        report.error(node, path, "a frames field is a number, BOOL or STRING (or an array of numbers or BOOLs)")
        return None
    if regex is not None:
        return _regex_point(report, source, fpath, key, regex, ctype)
    if isinstance(ctype, Array) and isinstance(ctype.element, String):
        report.error(node, path, "an array of strings cannot be taken from a record")
        return None
    return None if index is None else Point(key, index=index)


def _binary_point(
    report: Report, node: MapNode, path: str, key: str, kind: tuple[CType | None, _Binary]
) -> Point | None:
    """`from: {offset, encoding, byte_order}` of a binary record's field, checked against the record's size."""
    ctype, binary = kind
    source = get_map(report, node, "from", path, required=True)
    if source is None:
        return None
    fpath = join(path, "from")
    check_keys(report, source, fpath, BINARY_FROM_KEYS, {k: f"'{k}' locates a field in a text record"
                                                          for k in FROM_KEYS})
    offset = get_int(report, source, "offset", fpath, 0, 4095, required=True)
    encoding = get_str(report, source, "encoding", fpath, required=True)
    order = get_str(report, source, "byte_order", fpath) or "big"
    at = value_of(report, source, "encoding", fpath) or source
    if encoding is not None and encoding not in ENCODINGS:
        report.error(at, join(fpath, "encoding"), f"encoding '{encoding}' is not one of {', '.join(ENCODINGS)}",
                     did_you_mean(encoding, ENCODINGS))
        return None
    if order not in ("big", "little"):
        report.error(value_of(report, source, "byte_order", fpath) or source, join(fpath, "byte_order"),
                     f"byte_order '{order}' is not one of big, little")
        return None
    element = _element(ctype) if ctype is not None else None
    if offset is None or encoding is None or element is None:
        return None
    if not isinstance(element, Scalar) or element.prim is Prim.CHAR:
        report.error(node, path, "a binary field is a number or BOOL (or an array of them)")
        return None
    if encoding.startswith("float") and not element.prim.is_float:
        report.error(at, join(fpath, "encoding"), f"{encoding} does not fit {element.prim.value}", "use REAL or LREAL")
        return None
    count = ctype.count if isinstance(ctype, Array) else 1
    size = struct.calcsize("<" + ENCODINGS[encoding]) * count
    if binary.length is not None and not binary.start <= offset <= binary.length - binary.check_width - size:
        report.error(value_of(report, source, "offset", fpath) or source, join(fpath, "offset"),
                     f"offset {offset} and {size} byte(s) of {encoding} do not fit between the record's start "
                     f"({binary.start} byte(s)) and its checksum (from byte {binary.length - binary.check_width})")
        return None
    binary.layout.append((key, offset, encoding, order, count))
    return Point(key, index=offset)


def _regex_point(report: Report, source: MapNode, path: str, key: str, regex: str, ctype: CType | None) -> Point | None:
    at = value_of(report, source, "regex", path) or source
    where = join(path, "regex")
    try:
        groups = re.compile(regex).groups
    except re.error as exc:
        report.error(at, where, f"not a regular expression: {exc}")
        return None
    if groups < 1:
        report.error(at, where, "the pattern has no group", "put the value in parentheses: 'SOC=(\\d+)'")
        return None
    if isinstance(ctype, Array):
        report.error(at, where, "a regex gives one value; an array field needs 'index'")
        return None
    return Point(key, regex=regex)


def _scaling_ok(
    report: Report, node: MapNode, path: str, ctype: CType, scaling: tuple[float | None, float | None]
) -> bool:
    element = _element(ctype)
    numeric = isinstance(element, Scalar) and element.prim is not Prim.BOOL
    for key, value in zip(("scale", "offset"), scaling, strict=True):
        at = value_of(report, node, key, path)
        if value is None or at is None:
            continue
        if not numeric:
            report.error(at, join(path, key), f"{key} applies to numeric fields")
            return False
        if key == "scale" and value == 0:
            report.error(at, join(path, key), "scale must not be 0")
            return False
        assert isinstance(element, Scalar)
        if not element.prim.is_float and value != int(value):
            report.error(at, join(path, key), f"{key} {value} would not give whole numbers for {element.prim.value}",
                         "use REAL or LREAL")
            return False
    return True


# -- back to map text (gatewayctl validate --expand) ----------------------------------------------------------


def render_device(device: Device) -> dict[str, Any]:
    """A serial device as map keys that parse back to an equal Device (paths already absolute)."""
    from gatewayd.config.render import duration  # render imports this module lazily: no cycle at import

    assert device.protocol is not None
    options = dict(device.protocol.options)
    out: dict[str, Any] = {"bus": device.bus, "protocol": device.protocol.kind, "poll": duration(device.poll)}
    if device.timeout is not None:
        out["timeout"] = duration(device.timeout)
    if device.protocol.kind != "frames":
        segment = device.segments[0]
        out.update(options)
        out["segment"] = segment.name
        if segment.stale_after is not None:
            out["stale_after"] = duration(segment.stale_after)
        return out
    if options.get("format") == "binary":
        out["frame"] = {"format": "binary", "start": str(options["start_hex"]).upper(), "length": options["length"],
                        "checksum": options.get("checksum", "none"), "checksum_order": options["checksum_order"]}
    else:
        out["frame"] = {k: options[k] for k in FRAME_KEYS if k in options}
    if "request" in options:
        out["request"] = options["request"]
    raw = options.get("layout", ())
    layout = {str(e[0]): e for e in raw if isinstance(e, tuple)} if isinstance(raw, tuple) else {}
    out["segments"] = {s.name: _render_segment(s, layout, duration) for s in device.segments}
    return out


def _render_segment(segment: Segment, layout: dict[str, Any], duration: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"direction": segment.direction.value}
    if segment.stale_after is not None:
        out["stale_after"] = duration(segment.stale_after)
    if segment.ros is not None:
        ros = segment.ros
        out["ros"] = {k: v for k, v in (("topic", ros.topic), ("type", ros.type)) if v is not None}
        if ros.fields:
            out["ros"]["fields"] = dict(ros.fields)
        if ros.qos != RosQos():
            out["ros"]["qos"] = {"depth": ros.qos.depth, "durability": ros.qos.durability,
                                 "reliability": ros.qos.reliability}
    out["fields"] = {f.name: _render_field(f, layout) for f in segment.fields}
    return out


def _render_field(f: Field, layout: dict[str, Any]) -> dict[str, Any]:
    assert f.point is not None
    out: dict[str, Any] = {"type": type_name(f.type)}
    if f.point.key in layout:
        _, offset, encoding, order, _count = layout[f.point.key]
        out["from"] = {"offset": offset, "encoding": encoding, "byte_order": order}
    elif f.point.regex is not None:
        out["from"] = {"regex": f.point.regex}
    else:
        out["from"] = {"index": f.point.index}
    if f.scale != 1.0:
        out["scale"] = f.scale
    if f.offset != 0.0:
        out["offset"] = f.offset
    if f.unit is not None:
        out["unit"] = f.unit
    return out
