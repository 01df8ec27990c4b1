"""PLCopen XML for CODESYS: valid TC6, DUTs that are the model's structs, byte-identical, shaped like CODESYS's export.

The TC6 2.01 schema and a real CODESYS V3.5 export are kept in tests/data/plcopen/
(`PLCOPEN_REF` overrides it). CODESYS writes namespace tc6_0200; the 2.01 schema
validates such documents once the namespace is rewritten, as its README says (checked on the export itself).
"""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest

from gatewayd.codegen.plcopen import GVL, GVL_LAYOUT, NAMESPACE, TIME_DUT, dut_name, render_plcopen
from gatewayd.config import load, loads
from gatewayd.model import (
    Array,
    Config,
    CType,
    Device,
    Direction,
    Field,
    GatewaySettings,
    Member,
    Prim,
    Scalar,
    Segment,
    String,
    StructType,
    Time,
    type_name,
)
from gatewayd.shm.layout import layout_of

xmlschema = pytest.importorskip("xmlschema")

REPO = Path(__file__).resolve().parent.parent
REF = Path(os.environ.get("PLCOPEN_REF", REPO / "tests" / "data" / "plcopen"))
SCHEMA_NS = "http://www.plcopen.org/xml/tc6_0201"
NS = {"p": NAMESPACE}
STRUCTS_MAP = REPO / "tests" / "maps" / "good" / "structs.yaml"
CODESYS = "http://www.3s-software.com/plcopenxml/"

ISSUE_MAP = """\
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  conveyor:
    bus: plc
    poll: 100ms
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          part_present:   {type: BOOL,  from: {coil: 0}}
          belt_speed:     {type: REAL,  from: {holding: 10, encoding: float32}, unit: m/s}
          parts_count:    {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature:    {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1}
          label:          {type: "STRING[16]", from: {holding: 30, count: 8}}
          code:           {type: CHAR, from: {holding: 40, encoding: uint16}}
      conveyor_cmd:
        direction: to_device
        fields:
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, safe: 0}
"""

pytestmark = pytest.mark.skipif(not (REF / "tc6_xml_v201.xsd").exists(), reason=f"no PLCopen reference at {REF}")


@pytest.fixture(scope="module")
def schema() -> object:
    return xmlschema.XMLSchema(str(REF / "tc6_xml_v201.xsd"))


def as_tc6_0201(document: bytes) -> str:
    """The same document in the 2.01 schema's namespace."""
    text = document.decode("utf-8").lstrip("\ufeff")
    return text.replace('xmlns="http://www.plcopen.org/xml/tc6_0200"', f'xmlns="{SCHEMA_NS}"', 1)


def issue_config() -> Config:
    return loads(ISSUE_MAP, "conveyor.yaml")


def configs() -> Iterator[Config]:
    yield issue_config()
    yield load(STRUCTS_MAP)


@pytest.mark.parametrize("config", list(configs()), ids=["issue", "structs"])
def test_output_validates_against_the_tc6_schema(schema: object, config: Config) -> None:
    """The whole document is valid TC6 2.01 (namespace swapped as for CODESYS's own exports)."""
    schema.validate(as_tc6_0201(render_plcopen(config)))  # type: ignore[attr-defined]


def test_the_reference_export_validates_the_same_way(schema: object) -> None:
    """The namespace swap is sound: CODESYS's own export passes the same validation (the check can fail)."""
    schema.validate(as_tc6_0201((REF / "codesys-export-example.xml").read_bytes()))  # type: ignore[attr-defined]
    broken = render_plcopen(issue_config()).replace(b'<string length="16" />', b"<text />")
    assert not schema.is_valid(as_tc6_0201(broken))  # type: ignore[attr-defined]


@pytest.mark.parametrize("config", list(configs()), ids=["issue", "structs"])
def test_gvls_are_valid_tc6_var_lists(schema: object, config: Config) -> None:
    """addData content is not checked by the schema (lax), so each GVL is validated as a configuration's varList."""
    root = ET.fromstring(render_plcopen(config))
    gvls = root.findall("p:addData/p:data/p:globalVars", NS)
    assert [g.get("name") for g in gvls] == [GVL, GVL_LAYOUT]
    configurations = root.find("p:instances/p:configurations", NS)
    assert configurations is not None and len(configurations) == 0
    configuration = ET.SubElement(configurations, f"{{{NAMESPACE}}}configuration", {"name": "Check"})
    configuration.extend(gvls)
    ET.register_namespace("", NAMESPACE)
    schema.validate(as_tc6_0201(ET.tostring(root, encoding="utf-8")))  # type: ignore[attr-defined]


