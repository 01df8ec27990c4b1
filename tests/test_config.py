"""The device-map parser: good maps become the right model, bad maps report exactly their expected problems.

Bad and good maps are data files under tests/maps/. Each carries the exact problems it must produce as
`# expect: LINE:COL: [warning: ]PATH: MESSAGE (HINT)` comments (or, for a map that must stay verbatim, in a
sidecar NAME.expect file), in file order; the test compares the whole list.
"""

from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatewayd.config import load, loads, validate
from gatewayd.config.ctypes_parse import parse_type
from gatewayd.config.durations import UNITS, parse_duration
from gatewayd.errors import ConfigError, Problem
from gatewayd.hints import Invalid
from gatewayd.model import (
    Array,
    Config,
    CType,
    Direction,
    Encoding,
    GatewaySettings,
    HealthSettings,
    OnRange,
    Order,
    Prim,
    Register,
    Scalar,
    String,
    StructType,
    Table,
    Time,
    WriteFc,
    type_name,
)

MAPS = Path(__file__).parent / "maps"
BAD = sorted((MAPS / "bad").glob("*.yaml"))
GOOD = sorted((MAPS / "good").glob("*.yaml"))
ISSUE_EXAMPLE = MAPS / "good" / "issue_example.yaml"
DOCS = Path(__file__).parent.parent / "docs" / "config.md"


def expected(path: Path) -> list[str]:
    """The `# expect:` lines of a map, then those of its sidecar .expect file."""
    lines = [line[len("# expect: ") :] for line in path.read_text().splitlines() if line.startswith("# expect: ")]
    sidecar = path.with_suffix(".expect")
    if sidecar.exists():
        lines += [line for line in sidecar.read_text().splitlines() if line]
    return lines


def shown(problems: list[Problem], file: str) -> list[str]:
    """Problems as printed, without the leading `FILE:`."""
    prefix = f"{file}:"
    assert all(str(p).startswith(prefix) for p in problems)
    return [str(p)[len(prefix) :] for p in problems]


# ---------------------------------------------------------------------------------------------------------------
# Data-file maps


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_map_reports_exactly_its_expected_problems(path: Path) -> None:
    """A bad map yields no Config and exactly its expected problems, located, in file order."""
    want = expected(path)
    assert want, f"{path.name} declares no expected problems"
    config, problems = validate(str(path))
    assert config is None
    assert shown(problems, str(path)) == want


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_load_raises_every_error_of_a_bad_map_and_no_warning(path: Path) -> None:
    """load() raises ConfigError carrying every error (and only errors) that validate() finds."""
    _, problems = validate(path)
    with pytest.raises(ConfigError) as caught:
        load(path)
    assert caught.value.problems == [p for p in problems if not p.warning]
    assert caught.value.problems


@pytest.mark.parametrize("path", GOOD, ids=[p.stem for p in GOOD])
def test_good_map_loads_with_exactly_its_expected_warnings(path: Path) -> None:
    """A good map loads, and validate() reports exactly its expected warnings (warnings never fail a load)."""
    config, problems = validate(str(path))
    assert config is not None
    assert all(p.warning for p in problems)
    assert shown(problems, str(path)) == expected(path)
    assert load(path) == config


def test_all_errors_at_once() -> None:
    """A map with several unrelated mistakes reports all of them, not only the first."""
    _, problems = validate(MAPS / "bad" / "all_at_once.yaml")
    paths = {p.path.rsplit(".", 1)[-1] for p in problems}
    assert {"port", "bus", "unit_id", "poll", "type", "encoding", "frm", "max", "conveyor_state"} <= paths
    assert len(problems) == 10
    assert [(p.line, p.column) for p in problems] == sorted((p.line, p.column) for p in problems)


