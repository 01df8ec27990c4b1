"""Raw-CAN devices in the map: a DBC file's messages become segments of typed fields, mistakes are located."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from gatewayd.config import validate
from gatewayd.model import Config, Direction, OnRange, Point, Prim, Scalar
from gatewayd.protocols import dbc as can_dbc
from gatewayd.protocols.dbc import signal_prim

DBC = Path(__file__).parent / "data" / "charger.dbc"

ISSUE_FORM = """\
buses:
  can1: {kind: can, interface: socketcan, channel: can1, bitrate: 500000}
devices:
  charger:
    bus: can1
    dbc: can/charger.dbc
    segments:
      charger_state: {direction: to_ros, messages: [ChargerStatus], stale_after: 1s}
      charger_cmd:   {direction: to_device, messages: [ChargerControl], cycle: 100ms}
"""


@pytest.fixture
def write_map(tmp_path: Path) -> Iterator[Callable[[str], Path]]:
    """Writes a map beside `can/charger.dbc` (the test DBC) in a fresh folder."""
    (tmp_path / "can").mkdir()
    shutil.copy(DBC, tmp_path / "can" / "charger.dbc")

    def write(text: str) -> Path:
        path = tmp_path / "gatewayd.yaml"
        path.write_text(text)
        return path

    yield write


def load_ok(path: Path) -> Config:
    config, problems = validate(str(path))
    assert config is not None, "\n".join(str(p) for p in problems)
    assert not problems
    return config


def errors_of(path: Path) -> list[str]:
    """The problems as printed, without the leading file name."""
    config, problems = validate(str(path))
    assert config is None
    return [str(p)[len(str(path)) + 1 :] for p in problems]


def test_the_issue_form_loads(write_map: Callable[[str], Path]) -> None:
    """The issue's charger: one field per signal, units and ranges from the DBC, points `Message.Signal`."""
    config = load_ok(write_map(ISSUE_FORM))
    device = config.device("charger")
    assert device.protocol is not None and device.protocol.kind == "dbc"
    settings = device.protocol.settings
    assert isinstance(settings, can_dbc.DbcSettings)
    dbc = settings.path
    assert Path(dbc).is_absolute() and Path(dbc).read_bytes() == DBC.read_bytes()
    assert set(settings.messages) == {"ChargerStatus", "ChargerControl", "ChargerInfo", "ElconStatus"}  # compiled once
    state, cmd = device.segments
    assert (state.direction, state.stale_after, state.ros) == (Direction.TO_ROS, 1.0, None)
    assert [f.name for f in state.fields] == ["OutputVoltage", "OutputCurrent", "Temperature", "State", "Fault",
                                              "Counter", "AcVoltage"]
    volts = state.field("OutputVoltage")
    assert (volts.type, volts.unit, volts.minimum, volts.maximum) == (Scalar(Prim.REAL), "V", 0.0, 1000.0)
    assert volts.point == Point("ChargerStatus.OutputVoltage")
    assert (volts.scale, volts.offset, volts.source) == (1.0, 0.0, None)  # the driver applies the DBC's
    assert state.field("Temperature").type == Scalar(Prim.INT)  # 0..255 - 40 does not fit SINT
    assert state.field("Fault").type == Scalar(Prim.BOOL)
    assert state.field("State").type == Scalar(Prim.USINT)
    assert (cmd.direction, cmd.cycle) == (Direction.TO_DEVICE, 0.1)
    assert device.poll == 0.1  # commands looked at as often as they are sent
    assert [f.point.key for f in cmd.fields if f.point] == [
        "ChargerControl.Enable", "ChargerControl.Mode", "ChargerControl.VoltageLimit", "ChargerControl.CurrentLimit"]
    limit = cmd.field("CurrentLimit")
    assert (limit.minimum, limit.maximum, limit.on_range, limit.safe) == (0.0, 150.0, OnRange.CLAMP, 0.0)
    assert cmd.field("Enable").safe is False  # GenSigStartValue 0


def test_cycle_and_stale_after_default_from_the_dbc(write_map: Callable[[str], Path]) -> None:
    """GenMsgCycleTime 100 ms: commands resent every 100 ms, state STALE after three missed frames."""
    config = load_ok(write_map(ISSUE_FORM.replace(", stale_after: 1s", "").replace(", cycle: 100ms", "")))
    state, cmd = config.device("charger").segments
    assert state.stale_after == pytest.approx(0.3)
    assert cmd.cycle == pytest.approx(0.1)


def test_types_follow_length_sign_and_scale(write_map: Callable[[str], Path]) -> None:
    """Multiplexed, float, big-endian and extended-id messages: types from each signal."""
    text = ISSUE_FORM.replace("[ChargerStatus]", "[ChargerStatus, ChargerInfo, ElconStatus]")
    state = load_ok(write_map(text)).device("charger").segments[0]
    types = {f.name: f.type for f in state.fields}
    assert types["SerialNumber"] == Scalar(Prim.UDINT)
    assert types["Efficiency"] == Scalar(Prim.REAL)  # SIG_VALTYPE_ 1: IEEE float
    assert types["CellTemperature"] == Scalar(Prim.REAL)
    assert types["Energy"] == Scalar(Prim.REAL)  # 24 bits at 0.001: float's mantissa holds it
    assert types["Page"] == Scalar(Prim.USINT)
    assert state.field("PackVoltage").maximum == 6553.5