def iec_type(node: ET.Element) -> str:
    """The map's spelling of a TC6 type element (the inverse of the generator, written independently)."""
    tag = node.tag.split("}")[1]
    if tag == "string":
        return f"STRING[{node.get('length')}]"
    if tag == "derived":
        return "TIME" if node.get("name") == TIME_DUT else str(node.get("name"))
    if tag == "array":
        dim = node.find("p:dimension", NS)
        base = node.find("p:baseType", NS)
        assert dim is not None and base is not None
        return f"ARRAY[{dim.get('lower')}..{dim.get('upper')}] OF {iec_type(base[0])}"
    return tag


def model_type(ctype: CType) -> str:
    """type_name with CHAR spelled BYTE (TC6 2.01 and CODESYS have no CHAR)."""
    if isinstance(ctype, Array):
        return f"ARRAY[{ctype.low}..{ctype.high}] OF {model_type(ctype.element)}"
    return "BYTE" if ctype == Scalar(Prim.CHAR) else type_name(ctype)


def first_type(variable: ET.Element) -> ET.Element:
    node = variable.find("p:type", NS)
    assert node is not None and len(node) == 1
    return node[0]


def duts(document: bytes) -> dict[str, list[tuple[str, str]]]:
    root = ET.fromstring(document)
    out: dict[str, list[tuple[str, str]]] = {}
    for dut in root.findall("p:types/p:dataTypes/p:dataType", NS):
        members = dut.findall("p:baseType/p:struct/p:variable", NS)
        out[str(dut.get("name"))] = [(str(m.get("name")), iec_type(first_type(m))) for m in members]
    return out


@pytest.mark.parametrize("config", list(configs()), ids=["issue", "structs"])
def test_duts_are_the_models_structs(config: Config) -> None:
    """One DUT per segment and per struct type, members in C order with the map's IEC types; one GVL variable each."""
    document = render_plcopen(config)
    types = duts(document)
    for _, segment in config.segments():
        assert types[dut_name(segment.name)] == [(f.name, model_type(f.type)) for f in segment.fields]
    for struct in config.types:
        assert types[struct.name] == [(m.name, model_type(m.type)) for m in struct.members]
    root = ET.fromstring(document)
    variables = root.findall(f"p:addData/p:data/p:globalVars[@name='{GVL}']/p:variable", NS)
    assert [(v.get("name"), iec_type(first_type(v))) for v in variables] == [
        (s.name, dut_name(s.name)) for _, s in config.segments()
    ]
    for dut in root.findall("p:types/p:dataTypes/p:dataType", NS):
        attr = dut.find("p:addData/p:data/p:Attributes/p:Attribute", NS)
        assert attr is not None and (attr.get("Name"), attr.get("Value")) == ("pack_mode", "8"), dut.get("name")


def test_issue_map_types_and_layout_constants() -> None:
    """CHAR is BYTE, STRING[16] keeps its length, ROS time is not IEC TIME; the constant GVL holds size and hash."""
    config = issue_config()
    document = render_plcopen(config)
    assert dict(duts(document)["conveyor_state_t"])["code"] == "BYTE"
    assert dict(duts(document)["conveyor_state_t"])["label"] == "STRING[16]"
    assert TIME_DUT not in duts(document)  # only emitted when TIME is used
    root = ET.fromstring(document)
    layout = layout_of(config.device("conveyor").segments[0])
    constants = root.find(f"p:addData/p:data/p:globalVars[@name='{GVL_LAYOUT}']", NS)
    assert constants is not None and constants.get("constant") == "true"
    values = {
        v.get("name"): v.find("p:initialValue/p:simpleValue", NS).get("value")  # type: ignore[union-attr]
        for v in constants.findall("p:variable", NS)
    }
    assert values["conveyor_state_size"] == "48" == str(layout.size)
    assert values["conveyor_state_layout_hash"] == f"16#{layout.hash:016X}"
    assert duts(render_plcopen(load(STRUCTS_MAP)))[TIME_DUT] == [("secs", "UDINT"), ("nsecs", "UDINT")]


