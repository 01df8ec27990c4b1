"""Device profiles: expansion into ordinary devices, parameters, prefix/base/overrides, shadowing, problems located
in the profile (naming the device) or in the map, `gatewayctl profiles` and `gatewayctl validate --expand`.

Maps and profiles are data files under tests/maps/profiles/; each map is validated from its own folder (so
its `profiles.d/` is found and problems print with relative paths) and carries its exact problems as
`# expect: ` lines or in a NAME.expect file.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from gatewayd.config import load, loads, validate
from gatewayd.config.expand import PROFILE_DEVICE_KEYS, PROFILE_KEYS
from gatewayd.config.params import PARAM_KEYS, PARAM_TYPES
from gatewayd.config.parse import parse_map
from gatewayd.config.profiles import Folder, ProfileLibrary, shipped_folder, shipped_shown
from gatewayd.ctl.main import main
from gatewayd.errors import ConfigError
from gatewayd.model import (
    Config,
    Direction,
    Encoding,
    ModbusRtuBus,
    OnRange,
    Prim,
    Register,
    Scalar,
    StructType,
    Table,
    WriteFc,
)

ROOT = Path(__file__).parent.parent
MAPS = Path(__file__).parent / "maps" / "profiles"
BAD = sorted((MAPS / "bad").glob("*.yaml"))
GOOD = MAPS / "good"
SHIPPED = sorted(p.stem for p in (ROOT / "gatewayd" / "profiles").glob("*.yaml"))
DOCS = {
    "yaskawa_hc10_modbus": "hc10.md",
    "conveyor_plc_modbus": "conveyor.md",
    "modbus_io_8di8do": "modbus_io_8di8do.md",
    "safety_zone_selector": "safety_zone_selector.md",
}


def expected(path: Path) -> list[str]:
    """The `# expect: ` lines of a map, then the lines of its NAME.expect file."""
    lines = [line[len("# expect: ") :] for line in path.read_text().splitlines() if line.startswith("# expect: ")]
    sidecar = path.with_suffix(".expect")
    lines += [line for line in sidecar.read_text().splitlines() if line] if sidecar.exists() else []
    return [shipped_from(path.parent, line) for line in lines]


def shipped_from(cwd: Path, line: str) -> str:
    """An expectation written with the checkout's `gatewayd/profiles/`, as shown from `cwd`: a path that opens
    from there (absolute, as the maps' folders are not above the package)."""
    return line.replace("gatewayd/profiles/", f"{shipped_shown(cwd)}/")


def validated(path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Config | None, list[str]]:
    """validate() from the map's folder, by file name: the Config and the problems as printed."""
    monkeypatch.chdir(path.parent)
    config, problems = validate(path.name)
    return config, [str(p) for p in problems]


def same(a: Config, b: Config) -> bool:
    """Equal Configs, whatever file each came from."""
    return replace(a, path=b.path) == b


# ---------------------------------------------------------------------------------------------------------------
# Problems


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_profile_map_reports_exactly_its_expected_problems(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every problem, in the map or inside a profile, with its file:line:col, path and device, in order."""
    want = expected(path)
    assert want
    config, got = validated(path, monkeypatch)
    assert config is None
    assert got == want


def test_a_problem_inside_a_profile_names_the_file_position_and_device(monkeypatch: pytest.MonkeyPatch) -> None:
    """The documented form: `PROFILE:LINE:COL: (via devices.D) PATH-IN-PROFILE: MESSAGE`."""
    monkeypatch.chdir(MAPS / "bad")
    _, problems = validate("profile_errors.yaml")
    typo = problems[0]
    assert (typo.file, typo.line, typo.column, typo.via) == ("profiles.d/typo.yaml", 7, 19, "devices.io1")
    assert typo.path == "segments.io_state.fields.di0.type"
    assert str(typo) == (
        "profiles.d/typo.yaml:7:19: (via devices.io1) segments.io_state.fields.di0.type: "
        "unknown type 'BOOLL' (did you mean BOOL?)"
    )
    with pytest.raises(ConfigError) as caught:
        load("profile_errors.yaml")
    assert caught.value.problems[0] == typo


def test_problems_of_an_override_are_located_in_the_map(monkeypatch: pytest.MonkeyPatch) -> None:
    """An override's bad value is reported at the map's line:col under devices.D.overrides, without `via`."""
    monkeypatch.chdir(MAPS / "bad")
    _, problems = validate("device_errors.yaml")
    scale = next(p for p in problems if p.path.endswith("overrides.widget_state.pressure.scale"))
    assert (scale.file, scale.line, scale.column, scale.via) == ("device_errors.yaml", 30, 40, None)
    assert scale.path == "devices.w5.overrides.widget_state.pressure.scale"


# ---------------------------------------------------------------------------------------------------------------
# Expansion


def test_issue_example_is_accepted_with_the_shipped_profiles(monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's map as written: four devices from four shipped profiles, prefix and override applied."""
    config, got = validated(GOOD / "issue_example.yaml", monkeypatch)
    assert config is not None
    assert got == expected(GOOD / "issue_example.yaml")
    names = {d.name: [s.name for s in d.segments] for d in config.devices}
    assert names == {
        "io1": ["io_state", "io_cmd"],
        "zones": ["zone_request", "zone_state"],
        "hc10": ["hc10_state", "hc10_status", "hc10_cmd", "hc10_motion"],
        "conveyor": ["line1_conveyor_state", "line1_conveyor_cmd"],
    }
    rs485 = config.bus("rs485")
    assert isinstance(rs485, ModbusRtuBus) and rs485.baudrate == 115200

    io1 = config.device("io1")
    assert (io1.bus, io1.unit_id, io1.poll) == ("rs485", 3, 0.01)
    io_cmd = io1.segments[1]
    assert [f.target for f in io_cmd.fields[:8]] == [Register(Table.COIL, i, Encoding.BIT) for i in range(8)]
    assert all(f.safe is False for f in io_cmd.fields[:8])
    watchdog = io_cmd.field("watchdog_ms")
    assert (watchdog.constant, watchdog.unit) == (500, "ms")
    assert watchdog.target == Register(Table.HOLDING, 16, Encoding.UINT16)
    assert io_cmd.deadman == 0.5

    zones = config.device("zones")
    assert (zones.unit_id, zones.poll) == (4, 0.05)  # the profile's default poll
    request = zones.segments[0].field("field")
    assert (request.minimum, request.maximum, request.on_range, request.safe) == (0.0, 3.0, OnRange.REFUSE, 0)
    assert zones.segments[0].field("watchdog_ms").constant == 300

    hc10 = config.device("hc10")
    assert hc10.poll == 0.02
    (pose,) = config.types
    assert pose.name == "Hc10Pose" and [m.name for m in pose.members] == ["x", "y", "z", "rx", "ry", "rz"]
    assert hc10.segments[0].field("tcp").type is pose
    assert all(f.once for f in hc10.segments[3].fields)
    assert [f.target.address for f in hc10.segments[3].fields if f.target] == [130, 131, 132, 144]

    conveyor = config.device("conveyor")
    state, cmd = conveyor.segments
    assert state.field("belt_speed").scale == 0.001
    assert state.field("belt_speed").source == Register(Table.HOLDING, 10, Encoding.FLOAT32)
    assert (cmd.field("speed_setpoint").maximum, cmd.field("packing_done").once) == (2.5, True)


def test_a_profile_expands_to_exactly_the_hand_written_devices(monkeypatch: pytest.MonkeyPatch) -> None:
    """semantics.yaml (parameters, defaults, prefix, base, overrides) equals its expansion written by hand."""
    config, got = validated(GOOD / "semantics.yaml", monkeypatch)
    assert config is not None
    assert got == expected(GOOD / "semantics.yaml")
    assert same(config, load("semantics_explicit.yaml"))


def test_profile_semantics_in_detail(monkeypatch: pytest.MonkeyPatch) -> None:
    """Defaults from the profile and its parameters; device keys win; base moves addresses but not member
    offsets; overrides replace, add and (with null) remove keys; a parameter keeps its YAML type."""
    monkeypatch.chdir(GOOD)
    config = load("semantics.yaml")
    a, b = config.devices
    assert (a.poll, a.write_fc, a.unit_id) == (0.2, WriteFc.MULTIPLE, 2)  # poll: ${period}, default 200ms
    assert (b.poll, b.write_fc, b.unit_id) == (0.5, WriteFc.MULTIPLE, 3)  # the device's own poll wins
    a_state, a_cmd = a.segments
    b_state, b_cmd = b.segments
    assert (a_cmd.deadman, b_cmd.deadman) == (None, 1.0)  # optional parameter unset, then set
    assert b_state.field("flow").source == Register(Table.INPUT, 101, Encoding.FLOAT32)  # override address + base
    assert b_state.field("running").source == Register(Table.DISCRETE, 100, Encoding.BIT)
    diag = b_state.field("diag")
    assert diag.source is not None and diag.source.address == 110
    assert isinstance(diag.type, StructType) and [m.source.address for m in diag.type.members if m.source] == [0, 2]
    temp = b_state.field("temp")
    assert (temp.scale, temp.unit, a_state.field("temp").unit) == (0.01, "degC", None)
    setpoint = b_cmd.field("flow_setpoint")
    assert (setpoint.safe, setpoint.on_range, setpoint.maximum) == (None, OnRange.REFUSE, 8.0)
    assert (a_cmd.field("flow_setpoint").safe, a_cmd.field("flow_setpoint").maximum) == (0.0, 5.0)
    assert (a_cmd.field("start").once, b_cmd.field("start").once) == (True, False)
    assert b_cmd.field("watchdog").constant == 1000
    assert b_cmd.field("watchdog").target == Register(Table.HOLDING, 120, Encoding.UINT16)


def test_a_user_profile_shadows_the_shipped_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """profiles.d/NAME.yaml next to the map is used instead of gatewayd/profiles/NAME.yaml."""
    config, got = validated(MAPS / "shadow" / "shadow.yaml", monkeypatch)
    assert config is not None and got == []
    device = config.device("conveyor")
    assert device.poll == 0.25
    (state,) = device.segments
    assert [f.name for f in state.fields] == ["belt_speed"]
    assert state.field("belt_speed").source == Register(Table.HOLDING, 10, Encoding.INT16)


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("bus", ["{kind: modbus_tcp, host: 127.0.0.1}", "{kind: modbus_rtu, device: /dev/ttyS1}"])
def test_every_shipped_profile_loads_on_its_own(name: str, bus: str) -> None:
    """Each shipped profile, with its defaults, expands without errors on a TCP bus and on an RTU line."""
    config = loads(f"buses:\n  b: {bus}\ndevices:\n  d: {{bus: b, unit_id: 7, profile: {name}}}\n", "m.yaml")
    assert config.device("d").segments


@settings(max_examples=40, deadline=None)
@given(
    base=st.integers(min_value=0, max_value=65535 - 130),
    prefix=st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True),
)
def test_base_and_prefix_shift_every_address_and_name(base: int, prefix: str) -> None:
    """For any base and prefix, each address is the profile's plus base and each segment name prefix + name."""
    library = ProfileLibrary((Folder(GOOD / "profiles.d", "profiles.d", False), shipped_folder()))
    head = "buses: {b: {kind: modbus_tcp, host: h}}\ndevices:\n  plain: {bus: b, unit_id: 1, profile: pump}\n"
    moved = f"  moved: {{bus: b, unit_id: 2, profile: pump, base: {base}, prefix: {prefix}}}\n"
    config, problems = parse_map(head + moved, "m.yaml", library)
    assert config is not None, problems
    plain, shifted = config.devices
    assert [s.name for s in shifted.segments] == [prefix + s.name for s in plain.segments]
    for p_seg, s_seg in zip(plain.segments, shifted.segments, strict=True):
        for p_field, s_field in zip(p_seg.fields, s_seg.fields, strict=True):
            for p_reg, s_reg in ((p_field.source, s_field.source), (p_field.target, s_field.target)):
                assert (p_reg is None) == (s_reg is None)
                if p_reg is not None and s_reg is not None:
                    assert s_reg == replace(p_reg, address=p_reg.address + base)


@pytest.mark.parametrize(
    ("sim", "profile", "segment"),
    [("conveyor", "conveyor_plc_modbus", "conveyor_state"), ("conveyor", "conveyor_plc_modbus", "conveyor_cmd"),
     ("hc10", "yaskawa_hc10_modbus", "hc10_state"), ("hc10", "yaskawa_hc10_modbus", "hc10_status"),
     ("hc10", "yaskawa_hc10_modbus", "hc10_cmd")],
)  # fmt: skip
def test_shipped_profiles_use_the_simulators_register_addresses(sim: str, profile: str, segment: str) -> None:
    """Every field of a profile that the simulator also names sits at the simulator's table and address."""
    import importlib

    module = importlib.import_module(f"tools.sim.{sim}")
    config = loads(f"buses: {{b: {{kind: modbus_tcp, host: h}}}}\ndevices:\n  d: {{bus: b, profile: {profile}}}\n")
    aliases = {("hc10_status", "status_word"): "STATUS", ("hc10_status", "speed_override"): "OVERRIDE_ACTUAL"}
    checked = 0
    for f in next(s for s in config.device("d").segments if s.name == segment).fields:
        register = f.source or f.target
        sim_register = getattr(module, aliases.get((segment, f.name), f.name.upper()), None)
        if register is None or not isinstance(sim_register, Register) or register.bit is not None:
            continue
        assert (register.table, register.address) == (sim_register.table, sim_register.address), f.name
        checked += 1
    assert checked >= 2


# ---------------------------------------------------------------------------------------------------------------
# gatewayctl profiles, validate --expand


def test_gatewayctl_profiles_lists_files_parameters_segments_and_shadowing(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each profile with its file, parameters (type, default, unit) and segments; a shadowing one says so."""
    monkeypatch.chdir(MAPS)
    assert main(["profiles", "shadow/shadow.yaml"]) == 0
    out = capsys.readouterr().out
    shipped = shipped_shown()
    assert not shipped.startswith("gatewayd/") and (Path(shipped) / "conveyor_plc_modbus.yaml").is_file()
    out = out.replace(f"{shipped}/", "gatewayd/profiles/")
    assert (
        "conveyor_plc_modbus  shadow/profiles.d/conveyor_plc_modbus.yaml  "
        "(shadows the shipped gatewayd/profiles/conveyor_plc_modbus.yaml)\n"
        "    our own conveyor PLC, with its belt speed in mm/s\n"
        "    parameters: none\n"
        "    segments: conveyor_state (to_ros)\n"
    ) in out
    assert (
        "modbus_io_8di8do  gatewayd/profiles/modbus_io_8di8do.yaml\n"
        "    generic 8 DI / 8 DO Modbus I/O module with a communication watchdog\n"
        "    parameters: watchdog_ms UINT = 500 ms, deadman DURATION = 500ms\n"
        "    segments: io_state (to_ros), io_cmd (to_device)\n"
    ) in out
    assert f"\n{len(SHIPPED)} profile(s) from shadow/profiles.d/, gatewayd/profiles/\n" in out


def test_gatewayctl_profiles_lists_every_built_in_kind_with_its_keys_and_segments(
    capsys: pytest.CaptureFixture[str]
) -> None:
    """The BMS protocols, the CiA 402 drives and DBC devices are listed the way the YAML profiles are: how a map
    selects them, every key their parser accepts, and the segments a device of that kind gets."""
    from gatewayd.config import serial_devices
    from gatewayd.config.builtins import KINDS
    from gatewayd.protocols import cia402 as can_devices
    from gatewayd.protocols import dbc as can_dbc

    # Every kind the parsers accept is listed, and nothing else.
    assert {k.name for k in KINDS} == {*serial_devices.PROTOCOLS, *can_devices.PROFILES, "dbc"}
    assert main(["profiles", str(MAPS / "shadow" / "shadow.yaml")]) == 0
    out = capsys.readouterr().out
    listed = out[out.index("Built-in device kinds"):]
    assert listed.endswith(f"{len(KINDS)} built-in kind(s)\n")
    for kind in KINDS:
        start = listed.index(f"\n{kind.name}  {kind.selector}, on a {kind.bus_kind} bus  ({kind.doc})\n")
        lines = listed[start + 1:].splitlines()
        at = next(i for i, line in enumerate(lines) if line.startswith("    keys: "))
        text = [lines[at].removeprefix("    keys: ")]
        for line in lines[at + 1:]:
            if not line.startswith("      "):  # the wrapped key list ends at the next 4-space line
                break
            text.append(line)
        assert " ".join(text).replace(",", " ").split() == list(kind.keys)
    assert set(KINDS[0].keys) == set(serial_devices.BMS_KEYS) and set(KINDS[5].keys) == set(can_dbc.DEVICE_KEYS)
    bms = listed[listed.index("\njbd  "):listed.index("\ndaly  ")]
    assert "      bms_state (to_ros, ROS sensor_msgs/BatteryState)\n" in bms
    assert "cell_voltage ARRAY[0..3] OF REAL V" in " ".join(bms.split())  # the example's cells: 4
    wheels = listed[listed.index("\ndiff_drive  "):listed.index("\ncia402_drive  ")]
    for line in ("wheel_cmd (to_device, ROS geometry_msgs/Twist)", "wheel_ctl (to_device)",
                 "wheel_state (to_ros, ROS sensor_msgs/JointState)"):
        assert f"      {line}\n" in wheels
    assert "segments: from the map's `segments:`" in listed[listed.index("\ndbc  "):]


def test_validate_expand_shows_what_the_built_in_devices_generate(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A protocol device is written back as its keys; the segments they make follow the map as comments, each
    with its fields, and the text still parses to the same Config (the comments are not read back)."""
    monkeypatch.chdir(ROOT)
    assert main(["validate", "--expand", "etc/gatewayd.yaml"]) == 0
    out = capsys.readouterr().out
    tail = out[out.index("# bms (protocol: jbd) generates these segments"):]
    assert all(line.startswith("#") for line in tail.splitlines())
    assert "#   bms_state (to_ros, ROS sensor_msgs/BatteryState)\n" in tail
    assert "# wheels (profile: diff_drive) generates these segments" in tail
    assert "#   wheel_state (to_ros, ROS sensor_msgs/JointState)\n" in tail
    assert "conveyor" not in tail  # register devices are written out whole already
    assert same(loads(out, "expanded.yaml"), load("etc/gatewayd.yaml"))


def test_gatewayctl_profiles_shows_required_optional_and_broken(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Required and optional parameters are marked; a profile that does not parse shows its problem."""
    monkeypatch.chdir(MAPS)
    assert main(["profiles", "bad/device_errors.yaml"]) == 0
    out = capsys.readouterr().out
    assert "    parameters: span_max REAL = 10 bar, wait DURATION (required), channel UINT = 0\n" in out
    assert (
        "flow  bad/profiles.d/flow.yaml\n    parameters: none\n    segments: none\n"
        "    bad/profiles.d/flow.yaml:5:79: YAML syntax error: while parsing a flow mapping, expected ',' or '}', "
        "but got '{' (inside {...} a parameter reference must be quoted: \"${name}\")\n"
    ) in out
    main(["profiles", "good/semantics.yaml"])
    assert "deadman DURATION (optional)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "path",
    [GOOD / "issue_example.yaml", GOOD / "semantics.yaml", MAPS / "shadow" / "shadow.yaml",
     *sorted((ROOT / "tests" / "maps" / "good").glob("*.yaml")), ROOT / "etc" / "gatewayd.yaml",
     *sorted((ROOT / "tests" / "maps" / "buses" / "good").glob("*.yaml"))],
    ids=lambda p: f"{p.parent.name}/{p.stem}",
)  # fmt: skip
def test_validate_expand_prints_a_map_that_parses_to_the_same_config(
    path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`validate --expand` prints YAML without profiles that parses, on its own, to an equal Config."""
    monkeypatch.chdir(path.parent)
    assert main(["validate", "--expand", path.name]) == 0
    captured = capsys.readouterr()
    _, problems = validate(path.name)
    assert captured.err.splitlines() == [str(p) for p in problems]  # warnings go to stderr, not into the YAML
    data = yaml.safe_load(captured.out)
    # Protocol devices whose driver builds the segments (a BMS, CANopen drives) are written by their own keys.
    built = ("jbd", "daly", "diff_drive", "cia402_drive")
    assert all(("profile" not in device or device["profile"] in built) and
               ("segments" in device or device.get("protocol") in built or device.get("profile") in built)
               for device in data["devices"].values())
    assert same(loads(captured.out, "expanded.yaml"), load(path.name))


def test_validate_expand_of_a_bad_map_prints_errors_and_exits_78(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """No YAML for a map with errors: the problems go to stderr and the exit code is EX_CONFIG."""
    monkeypatch.chdir(MAPS / "bad")
    assert main(["validate", "--expand", "profile_errors.yaml"]) == 78
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines()[0].startswith("profiles.d/typo.yaml:7:19: (via devices.io1)")
    assert captured.err.splitlines()[-1] == "profile_errors.yaml: 18 error(s)"


# ---------------------------------------------------------------------------------------------------------------
# Documentation


def test_every_profile_key_is_documented() -> None:
    """docs/profiles.md names every key of a profile file, of a profile device and of a parameter, and every
    parameter type; each shipped profile has its register map in docs/devices/."""
    import re

    docs = (ROOT / "docs" / "profiles.md").read_text()
    keys = {*PROFILE_KEYS, *PROFILE_DEVICE_KEYS, *PARAM_KEYS, *PARAM_TYPES, "profiles.d", "${"}
    missing = sorted(k for k in keys if not re.search(rf"`[^`]*{re.escape(k)}[^`]*`", docs))
    assert missing == []
    assert sorted(DOCS) == SHIPPED
    for name, page in DOCS.items():
        text = (ROOT / "docs" / "devices" / page).read_text()
        assert name in text
    zones = (ROOT / "docs" / "devices" / "safety_zone_selector.md").read_text()
    assert "not a safety function" in zones and "requests" in zones


def test_model_of_profile_fields_is_plain() -> None:
    """Nothing in the model says a profile was used: a profile device equals the same device written out."""
    config = loads("buses: {b: {kind: modbus_tcp, host: h}}\ndevices:\n  d: {bus: b, profile: conveyor_plc_modbus}\n")
    explicit = loads(
        "buses: {b: {kind: modbus_tcp, host: h}}\ndevices:\n  d:\n    bus: b\n    poll: 100ms\n    segments:\n"
        "      conveyor_cmd:\n        direction: to_device\n        deadman: 500ms\n        fields:\n"
        "          packing_done: {type: BOOL, to: {coil: 5}, once: true, safe: false}\n"
        "          speed_setpoint: {type: REAL, to: {holding: 40}, unit: m/s, min: 0, max: 2.5, safe: 0}\n"
    )
    cmd = config.device("d").segments[1]
    assert cmd == explicit.device("d").segments[0]
    assert cmd.field("packing_done").type == Scalar(Prim.BOOL)
    assert cmd.direction is Direction.TO_DEVICE
