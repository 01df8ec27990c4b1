"""The `frames` protocol: a device on a serial line printing text or fixed binary records, its segments and
fields given by the map. Its settings (the record format, the optional `request`), how the map gives them, and
how `validate --expand` writes them back.

The driver (gatewayd/drivers/bms.py FramesDriver) builds its deframer from `FramesSettings.record.format()`;
docs/devices/bms.md documents the keys. The serial bus's device parser (gatewayd/config/serial_devices.py) picks
this module for `protocol: frames`.
"""

from __future__ import annotations

import dataclasses
import re
import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gatewayd.codecs.checksums import CHECKSUMS
from gatewayd.codecs.frames import ENCODINGS, BinaryField, BinaryFormat, TextFormat
from gatewayd.config.checks import parse_segments
from gatewayd.config.durations import duration
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    check_keys,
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
    RosQos,
    Scalar,
    Segment,
    String,
    type_name,
)
from gatewayd.protocols.bms import COMMON_KEYS

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

KEYS = (*COMMON_KEYS, "frame", "request", "segments")
FRAME_KEYS = ("format", "start", "end", "separator", "checksum", "checksum_separator", "max_length")
BINARY_KEYS = ("format", "start", "length", "checksum", "checksum_order")
BINARY_FROM_KEYS = ("offset", "encoding", "byte_order")
SEGMENT_KEYS = ("direction", "fields", "stale_after", "ros")
FIELD_KEYS = ("type", "from", "scale", "offset", "unit")
FROM_KEYS = ("index", "regex")
DEFAULT_MAX_LENGTH = 512


@dataclass(frozen=True, slots=True)
class TextRecord:
    """A text record as the map gives it (Latin-1 text; None where the map leaves a key out)."""

    end: str
    start: str | None = None
    separator: str | None = None
    checksum: str | None = None  # a name in codecs.checksums.CHECKSUMS
    checksum_separator: str | None = None
    max_length: int | None = None

    def format(self) -> TextFormat:
        """The codec's description of this record."""

        def raw(text: str | None) -> bytes | None:
            return None if text is None else text.encode("latin-1")

        return TextFormat(start=raw(self.start) or b"", end=raw(self.end) or b"\n", separator=raw(self.separator),
                          checksum=CHECKSUMS[self.checksum] if self.checksum is not None else None,
                          checksum_separator=raw(self.checksum_separator),
                          max_length=self.max_length or DEFAULT_MAX_LENGTH)


@dataclass(frozen=True, slots=True)
class BinaryRecord:
    """A fixed-length binary record: its start bytes, length, checksum, and where each field's value lies."""

    start: bytes
    length: int
    checksum: str | None = None  # a name in codecs.checksums.CHECKSUMS
    checksum_order: str = "big"
    layout: tuple[BinaryField, ...] = ()

    def format(self) -> BinaryFormat:
        """The codec's description of this record."""
        return BinaryFormat(self.start, self.length, CHECKSUMS[self.checksum] if self.checksum is not None else None,
                            self.checksum_order)


@dataclass(frozen=True, slots=True)
class FramesSettings:
    """A frames device: its record format and the `request` text that asks for a record (None: it prints on its
    own)."""

    record: TextRecord | BinaryRecord
    request: str | None = None


def parse_frames(report: Report, node: MapNode, path: str, context: Context) -> tuple[tuple[Segment, ...],
                                                                                     FramesSettings] | None:
    """A frames device's segments (the map's own) and settings; None when anything is wrong."""
    binary = _is_binary(report, node, path)
    record: TextRecord | BinaryRecord | None = (_binary_frame(report, node, path, binary) if binary is not None
                                                 else _frame(report, node, path))
    request = get_str(report, node, "request", path)
    segments = get_map(report, node, "segments", path, required=True)
    if segments is None:
        return None
    parsed, ok = parse_segments(report, segments, join(path, "segments"), context.sites,
                                lambda name, value, sub: _frames_segment(report, name, value, sub, (context, binary)))
    if record is None or not ok or not parsed:
        return None
    if isinstance(record, BinaryRecord) and binary is not None:
        record = dataclasses.replace(record, layout=tuple(binary.layout))
    return tuple(parsed), FramesSettings(record, request)


@dataclass(slots=True)
class _Binary:
    """A binary record's size (None: its `frame` is wrong) and the wire layout of its fields, as parsed."""

    length: int | None = None
    start: int = 0
    check_width: int = 0
    layout: list[BinaryField] = field(default_factory=list)


def _is_binary(report: Report, node: MapNode, path: str) -> _Binary | None:
    frame = node.entry("frame")
    fmt = frame.value.entry("format") if frame is not None and isinstance(frame.value, MapNode) else None
    if fmt is None or not isinstance(fmt.value, ScalarNode) or fmt.value.value in ("text", None):
        return None
    if fmt.value.value != "binary":
        report.error(fmt.value, join(path, "frame.format"), f"format '{fmt.value.text}' is not one of text, binary",
                     did_you_mean(str(fmt.value.value), ("text", "binary")))
    return _Binary()