def test_the_issue_error_example_is_reproduced_verbatim(monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's sample message comes out character for character (file as given, 15:34, hint)."""
    monkeypatch.chdir(MAPS / "bad")
    _, problems = validate("issue_reall.yaml")
    assert str(problems[0]) == (
        "issue_reall.yaml:15:34: devices.conveyor.segments.conveyor_state.fields.belt_speed.type: "
        "unknown type 'REALL' (did you mean REAL?)"
    )


# ---------------------------------------------------------------------------------------------------------------
# The model the issue's example map produces


def test_issue_example_model() -> None:
    """The issue's map, as written, gives the buses, registers, types, scaling and safe values it says."""
    config = load(ISSUE_EXAMPLE)
    assert config.path == ISSUE_EXAMPLE
    assert config.gateway.shm.mode == 0o660
    assert config.gateway.shm.group is None
    assert config.gateway.shm.lock_timeout == 0.05
    assert config.gateway.control_socket == "/run/gatewayd/control.sock"
    plc = config.bus("plc")
    assert (plc.host, plc.port, plc.timeout, plc.backoff_min, plc.backoff_max) == (
        "127.0.0.1",
        1502,
        0.5,
        0.1,
        10.0,
    )
    conveyor = config.device("conveyor")
    assert (conveyor.bus, conveyor.unit_id, conveyor.poll) == ("plc", 1, 0.1)
    assert (conveyor.write_fc, conveyor.max_gap, conveyor.timeout) == (WriteFc.AUTO, 8, None)
    state, cmd = conveyor.segments
    assert (state.name, state.direction, state.deadman) == ("conveyor_state", Direction.TO_ROS, None)
    assert [f.name for f in state.fields] == ["part_present", "belt_speed", "parts_count", "temperature", "label"]

    part = state.field("part_present")
    assert part.type == Scalar(Prim.BOOL)
    assert part.source == Register(Table.COIL, 0, Encoding.BIT)
    belt = state.field("belt_speed")
    assert belt.type == Scalar(Prim.REAL)
    assert belt.source == Register(Table.HOLDING, 10, Encoding.FLOAT32, Order.BIG, Order.BIG)
    assert belt.unit == "m/s"
    count = state.field("parts_count")
    assert (count.type, count.source) == (Scalar(Prim.UDINT), Register(Table.INPUT, 4, Encoding.UINT32))
    temp = state.field("temperature")
    assert temp.type == Scalar(Prim.LREAL)
    assert temp.source == Register(Table.HOLDING, 20, Encoding.INT16)
    assert (temp.scale, temp.offset, temp.unit) == (0.1, -40.0, "degC")
    label = state.field("label")
    assert label.type == String(16)
    assert label.source == Register(Table.HOLDING, 30, Encoding.STRING, count=8)
    assert all(f.target is None and f.safe is None for f in state.fields)

    assert (cmd.name, cmd.direction, cmd.deadman, cmd.stale_after) == (
        "conveyor_cmd",
        Direction.TO_DEVICE,
        0.5,
        None,
    )
    done = cmd.field("packing_done")
    assert done.source is None
    assert done.target == Register(Table.COIL, 5, Encoding.BIT)
    assert (done.once, done.safe) == (True, False)
    assert isinstance(done.safe, bool)
    speed = cmd.field("speed_setpoint")
    assert speed.target == Register(Table.HOLDING, 40, Encoding.FLOAT32)
    assert (speed.minimum, speed.maximum, speed.on_range, speed.once) == (0.0, 2.5, OnRange.CLAMP, False)
    assert speed.safe == 0.0
    assert isinstance(speed.safe, float)
    assert config.segments() == ((conveyor, state), (conveyor, cmd))
    assert config.types == ()


def test_health_segment_settings_and_their_expansion() -> None:
    """`gateway.health` names the health segment and its period; `enabled: false` turns it off; --expand writes
    the section only when it differs from the default, and what it writes parses back to the same settings."""
    from gatewayd.config.render import render_map

    base = (MAPS / "good" / "minimal.yaml").read_text()
    assert load(MAPS / "good" / "minimal.yaml").gateway.health == HealthSettings("gatewayd_health", 1.0)
    custom = loads("gateway:\n  health: {segment: robot_health, period: 500ms}\n" + base, "custom.yaml")
    assert custom.gateway.health == HealthSettings("robot_health", 0.5)
    off = loads("gateway:\n  health: {enabled: false}\n" + base, "off.yaml")
    assert off.gateway.health.segment is None
    for config in (custom, off):
        text = render_map(config)
        assert "health:" in text
        assert loads(text, "expanded.yaml").gateway.health == config.gateway.health
    assert "health:" not in render_map(load(MAPS / "good" / "minimal.yaml"))


def test_defaults_of_every_optional_key() -> None:
    """Leaving out every optional key gives the defaults docs/config.md states."""
    config = load(MAPS / "good" / "minimal.yaml")
    assert config.gateway == GatewaySettings()
    bus = config.bus("plc")
    assert (bus.port, bus.timeout, bus.backoff_min, bus.backoff_max) == (502, 1.0, 0.1, 10.0)
    device = config.device("press")
    assert (device.unit_id, device.poll, device.write_fc, device.max_gap, device.timeout) == (
        1,
        1.0,
        WriteFc.AUTO,
        8,
        None,
    )
    segment = device.segments[0]
    assert (segment.deadman, segment.stale_after, device.stale_after(segment)) == (None, None, 3.0)
    field = segment.field("pressure")
    assert field.source == Register(Table.INPUT, 0, Encoding.FLOAT32)
    assert (field.scale, field.offset, field.unit, field.on_range, field.once) == (
        1.0,
        0.0,
        None,
        OnRange.CLAMP,
        False,
    )


def test_struct_types_arrays_time_and_anchors() -> None:
    """Struct members keep their relative registers, spans are computed or declared, anchors merge in."""
    config = load(MAPS / "good" / "structs.yaml")
    joint, arm = config.types
    assert joint.name == "Joint"
    assert [(m.name, m.type, m.source) for m in joint.members] == [
        ("position", Scalar(Prim.REAL), Register(Table.HOLDING, 0, Encoding.FLOAT32)),
        ("torque", Scalar(Prim.INT), Register(Table.HOLDING, 2, Encoding.INT16)),
        ("homed", Scalar(Prim.BOOL), Register(Table.HOLDING, 3, Encoding.BIT, bit=0)),
        ("fault", Scalar(Prim.BOOL), Register(Table.HOLDING, 3, Encoding.BIT, bit=1)),
    ]
    assert joint.span == 4
    assert arm.span == 32
    assert arm.members[0].type == Array(joint, 1, 6)
    assert arm.members[1].type == Time()
    assert arm.members[1].source == Register(Table.HOLDING, 24, Encoding.UINT32, word_order=Order.LITTLE)
    assert arm.members[2].source == Register(Table.HOLDING, 28, Encoding.STRING, count=3)

    hc10 = config.device("hc10")
    assert (hc10.poll, hc10.write_fc, hc10.unit_id, hc10.max_gap, hc10.timeout) == (
        0.05,
        WriteFc.MULTIPLE,
        0,
        0,
        0.1,
    )
    state, cmd = hc10.segments
    assert state.stale_after == 1.0
    assert state.field("arm").type is arm
    assert state.field("arm").source == Register(Table.INPUT, 0, Encoding.UINT16)
    assert state.field("status").source == Register(Table.DISCRETE, 0, Encoding.BIT)
    assert state.field("on").source == Register(Table.HOLDING, 99, Encoding.BIT, bit=15)
    assert state.field("serial").source == Register(Table.INPUT, 50, Encoding.STRING, Order.LITTLE, count=40)
    assert state.field("serial").type == String(80)

    target = cmd.field("target")
    assert (target.type, target.target, target.safe) == (joint, None, None)
    jog = cmd.field("jog")
    assert (jog.safe, jog.minimum, jog.maximum, jog.on_range) == ((0.0,) * 6, -1.0, 1.0, OnRange.REFUSE)
    assert cmd.field("note").safe == "idle"
    assert cmd.field("wait").safe == (1, 500_000_000)
    assert cmd.field("horn").once is True
    assert cmd.field("horn").target == Register(Table.COIL, 1, Encoding.BIT)
    assert cmd.field("enable").target == Register(Table.HOLDING, 131, Encoding.UINT16)


@pytest.mark.parametrize("name", ["issue_example.yaml", "structs.yaml", "minimal.yaml"])
def test_reparse_is_deterministic(name: str) -> None:
    """Parsing the same text twice (a SIGHUP reload) gives equal, equally hashed Configs."""
    text = (MAPS / "good" / name).read_text()
    first, second = loads(text, "m.yaml"), loads(text, "m.yaml")
    assert first == second
    assert hash(first) == hash(second)
    assert first is not second


def test_changed_map_gives_a_different_config() -> None:
    """A one-value edit is visible in the Config, so a reload can tell what changed."""
    text = ISSUE_EXAMPLE.read_text()
    edited = text.replace("poll: 100ms", "poll: 200ms")
    assert edited != text
    assert loads(text) != loads(edited)
    assert loads(edited).device("conveyor").poll == 0.2


# ---------------------------------------------------------------------------------------------------------------
# Files and the public API


def test_problem_file_is_the_path_as_given(monkeypatch: pytest.MonkeyPatch) -> None:
    """A relative path prints relative, whether given as str or PathLike."""
    monkeypatch.chdir(MAPS)
    for given_path in ("bad/types.yaml", Path("bad/types.yaml")):
        _, problems = validate(given_path)
        assert {p.file for p in problems} == {"bad/types.yaml"}
        assert str(problems[0]).startswith("bad/types.yaml:")


def test_missing_file_is_a_located_config_error(tmp_path: Path) -> None:
    """A map that cannot be read is a ConfigError at 1:1 saying why."""
    missing = tmp_path / "absent.yaml"
    with pytest.raises(ConfigError) as caught:
        load(missing)
    (problem,) = caught.value.problems
    assert (problem.file, problem.line, problem.column) == (str(missing), 1, 1)
    assert problem.message == "cannot read the map: No such file or directory"


def test_non_utf8_file_is_located_at_the_bad_byte(tmp_path: Path) -> None:
    """A map that is not UTF-8 is a ConfigError at the line and column of the first bad byte."""
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"buses: {}\ndevices:\n  caf\xe9: {}\n")
    _, problems = validate(bad)
    assert [(p.line, p.column, p.message) for p in problems] == [(3, 6, "the map is not UTF-8 text")]


