"""PLCopen TC6 XML of a map's segments for CODESYS: a DUT per segment struct and per named struct, and a GVL.

Entry point: `render_plcopen(config) -> bytes`, called by `gatewayctl codegen plcopen MAP -o FILE.xml`.

What CODESYS's "Import PLCopenXML" reads (the shape of its own exports, namespace `tc6_0200`):

    project
      fileHeader, contentHeader (+ addData projectinformation)
      types/dataTypes/dataType*      gatewayd_time (if TIME is used), the map's struct types, one <seg>_t per segment
      types/pous                     empty
      instances/configurations       empty: a <configuration> is a target device to CODESYS, and importing one
                                     without the device's description is refused, so the objects go where the
                                     user imports them (right-click the Application, Import PLCopenXML)
      addData
        .../globalvars GVL_gatewayd         one variable per segment, named as the segment (ROBIN's rule:
                                            variable name = topic = shm name), qualified_only
        .../globalvars GVL_gatewayd_layout  CONSTANT: <seg>_size (UDINT) and <seg>_layout_hash (ULINT)

Every DUT carries `{attribute 'pack_mode' := '8'}`: members aligned to their size (at most 8), which is the
natural C alignment gatewayd's layouts use (docs/segments.md section 2); some CODESYS targets default to 4.
IEC has no CHAR in TC6 2.01 and CODESYS none at all: CHAR (uint8_t) is declared BYTE. ROS time is the DUT
`gatewayd_time` {secs, nsecs: UDINT}, not IEC TIME. IEC names are case-insensitive, so names that differ only
in case, IEC keywords and double underscores are refused (ValueError), as the C header refuses C keywords.

The output depends on the map's content, its file name and the gatewayd version only: no clock (the
TC6-required creationDateTime is fixed at the epoch), so regenerating an unchanged map gives the same bytes.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator

from gatewayd import __version__
from gatewayd.model import Array, Config, CType, Direction, Prim, Scalar, Segment, String, StructType, Time
from gatewayd.shm.layout import layout_of

NAMESPACE = "http://www.plcopen.org/xml/tc6_0200"  # what CODESYS writes and reads
XHTML = "http://www.w3.org/1999/xhtml"
CODESYS_DATA = "http://www.3s-software.com/plcopenxml/"
GVL = "GVL_gatewayd"
GVL_LAYOUT = "GVL_gatewayd_layout"
TIME_DUT = "gatewayd_time"
EPOCH = "1970-01-01T00:00:00"

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

# IEC 61131-3 (3rd edition) and CODESYS keywords and type names; identifiers are case-insensitive.
IEC_KEYWORDS = frozenset(
    """
    ABSTRACT ACTION AND ANY ANY_BIT ANY_DATE ANY_DERIVED ANY_ELEMENTARY ANY_INT ANY_MAGNITUDE ANY_NUM ANY_REAL
    ANY_STRING ARRAY AT BOOL BY BYTE CASE CHAR CLASS CONFIGURATION CONSTANT CONTINUE DATE DATE_AND_TIME DINT DO DT
    DWORD ELSE ELSIF EN END_ACTION END_CASE END_CLASS END_CONFIGURATION END_FOR END_FUNCTION END_FUNCTION_BLOCK
    END_IF END_INTERFACE END_METHOD END_NAMESPACE END_PROGRAM END_PROPERTY END_REPEAT END_RESOURCE END_STEP
    END_STRUCT END_TRANSITION END_TYPE END_UNION END_VAR END_WHILE ENO EXIT EXTENDS FALSE FINAL FOR FROM FUNCTION
    FUNCTION_BLOCK IF IMPLEMENTS INITIAL_STEP INT INTERFACE INTERNAL INTERVAL JMP LDATE LDATE_AND_TIME LDT LINT
    LREAL LTIME LTIME_OF_DAY LTOD LWORD METHOD MOD NAMESPACE NON_RETAIN NOT NULL OF OR OVERLAP OVERRIDE PERSISTENT
    POINTER PRIORITY PRIVATE PROGRAM PROPERTY PROTECTED PUBLIC READ_ONLY READ_WRITE REAL REF REFERENCE REF_TO
    REPEAT RESOURCE RETAIN RETURN SINGLE SINT STEP STRING STRUCT SUPER TASK THEN THIS TIME TIME_OF_DAY TO TOD
    TRANSITION TRUE TYPE UDINT UINT ULINT UNION UNTIL USINT USING VAR VAR_ACCESS VAR_CONFIG VAR_EXTERNAL
    VAR_GLOBAL VAR_INPUT VAR_INST VAR_IN_OUT VAR_OUTPUT VAR_STAT VAR_TEMP WCHAR WHILE WITH WORD WSTRING XOR
    """.split()  # noqa: SIM905 -- a keyword list reads best as the words themselves
)

# The IEC element for each map primitive; CHAR has none in TC6 2.01 (nor in CODESYS): one byte, BYTE.
_PRIM_ELEMENT = {p: p.value for p in Prim} | {Prim.CHAR: "BYTE"}


def render_plcopen(config: Config) -> bytes:
    """The PLCopen XML document for every segment of the map, UTF-8. ValueError on names IEC cannot spell."""
    root = ET.Element("project", {"xmlns": NAMESPACE})
    ET.SubElement(
        root,
        "fileHeader",
        {"companyName": "", "productName": "gatewayd", "productVersion": __version__, "creationDateTime": EPOCH},
    )
    root.append(_content_header(config))
    types = ET.SubElement(root, "types")
    data_types = ET.SubElement(types, "dataTypes")
    for dut in _data_types(config):
        data_types.append(dut)
    ET.SubElement(types, "pous")
    ET.SubElement(ET.SubElement(root, "instances"), "configurations")
    add = ET.SubElement(root, "addData")
    add.append(_codesys_data("globalvars", _segment_gvl(config)))
    add.append(_codesys_data("globalvars", _layout_gvl(config)))
    ET.indent(root, space="  ")
    text = ET.tostring(root, encoding="unicode")
    return ('<?xml version="1.0" encoding="utf-8"?>\n' + text + "\n").encode("utf-8")


def dut_name(segment_name: str) -> str:
    """The DUT of a segment's struct: `conveyor_state` -> `conveyor_state_t` (the variable keeps the name)."""
    return f"{segment_name}_t"


