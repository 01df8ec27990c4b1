"""The C header of a map's segments: compiles warning-free as C and C++, and its asserts and macros hold."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from gatewayd.codegen.header import render_header
from gatewayd.config import loads
from gatewayd.model import (
    Array,
    Config,
    Device,
    Direction,
    Field,
    GatewaySettings,
    Member,
    Prim,
    Scalar,
    String,
    StructType,
    Time,
)
from gatewayd.model import Segment as SegmentSpec
from gatewayd.shm import meta
from gatewayd.shm.layout import layout_of
from tests import cpeer

pytestmark = pytest.mark.skipif(not cpeer.gcc_available(), reason="gcc is needed to compile the header")

ISSUE_MAP = """\
gateway:
  shm: {mode: "0660", group: null, lock_timeout: 50ms}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502, timeout: 500ms}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      conveyor_state:              # shm name = semaphore name = ROBIN topic name
        direction: to_ros
        fields:
          part_present:   {type: BOOL,  from: {coil: 0}}
          belt_speed:     {type: REAL,  from: {holding: 10, encoding: float32, word_order: big}, unit: m/s}
          parts_count:    {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature:    {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40, unit: degC}
          label:          {type: "STRING[16]", from: {holding: 30, count: 8}}
      conveyor_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          packing_done:   {type: BOOL, to: {coil: 5}, once: true, safe: false}
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, min: 0, max: 2.5, on_range: clamp, safe: 0}
"""


def issue_config() -> Config:
    return loads(ISSUE_MAP, "gatewayd.yaml")


def compile_c(tmp: Path, source: str, *, cxx: bool = False) -> subprocess.CompletedProcess[str]:
    ext = "cpp" if cxx else "c"
    (tmp / f"main.{ext}").write_text(source)
    cmd = ["g++", "-std=c++11"] if cxx else ["gcc", "-std=c11"]
    cmd += ["-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{tmp}", str(tmp / f"main.{ext}"), "-o", str(tmp / "a")]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)


def test_issue_map_header_compiles_and_its_macros_hold(tmp_path: Path) -> None:
    """The issue's map gives a header that gcc -Wall -Werror accepts, with its static asserts and macros right."""
    config = issue_config()
    (tmp_path / "segments.h").write_text(render_header(config))
    program = """\
#include "segments.h"
#include "segments.h" /* the include guard makes a second include harmless */
#include <stdio.h>
int main(void) {
    printf("%s %d %llx\\n", CONVEYOR_STATE_SHM_NAME, CONVEYOR_STATE_SIZE, CONVEYOR_STATE_LAYOUT_HASH);
    printf("%s %d %llx\\n", CONVEYOR_CMD_SHM_NAME, CONVEYOR_CMD_SIZE, CONVEYOR_CMD_LAYOUT_HASH);
    printf("%zu\\n", sizeof(((struct conveyor_state *)0)->label));
    return 0;
}
"""
    built = compile_c(tmp_path, program)
    assert built.returncode == 0, built.stderr
    out = subprocess.run([str(tmp_path / "a")], capture_output=True, text=True, check=True).stdout.split("\n")
    expected = [f"{s.name} {layout_of(s).size} {layout_of(s).hash:x}" for _, s in config.segments()]
    assert out[:2] == expected and out[2] == "17"


def test_header_is_valid_cxx(tmp_path: Path) -> None:
    """robin_bridge is C++: the same header compiles with g++ -std=c++11 -Wall -Werror -pedantic."""
    (tmp_path / "segments.h").write_text(render_header(issue_config()))
    built = compile_c(
        tmp_path, '#include "segments.h"\nint main() { return sizeof(conveyor_state) != 48; }\n', cxx=True
    )
    assert built.returncode == 0, built.stderr


def test_static_asserts_catch_a_layout_mismatch(tmp_path: Path) -> None:
    """A header whose numbers disagree with the compiler fails to compile: the asserts are live, not decoration."""
    text = render_header(issue_config()).replace(
        "sizeof(struct conveyor_state) == 48", "sizeof(struct conveyor_state) == 40"
    )
    (tmp_path / "segments.h").write_text(text)
    built = compile_c(tmp_path, '#include "segments.h"\nint main(void) { return 0; }\n')
    assert built.returncode != 0 and "conveyor_state: size differs from gatewayd" in built.stderr


def test_named_types_come_once_before_use(tmp_path: Path) -> None:
    """Struct types are emitted once each, inner before outer, and spelled `struct T`; strings are char[n+1]."""
    point = StructType("Point", (Member("x", Scalar(Prim.LREAL)), Member("y", Scalar(Prim.LREAL))))
    pose = StructType("Pose", (Member("position", point), Member("frame", String(8)), Member("stamp", Time())))
    segs = (
        SegmentSpec("poses", Direction.TO_ROS, (Field("a", pose), Field("b", Array(pose, 0, 1)))),
        SegmentSpec(
            "points", Direction.TO_ROS, (Field("p", Array(point, 1, 3)), Field("names", Array(String(4), 0, 1)))
        ),
    )
    config = Config(Path("m.yaml"), GatewaySettings(), (), (Device("d", "b", 1, 0.1, segs),))
    text = render_header(config)
    assert text.count("struct Point {") == 1 and text.count("struct Pose {") == 1
    assert text.index("struct Point {") < text.index("struct Pose {") < text.index("struct poses {")
    assert "    struct Point position;" in text and "    char frame[9];" in text
    assert "    struct gatewayd_time stamp;" in text and "    struct Pose b[2]; /* ARRAY[0..1] OF Pose */" in text
    assert "    char names[2][5]; /* ARRAY[0..1] OF STRING[4] */" in text
    (tmp_path / "segments.h").write_text(text)
    built = compile_c(tmp_path, '#include "segments.h"\nint main(void) { return 0; }\n')
    assert built.returncode == 0, built.stderr


@pytest.mark.parametrize("bad", ["int", "9lives", "has-dash", "gatewayd_time"])
def test_names_c_cannot_spell_are_refused(bad: str) -> None:
    """A segment or field name that is not a C identifier (or is a keyword) is a ValueError, not broken C."""
    for segs in (
        (SegmentSpec(bad, Direction.TO_ROS, (Field("x", Scalar(Prim.INT)),)),),
        (SegmentSpec("ok", Direction.TO_ROS, (Field(bad, Scalar(Prim.INT)),)),),
    ):
        config = Config(Path("m.yaml"), GatewaySettings(), (), (Device("d", "b", 1, 0.1, segs),))
        with pytest.raises(ValueError, match="not usable as a C identifier"):
            render_header(config)


def test_sidecar_header_compiles_as_c_and_cxx(tmp_path: Path) -> None:
    """gatewayd_meta.h, shipped with the package, is valid C11 and C++11 and its own asserts hold."""
    header = Path(meta.__file__).with_name("gatewayd_meta.h")
    source = f'#include "{header}"\nint main(void) {{ return sizeof(struct gatewayd_meta) != GATEWAYD_META_SIZE; }}\n'
    for cxx in (False, True):
        built = compile_c(tmp_path, source, cxx=cxx)
        assert built.returncode == 0, built.stderr
        assert subprocess.run([str(tmp_path / "a")], check=False).returncode == 0