def test_loads_names_problems_after_the_given_filename() -> None:
    """loads() locates problems in the filename it is given, `<string>` by default."""
    with pytest.raises(ConfigError) as default:
        loads("buses: {}\n")
    assert str(default.value) == "<string>:1:1: missing required key 'devices'"
    with pytest.raises(ConfigError) as named:
        loads("buses: {}\n", "inline.yaml")
    assert named.value.problems[0].file == "inline.yaml"


@pytest.mark.parametrize(
    ("mode", "message"),
    [
        ('"0640"', None),
        ('"660"', None),
        ("640", 'gateway.shm.mode: mode must be quoted octal text (write "640")'),
        ('"1777"', "gateway.shm.mode: mode 1777 is out of range 0000..0777"),
        ('"rw-rw----"', "gateway.shm.mode: mode 'rw-rw----' is not an octal mode (write e.g. \"0660\")"),
    ],
)
def test_shm_mode_is_quoted_octal(mode: str, message: str | None) -> None:
    """The shm mode is read as quoted octal text; other forms are errors that say what to write."""
    text = MAPS.joinpath("good", "minimal.yaml").read_text() + f"gateway:\n  shm: {{mode: {mode}}}\n"
    config, problems = validate_text(text)
    if message is None:
        assert config is not None
        assert config.gateway.shm.mode == int(mode.strip('"'), 8)
    else:
        assert [str(p).split(":", 3)[3].strip() for p in problems] == [message]