def _content_header(config: Config) -> ET.Element:
    header = ET.Element("contentHeader", {"name": config.path.name})
    header.append(_comment(f"Segments of the gatewayd device map {config.path.name}; generated, do not edit."))
    coordinates = ET.SubElement(header, "coordinateInfo")
    for language in ("fbd", "ld", "sfc"):
        ET.SubElement(ET.SubElement(coordinates, language), "scaling", {"x": "1", "y": "1"})
    info = ET.Element("ProjectInformation")
    for name, value in (("Description", "gatewayd segments"), ("Title", config.path.name)):
        ET.SubElement(info, "property", {"name": name, "type": "string"}).text = value
    ET.SubElement(header, "addData").append(_codesys_data("projectinformation", info))
    return header


def _comment(text: str) -> ET.Element:
    comment = ET.Element("Comment")
    comment.text = text
    return comment


def _data_types(config: Config) -> Iterator[ET.Element]:
    segments = [s for _, s in config.segments()]
    structs = _struct_types(config)
    names = ([TIME_DUT] if _uses_time(config) else []) + [t.name for t in structs]
    names += [dut_name(_ident(s.name, "segment name")) for s in segments]
    _unique(names, "data type")
    if _uses_time(config):
        yield _dut(TIME_DUT, [("secs", Scalar(Prim.UDINT), None), ("nsecs", Scalar(Prim.UDINT), None)], "ROS time")
    for t in structs:
        yield _dut(_ident(t.name, "struct type name"), [(m.name, m.type, None) for m in t.members], None)
    for device, segment in config.segments():
        layout = layout_of(segment)
        note = f"{segment.direction.value} of device {device.name}: {layout.size} bytes, hash 0x{layout.hash:016x}"
        yield _dut(dut_name(segment.name), [(f.name, f.type, f.unit) for f in segment.fields], note)


def _dut(name: str, members: list[tuple[str, CType, str | None]], note: str | None) -> ET.Element:
    _unique([m[0] for m in members], f"member of {name}")
    dut = ET.Element("dataType", {"name": name})
    struct = ET.SubElement(ET.SubElement(dut, "baseType"), "struct")
    for member, ctype, unit in members:
        struct.append(_variable(_ident(member, f"member of {name}"), ctype, unit))
    attributes = ET.Element("Attributes")
    ET.SubElement(attributes, "Attribute", {"Name": "pack_mode", "Value": "8"})
    ET.SubElement(dut, "addData").append(_codesys_data("attributes", attributes))
    if note:
        dut.append(_documentation(note))
    return dut


def _variable(name: str, ctype: CType, note: str | None, initial: str | None = None) -> ET.Element:
    variable = ET.Element("variable", {"name": name})
    ET.SubElement(variable, "type").append(_type(ctype))
    if initial is not None:
        ET.SubElement(ET.SubElement(variable, "initialValue"), "simpleValue", {"value": initial})
    if note:
        variable.append(_documentation(note))
    return variable