def test_signal_overrides(write_map: Callable[[str], Path]) -> None:
    """`signals:` renames a field, widens its type, sets a safe value and the range rule."""
    text = ISSUE_FORM.replace(
        "cycle: 100ms}",
        "cycle: 100ms,\n                     signals: {Enable: {name: enable, safe: false},"
        " ChargerControl.CurrentLimit: {type: LREAL, safe: 2.5, on_range: refuse}}}",
    ).replace("stale_after: 1s}", "stale_after: 1s, signals: {Counter: {type: UDINT, name: frame_counter}}}")
    device = load_ok(write_map(text)).device("charger")
    state, cmd = device.segments
    assert state.field("frame_counter").type == Scalar(Prim.UDINT)
    assert state.field("frame_counter").point == Point("ChargerStatus.Counter")
    assert cmd.field("enable").safe is False
    current = cmd.field("CurrentLimit")
    assert (current.type, current.safe, current.on_range) == (Scalar(Prim.LREAL), 2.5, OnRange.REFUSE)


BAD_CASES = {
    "missing_file": (
        ISSUE_FORM.replace("can/charger.dbc", "can/nope.dbc"),
        ["6:10: devices.charger.dbc: cannot read DBC file 'can/nope.dbc': No such file or directory "
         "(paths in the map are relative to the map's own directory)"],
    ),
    "unknown_message": (
        ISSUE_FORM.replace("[ChargerStatus]", "[ChargerStatu]"),
        ["8:53: devices.charger.segments.charger_state.messages[0]: unknown DBC message 'ChargerStatu' "
         "(did you mean ChargerStatus?)"],
    ),
    "misplaced_keys": (
        ISSUE_FORM.replace("stale_after: 1s}", "cycle: 1s}").replace("cycle: 100ms}", "stale_after: 1s}"),
        ["8:69: devices.charger.segments.charger_state.cycle: 'cycle' is how often gatewayd sends a command "
         "frame, so it applies to to_device segments only",
         "9:73: devices.charger.segments.charger_cmd.stale_after: 'stale_after' ages received messages, so it "
         "applies to to_ros segments only"],
    ),
    "multiplexed_command": (
        ISSUE_FORM.replace("[ChargerControl]", "[ChargerInfo]"),
        ["9:56: devices.charger.segments.charger_cmd.messages[0]: message 'ChargerInfo' is multiplexed; "
         "gatewayd does not send those (receive it in a to_ros segment)"],
    ),
    "two_senders": (
        ISSUE_FORM + "      again: {direction: to_device, messages: [ChargerControl]}\n",
        ["10:48: devices.charger.segments.again.messages: message 'ChargerControl' is already sent by segment "
         "'charger_cmd' (each command frame has one source)"],
    ),
    "bad_override": (
        ISSUE_FORM.replace("stale_after: 1s}", "stale_after: 1s, signals: {OutputVoltage: {type: INT},"
                           " Voltage: {name: v}, Fault: {safe: 1}}}"),
        ["8:118: devices.charger.segments.charger_state.signals.OutputVoltage.type: signal OutputVoltage has "
         "scale 0.1 and offset 0, so its values are not integers; INT cannot hold them (use REAL or LREAL; "
         "the default here is REAL)",
         "8:124: devices.charger.segments.charger_state.signals.Voltage: no signal 'Voltage' in the listed "
         "messages (did you mean AcVoltage?)",
         "8:152: devices.charger.segments.charger_state.signals.Fault.safe: 'safe' is sent to the device when "
         "commands stop, so it applies to to_device segments only"],
    ),
    "empty_messages": (
        ISSUE_FORM.replace("[ChargerStatus]", "[]"),
        ["8:52: devices.charger.segments.charger_state.messages: expected a list of DBC message names, got an "
         "empty list"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_mistakes_are_located(case: str, write_map: Callable[[str], Path]) -> None:
    """Each mistake is reported at its value with the key path, a did-you-mean where one helps."""
    text, want = BAD_CASES[case]
    assert errors_of(write_map(text)) == want


def test_dbc_syntax_error_names_its_line(write_map: Callable[[str], Path], tmp_path: Path) -> None:
    """A DBC that does not parse is an error at `dbc:` naming the DBC's own line and column."""
    broken = DBC.read_text().replace('[0|1000] "V" Gateway', '[0|1000 "V" Gateway', 1)
    (tmp_path / "can" / "charger.dbc").write_text(broken)
    assert errors_of(write_map(ISSUE_FORM)) == [
        "6:10: devices.charger.dbc: DBC file 'can/charger.dbc' is not valid: invalid syntax at line 18, column 46"]


def test_overlapping_signals_are_reported(write_map: Callable[[str], Path], tmp_path: Path) -> None:
    """cantools' strict check (overlapping signals) surfaces as a located error."""
    broken = DBC.read_text().replace("SG_ Fault : 43|1", "SG_ Fault : 42|1")
    (tmp_path / "can" / "charger.dbc").write_text(broken)
    assert errors_of(write_map(ISSUE_FORM)) == [
        "6:10: devices.charger.dbc: DBC file 'can/charger.dbc' is not valid: The signals Fault and State are "
        "overlapping in message ChargerStatus."]


COLLIDING = """\
VERSION ""
NS_ :
BS_:
BU_: A
BO_ 256 One: 2 A
 SG_ Speed : 0|8@1+ (1,0) [0|255] "" A
 SG_ class : 8|8@1+ (1,0) [0|255] "" A
BO_ 257 Two: 1 A
 SG_ Speed : 0|8@1+ (1,0) [0|255] "" A
"""


def test_field_names_must_be_unique_and_not_keywords(write_map: Callable[[str], Path], tmp_path: Path) -> None:
    """Two messages' `Speed` collide, and `class` is a C++ keyword: both need a rename under signals:."""
    (tmp_path / "can" / "charger.dbc").write_text(COLLIDING)
    text = ISSUE_FORM.replace("[ChargerStatus]", "[One, Two]").replace(
        "      charger_cmd:   {direction: to_device, messages: [ChargerControl], cycle: 100ms}\n", "")
    assert errors_of(write_map(text)) == [
        "8:53: devices.charger.segments.charger_state.messages: signal One.class cannot be a field named 'class' "
        "(a C or C++ keyword, or too long) (rename it under signals: {class: {name: ...}})",
        "8:58: devices.charger.segments.charger_state.messages: signal Two.Speed would be field 'Speed', as "
        "One.Speed is (rename one under signals: {Speed: {name: ...}})",
    ]
    fixed = text.replace("stale_after: 1s}", "stale_after: 1s, signals: {class: {name: klass}, Two.Speed: "
                         "{name: speed2}}}")
    fields = load_ok(write_map(fixed)).device("charger").segments[0].fields
    assert [f.name for f in fields] == ["Speed", "klass", "speed2"]


def test_signal_prim_sizes_integers_to_fit() -> None:
    """Scaled integer signals get the smallest C integer type that holds every scaled value."""
    from cantools.database.can import Signal
    from cantools.database.conversion import BaseConversion

    def sig(bits: int, signed: bool = False, scale: float = 1, offset: float = 0) -> Signal:
        conversion = BaseConversion.factory(scale=scale, offset=offset)
        return Signal("S", 0, bits, "little_endian", signed, conversion=conversion)

    assert signal_prim(sig(8)) is Prim.USINT
    assert signal_prim(sig(8, signed=True)) is Prim.SINT
    assert signal_prim(sig(8, scale=2)) is Prim.UINT
    assert signal_prim(sig(16, offset=-1)) is Prim.DINT
    assert signal_prim(sig(32, signed=True)) is Prim.DINT
    assert signal_prim(sig(64)) is Prim.ULINT
    assert signal_prim(sig(64, scale=2)) is Prim.LREAL  # beyond 64 bits
    assert signal_prim(sig(12, scale=0.5)) is Prim.REAL
    assert signal_prim(sig(32, scale=0.001)) is Prim.LREAL
    assert signal_prim(sig(1)) is Prim.BOOL


def test_every_key_is_documented() -> None:
    """docs/devices/can_dbc.md names every key the parser accepts."""
    docs = (Path(__file__).parent.parent / "docs" / "devices" / "can_dbc.md").read_text()
    keys = {*can_dbc.DEVICE_KEYS, *can_dbc.SEGMENT_KEYS, *can_dbc.SIGNAL_KEYS}
    assert sorted(k for k in keys if f"| `{k}` |" not in docs) == []


def test_rendered_device_parses_back_to_the_same_device(write_map: Callable[[str], Path]) -> None:
    """`validate --expand` form (render_device): every override explicit, the same Device when read back."""
    text = ISSUE_FORM.replace("[ChargerStatus]", "[ChargerStatus, ChargerInfo]").replace(
        "cycle: 100ms}", "cycle: 100ms, deadman: 500ms, signals: {Enable: {name: enable, safe: true},"
        " CurrentLimit: {on_range: refuse, type: LREAL}}}")
    device = load_ok(write_map(text)).device("charger")
    rendered = yaml.safe_dump({"buses": {"can1": {"kind": "can", "interface": "socketcan", "channel": "can1"}},
                               "devices": {"charger": can_dbc.render_device(device)}}, sort_keys=False)
    again = load_ok(write_map(rendered)).device("charger")
    assert again == device