def validate_text(text: str) -> tuple[Config | None, list[Problem]]:
    """validate() for inline text (through loads, so both entry points agree)."""
    try:
        return loads(text, "t.yaml"), []
    except ConfigError as exc:
        return None, exc.problems


def test_every_key_is_documented() -> None:
    """docs/config.md names every key the parser accepts."""
    from gatewayd.config import devices, fields, parse, structs, wire

    docs = DOCS.read_text()
    keys = {
        *parse.TOP_KEYS,
        *parse.GATEWAY_KEYS,
        *parse.SHM_KEYS,
        *parse.HEALTH_KEYS,
        *parse.MODBUS_TCP_KEYS,
        *devices.DEVICE_KEYS,
        *devices.SEGMENT_KEYS,
        *fields.FIELD_KEYS,
        *wire.WIRE_KEYS,
        *structs.TYPE_KEYS,
        *structs.MEMBER_KEYS,
    }
    missing = sorted(k for k in keys if not re.search(rf"`[^`]*\b{k}\b[^`]*`", docs))
    assert missing == []
    assert "ZERO-BASED" in docs


# ---------------------------------------------------------------------------------------------------------------
# Durations and type names, property-based

units = st.sampled_from(sorted(UNITS))


@settings(max_examples=200)
@given(st.integers(min_value=1, max_value=10**9), units, st.sampled_from(["", " "]))
def test_duration_with_unit_is_exact_seconds(n: int, unit: str, space: str) -> None:
    """`N unit` (with or without a space) is exactly N times the unit, in seconds."""
    assert parse_duration(f"{n}{space}{unit}") == float(Fraction(n) * UNITS[unit])