def _type(ctype: CType) -> ET.Element:
    if isinstance(ctype, Scalar):
        return ET.Element(_PRIM_ELEMENT[ctype.prim])
    if isinstance(ctype, String):
        return ET.Element("string", {"length": str(ctype.length)})
    if isinstance(ctype, Time):
        return ET.Element("derived", {"name": TIME_DUT})
    if isinstance(ctype, Array):
        array = ET.Element("array")
        ET.SubElement(array, "dimension", {"lower": str(ctype.low), "upper": str(ctype.high)})
        ET.SubElement(array, "baseType").append(_type(ctype.element))
        return array
    return ET.Element("derived", {"name": ctype.name})


def _segment_gvl(config: Config) -> ET.Element:
    gvl = ET.Element("globalVars", {"name": GVL})
    _unique([s.name for _, s in config.segments()], "segment name")
    for device, segment in config.segments():
        gvl.append(_variable(segment.name, StructType(dut_name(segment.name), ()), _access_note(device.name, segment)))
    gvl.append(_qualified_only())
    return gvl


def _access_note(device: str, segment: Segment) -> str:
    if segment.direction is Direction.TO_ROS:
        return f"from device {device}, written by gatewayd: read it with robin.read('{segment.name}', ...)"
    return (
        f"to device {device}: write it with robin.write('{segment.name}', ...); ROBIN's library does not advance "
        "the writer sequence, so a deadman never arms for this writer (docs/segments.md section 5)"
    )


def _layout_gvl(config: Config) -> ET.Element:
    gvl = ET.Element("globalVars", {"name": GVL_LAYOUT, "constant": "true"})
    for _, segment in config.segments():
        layout = layout_of(segment)
        gvl.append(_variable(f"{segment.name}_size", Scalar(Prim.UDINT), "sizeof the struct", str(layout.size)))
        gvl.append(
            _variable(
                f"{segment.name}_layout_hash",
                Scalar(Prim.ULINT),
                "the sidecar's layout_hash (docs/segments.md section 3)",
                f"16#{layout.hash:016X}",
            )
        )
    gvl.append(_qualified_only())
    return gvl


def _qualified_only() -> ET.Element:
    attributes = ET.Element("Attributes")
    ET.SubElement(attributes, "Attribute", {"Name": "qualified_only", "Value": ""})
    add = ET.Element("addData")
    add.append(_codesys_data("attributes", attributes))
    return add


def _codesys_data(kind: str, content: ET.Element) -> ET.Element:
    data = ET.Element("data", {"name": CODESYS_DATA + kind, "handleUnknown": "implementation"})
    data.append(content)
    return data


def _documentation(text: str) -> ET.Element:
    documentation = ET.Element("documentation")
    ET.SubElement(documentation, "xhtml", {"xmlns": XHTML}).text = text
    return documentation


def _uses_time(config: Config) -> bool:
    roots: list[CType] = [f.type for _, s in config.segments() for f in s.fields] + list(config.types)
    return any(isinstance(t, Time) for root in roots for t in _walk(root))


def _walk(ctype: CType) -> Iterator[CType]:
    yield ctype
    if isinstance(ctype, Array):
        yield from _walk(ctype.element)
    elif isinstance(ctype, StructType):
        for m in ctype.members:
            yield from _walk(m.type)


def _struct_types(config: Config) -> list[StructType]:
    """Every struct type declared or used, once, each after the types it contains (for the human reader)."""
    seen: dict[str, StructType] = {}
    roots: list[CType] = [*config.types, *(f.type for _, s in config.segments() for f in s.fields)]
    for root in roots:
        for t in _post_order(root):
            if seen.setdefault(t.name, t) != t:
                raise ValueError(f"two different struct types are both named {t.name!r}")
    return list(seen.values())


def _post_order(ctype: CType) -> Iterator[StructType]:
    if isinstance(ctype, Array):
        yield from _post_order(ctype.element)
    elif isinstance(ctype, StructType):
        for m in ctype.members:
            yield from _post_order(m.type)
        yield ctype


def _unique(names: Iterable[str], what: str) -> None:
    seen: dict[str, str] = {}
    for name in names:
        other = seen.setdefault(name.upper(), name)
        if other != name:
            raise ValueError(f"{what}s {other!r} and {name!r} are one name in IEC 61131-3 (case-insensitive)")


def _ident(name: str, what: str) -> str:
    if not _IDENT.match(name) or "__" in name or name.upper() in IEC_KEYWORDS:
        raise ValueError(f"{what} {name!r} is not usable as an IEC 61131-3 identifier")
    return name