def test_regeneration_is_byte_identical(tmp_path: Path) -> None:
    """An unchanged map, loaded again and even from another directory, gives the same bytes (no clock inside)."""
    first = render_plcopen(load(STRUCTS_MAP))
    copy = tmp_path / STRUCTS_MAP.name
    shutil.copyfile(STRUCTS_MAP, copy)
    assert render_plcopen(load(copy)) == first == render_plcopen(load(STRUCTS_MAP))
    assert first.startswith(b'<?xml version="1.0" encoding="utf-8"?>\n<project xmlns="' + NAMESPACE.encode())


def paths(element: ET.Element, prefix: str = "") -> set[str]:
    """Tag paths below `element`, elementary type names folded into ELEMENTARY."""
    out: set[str] = set()
    for child in element:
        if not isinstance(child.tag, str):
            continue
        tag = child.tag.split("}")[-1]
        if tag in {p.value for p in Prim} | {"BYTE"}:
            tag = "ELEMENTARY"
        path = f"{prefix}/{tag}"
        out |= {path} | paths(child, path)
    return out


def test_shape_matches_the_codesys_export() -> None:
    """DUT subtrees, headers and addData blocks use only what CODESYS's own export uses (plus documentation)."""
    ref = ET.parse(REF / "codesys-export-example.xml").getroot()
    ours = ET.fromstring(render_plcopen(load(STRUCTS_MAP)))
    ns = {"p": ref.tag.split("}")[0][1:]}
    assert ns["p"] == NAMESPACE
    ref_dut = set().union(*(paths(d) for d in ref.iter(f"{{{NAMESPACE}}}dataType")))
    our_dut = set().union(*(paths(d) for d in ours.findall("p:types/p:dataTypes/p:dataType", NS)))
    additions = {  # not in the example project, all part of TC6 or of CODESYS's attribute block
        "/addData/data",
        "/addData/data/Attributes",
        "/addData/data/Attributes/Attribute",
        "/documentation",
        "/documentation/xhtml",
        "/baseType/struct/variable/type/array/baseType/ELEMENTARY",
        "/baseType/struct/variable/type/derived",
    }
    assert our_dut - ref_dut <= additions, our_dut - ref_dut
    assert {"/baseType/struct/variable/type/ELEMENTARY", "/baseType/struct/variable/type/string"} <= our_dut
    for header in ("fileHeader", "contentHeader"):
        ref_h, our_h = ref.find(f"p:{header}", ns), ours.find(f"p:{header}", NS)
        assert ref_h is not None and our_h is not None
        assert set(our_h.attrib) <= set(ref_h.attrib) and paths(our_h) <= paths(ref_h) | {"/Comment"}
    data_names = {d.get("name") for d in ours.iter(f"{{{NAMESPACE}}}data")}
    assert all(str(n).startswith(CODESYS) for n in data_names)
    assert {d.get("handleUnknown") for d in ours.iter(f"{{{NAMESPACE}}}data")} == {"implementation"}
    ref_names = {d.get("name") for d in ref.iter(f"{{{NAMESPACE}}}data")}
    assert data_names - ref_names == {CODESYS + "globalvars"}  # the example project has no GVL


def one_segment(*fields: Field, name: str = "seg") -> Config:
    return Config(
        Path("m.yaml"), GatewaySettings(), (), (Device("d", "b", 1, 0.1, (Segment(name, Direction.TO_ROS, fields),)),)
    )


@pytest.mark.parametrize(
    "config",
    [
        one_segment(Field("END_VAR", Scalar(Prim.INT))),
        one_segment(Field("real", Scalar(Prim.INT))),
        one_segment(Field("a__b", Scalar(Prim.INT))),
        one_segment(Field("speed", Scalar(Prim.INT)), Field("Speed", Scalar(Prim.INT))),
        one_segment(Field("x", Scalar(Prim.INT)), name="Type"),
        one_segment(Field("x", StructType("seg_T", (Member("y", Scalar(Prim.INT)),)))),
        one_segment(Field("t", Time()), Field("u", StructType("GATEWAYD_TIME", (Member("y", String(4)),)))),
    ],
    ids=["keyword", "type-name", "double-underscore", "case-twins", "segment-keyword", "dut-clash", "time-clash"],
)
def test_names_iec_cannot_spell_are_refused(config: Config) -> None:
    """IEC keywords, double underscores and names equal but for case are a ValueError, not a broken import."""
    with pytest.raises(ValueError, match="IEC 61131-3"):
        render_plcopen(config)