@settings(max_examples=100)
@given(st.integers(min_value=-(10**6), max_value=10**6))
def test_bare_number_is_refused_with_a_hint(n: int) -> None:
    """A duration without a unit is refused, hinting the millisecond form."""
    with pytest.raises(Invalid) as caught:
        parse_duration(n)
    assert caught.value.message == f"duration {n} has no unit"
    assert caught.value.hint == f"write {n}ms"


@settings(max_examples=100)
@given(st.integers(min_value=0, max_value=10**6), units)
def test_zero_or_negative_duration_is_refused(n: int, unit: str) -> None:
    """Durations are positive: zero and negative values are refused."""
    with pytest.raises(Invalid, match="must be positive"):
        parse_duration(f"-{n}{unit}" if n else f"0{unit}")


def test_poll_duration_reaches_the_model() -> None:
    """A poll period in microseconds, seconds, minutes is converted to float seconds in the Device."""
    base = MAPS.joinpath("good", "minimal.yaml").read_text()
    for text, seconds in (("500us", 0.0005), ("1.5s", 1.5), ("2min", 120.0), ("1h", 3600.0)):
        config = loads(base.replace("bus: plc\n", f"bus: plc\n    poll: {text}\n"))
        assert config.device("press").poll == seconds


elements: st.SearchStrategy[CType] = st.one_of(
    st.sampled_from(list(Prim)).map(Scalar),
    st.integers(min_value=1, max_value=1024).map(String),
    st.just(Time()),
)


@st.composite
def ctypes(draw: st.DrawFn) -> CType:
    """A type: an element, or a 1-D array of one with any bounds."""
    element = draw(elements)
    if not draw(st.booleans()):
        return element
    low = draw(st.integers(min_value=-1000, max_value=1000))
    return Array(element, low, low + draw(st.integers(min_value=0, max_value=1000)))


@settings(max_examples=200)
@given(ctypes())
def test_type_names_round_trip(ctype: CType) -> None:
    """Every type's name parses back to the same type."""
    assert parse_type(type_name(ctype), {}) == ctype


@settings(max_examples=300)
@given(st.text(max_size=40))
def test_any_type_text_parses_or_is_invalid(text: str) -> None:
    """Arbitrary type text either parses or raises Invalid with a message; nothing else escapes."""
    try:
        parse_type(text, {"Axis": StructType("Axis", ())})
    except Invalid as exc:
        assert exc.message


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_damaged_issue_map_never_crashes_the_parser(data: st.DataObject) -> None:
    """Deleting or garbling any line of a valid map gives a Config or located problems, never a crash."""
    lines = ISSUE_EXAMPLE.read_text().splitlines()
    i = data.draw(st.integers(min_value=0, max_value=len(lines) - 1))
    replacement = data.draw(st.sampled_from(["", "  x: 1", "\t", "- a", lines[i][: len(lines[i]) // 2], "{"]))
    text = "\n".join([*lines[:i], replacement, *lines[i + 1 :]])
    config, problems = validate_text(text)
    assert config is not None or problems
    assert all(1 <= p.line <= len(lines) + 1 and p.column >= 1 for p in problems)


def test_world_writable_segment_mode_is_warned_about() -> None:
    """shm.mode with the others' write bit loads, with a located warning: any local user could forge commands
    and truncate a semaphore file under every process that maps it."""
    from gatewayd.config.parse import parse_map

    text = ('gateway:\n  shm: {mode: "0666"}\nbuses:\n  plc: {kind: modbus_tcp, host: 127.0.0.1}\n'
            "devices:\n  d:\n    bus: plc\n    segments:\n      s:\n        direction: to_ros\n"
            "        fields: {v: {type: UINT, from: {holding: 0}}}\n")
    config, problems = parse_map(text, "t.yaml")
    assert config is not None
    (warning,) = [p for p in problems if p.path == "gateway.shm.mode"]
    assert warning.warning and (warning.line, warning.column) == (2, 15) and "every local user" in warning.message
    assert parse_map(text.replace('"0666"', '"0660"'), "t.yaml")[1] == []