def _checksum(report: Report, frame: MapNode, fpath: str) -> tuple[bool, str | None]:
    """(whether the checksum key is right, the checksum's name or None for none)."""
    checksum = get_str(report, frame, "checksum", fpath)
    spelled = {re.sub(r"[^a-z0-9]", "", name): name for name in CHECKSUMS}  # CRC-16/MODBUS as crc16_modbus
    if checksum is not None:
        checksum = spelled.get(re.sub(r"[^a-z0-9]", "", checksum.lower()), checksum)
    if checksum is None or checksum == "none":
        return True, None
    if checksum not in CHECKSUMS:
        at = value_of(report, frame, "checksum", fpath) or frame
        known = ("none", *CHECKSUMS)
        report.error(at, join(fpath, "checksum"), f"checksum '{checksum}' is not one of {', '.join(known)}",
                     did_you_mean(checksum, known))
        return False, None
    return True, checksum


def _binary_frame(report: Report, node: MapNode, path: str, binary: _Binary) -> BinaryRecord | None:
    frame = get_map(report, node, "frame", path, required=True)
    if frame is None:
        return None
    fpath = join(path, "frame")
    text_only = {k: f"'{k}' applies to text records (format: text)" for k in FRAME_KEYS if k not in BINARY_KEYS}
    check_keys(report, frame, fpath, BINARY_KEYS, text_only)
    start = _hex_bytes(report, frame, fpath)
    length = get_int(report, frame, "length", fpath, 2, 4096, required=True)
    order = get_str(report, frame, "checksum_order", fpath)
    ok, checksum = _checksum(report, frame, fpath)
    ok = ok and start is not None and length is not None
    if order is not None and order not in ("big", "little"):
        at = value_of(report, frame, "checksum_order", fpath) or frame
        report.error(at, join(fpath, "checksum_order"), f"checksum_order '{order}' is not one of big, little")
        ok = False
    width = CHECKSUMS[checksum].width if checksum is not None else 0
    if ok and start is not None and length is not None and length <= len(start) + width:
        at = value_of(report, frame, "length", fpath) or frame
        report.error(at, join(fpath, "length"), f"length {length} leaves no room after {len(start)} start and "
                     f"{width} checksum byte(s)")
        ok = False
    if not ok or start is None or length is None:
        return None
    binary.length, binary.start, binary.check_width = length, len(start), width
    return BinaryRecord(start, length, checksum, order or "big")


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


def _frame(report: Report, node: MapNode, path: str) -> TextRecord | None:
    frame = get_map(report, node, "frame", path, required=True)
    if frame is None:
        return None
    fpath = join(path, "frame")
    check_keys(report, frame, fpath, FRAME_KEYS, {k: f"'{k}' applies to binary records (format: binary)"
                                                  for k in BINARY_KEYS if k not in FRAME_KEYS})
    texts: dict[str, str] = {}
    ok = True
    for key in ("start", "end", "separator", "checksum_separator"):
        text = get_str(report, frame, key, fpath, required=key == "end")
        at = value_of(report, frame, key, fpath)
        if text is not None and at is not None and any(ord(c) > 0xFF for c in text):
            report.error(at, join(fpath, key), f"{key} must be Latin-1 text (one byte per character)")
            ok = False
        elif text is not None:
            texts[key] = text
        elif key == "end":
            ok = False
    checked, checksum = _checksum(report, frame, fpath)
    max_length = get_int(report, frame, "max_length", fpath, 1, 4096)
    if not (ok and checked):
        return None
    return TextRecord(texts["end"], texts.get("start"), texts.get("separator"), checksum,
                      texts.get("checksum_separator"), max_length)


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
    binary.layout.append(BinaryField(key, offset, encoding, order, count))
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


def render_frames(device: Device, settings: FramesSettings) -> dict[str, Any]:
    """The map keys of a frames device after bus, protocol, poll and timeout (parse back to an equal one)."""
    out: dict[str, Any] = {}
    record = settings.record
    layout: dict[str, BinaryField] = {}
    if isinstance(record, BinaryRecord):
        out["frame"] = {"format": "binary", "start": record.start.hex().upper(), "length": record.length,
                        "checksum": record.checksum or "none", "checksum_order": record.checksum_order}
        layout = {spec.key: spec for spec in record.layout}
    else:
        out["frame"] = {k: getattr(record, k) for k in FRAME_KEYS[1:] if getattr(record, k) is not None}
    if settings.request is not None:
        out["request"] = settings.request
    out["segments"] = {s.name: _render_segment(s, layout) for s in device.segments}
    return out


def _render_segment(segment: Segment, layout: dict[str, BinaryField]) -> dict[str, Any]:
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


def _render_field(f: Field, layout: dict[str, BinaryField]) -> dict[str, Any]:
    assert f.point is not None
    out: dict[str, Any] = {"type": type_name(f.type)}
    if f.point.key in layout:
        spec = layout[f.point.key]
        out["from"] = {"offset": spec.offset, "encoding": spec.encoding, "byte_order": spec.byte_order}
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
