"""The CiA 402 protocol: drives on `kind: canopen` buses (profile diff_drive or cia402_drive), their typed settings
(`DriveSettings`, which the driver takes as they are), how the map gives them, and their `--expand` form.

    wheels:
      bus: can0
      profile: diff_drive
      drives: {left: {node: 2, eds: drives/servo.eds}, right: {node: 3, eds: drives/servo.eds, invert: true}}
      wheel_radius: 0.1
      track_width: 0.5
      gear_ratio: 20
      encoder_cpr: 4096
      deadman: 200ms

Every EDS is loaded here, with canopen's own reader, so a missing or unreadable file, or one that lacks an
object the driver maps (controlword, statusword, target and actual velocity, position, PDO parameters,
heartbeat objects), is a located error of the map. Every key is documented in docs/devices/canopen.md; the
segments a profile makes are gatewayd/protocols/cia402_segments.py's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gatewayd.config.devices import UNGUARDED, WRITERS
from gatewayd.config.durations import duration as format_duration
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_bool,
    get_choice,
    get_duration,
    get_int,
    get_map,
    get_number,
    get_str,
    join,
    value_of,
)
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import CanopenBus, Device, DeviceProtocol, Prim, Scalar, Segment
from gatewayd.protocols.cia402_segments import DEFAULT_JOINTS, JOINT_NAME_LENGTH, Polled, Shape, names, segments

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

PROFILES = ("diff_drive", "cia402_drive")
COMMON_KEYS = ("bus", "profile", "gear_ratio", "encoder_cpr", "mode", "deadman", "poll", "stale_after", "prefix",
               "heartbeat", "heartbeat_timeout", "consumer_timeout", "event_timer", "inhibit", "boot_timeout", "sdo")
DIFF_KEYS = (*COMMON_KEYS, "drives", "wheel_radius", "track_width", "command", "max_wheel_speed", "joints")
SINGLE_KEYS = (*COMMON_KEYS, "node", "eds", "invert", "max_speed")
DRIVE_KEYS = ("node", "eds", "invert")
SDO_KEYS = ("drive", "index", "subindex", "type", "scale", "unit")
ROLES = ("left", "right")
COMMANDS = ("twist", "wheels")
MODES = (3, 9)
DEFAULT_DEADMAN = 0.5
DEFAULT_POLL = 0.1
DEFAULT_STALE = 0.5

# Objects the driver writes or maps, with their names for messages.
REQUIRED_OBJECTS: dict[int, str] = {
    0x1016: "consumer heartbeat time",
    0x1017: "producer heartbeat time",
    0x1400: "RPDO1 communication parameter",
    0x1600: "RPDO1 mapping parameter",
    0x1800: "TPDO1 communication parameter",
    0x1801: "TPDO2 communication parameter",
    0x1A00: "TPDO1 mapping parameter",
    0x1A01: "TPDO2 mapping parameter",
    0x6040: "controlword",
    0x6041: "statusword",
    0x6060: "modes of operation",
    0x6064: "position actual value",
    0x606C: "velocity actual value",
    0x60FF: "target velocity",
}
MAPPED = (0x6040, 0x60FF, 0x6041, 0x606C, 0x6064)
SDO_TYPES = {p.value: p for p in Prim if p is not Prim.CHAR}
SHIPPED_EDS = Path(__file__).resolve().parent.parent / "data" / "drives" / "servo.eds"
TIMING = ("heartbeat", "consumer_timeout", "heartbeat_timeout", "event_timer", "inhibit", "boot_timeout")
NUMBERS = ("gear_ratio", "wheel_radius", "track_width", "max_wheel_speed", "max_speed")


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """One drive of the device: its role (`left`, `right`, or `drive`), node id, EDS file (None: the shipped
    generic servo EDS) and direction."""

    role: str
    node: int
    eds: Path | None = None
    invert: bool = False

    @property
    def eds_file(self) -> Path:
        """The EDS the driver reads."""
        return self.eds or SHIPPED_EDS


@dataclass(frozen=True, slots=True)
class SdoPoll:
    """A slow value read by SDO every poll: field point key `sdo.<name>`, value = raw * scale."""

    name: str
    role: str
    index: int
    subindex: int
    scale: float = 1.0


@dataclass(frozen=True, slots=True)
class DriveSettings:
    """Everything the CiA 402 driver needs beyond the bus: drives, mechanics, PDO timing, heartbeats.

    `given` names the settings the map wrote (the others are these defaults): `--expand` writes those back."""

    kind: str
    drives: tuple[NodeSpec, ...]
    gear_ratio: float = 1.0
    encoder_cpr: int = 4096
    mode: int = 3
    wheel_radius: float = 0.1
    track_width: float = 0.5
    command: str = "twist"  # diff_drive: twist (linear/angular) or wheels (left/right)
    max_wheel_speed: float | None = None
    max_speed: float | None = None  # cia402_drive: the command's limit (rad/s)
    heartbeat: float = 0.1  # each drive's own heartbeat period (0x1017)
    heartbeat_timeout: float = 0.35  # gatewayd's loss time for a drive's heartbeat
    consumer_timeout: float = 0.5  # each drive's loss time for gatewayd's heartbeat (0x1016)
    event_timer: float = 0.02  # TPDO event timer without SYNC (0x1800.5)
    inhibit: float = 0.001  # TPDO inhibit time (0x1800.3)
    boot_timeout: float = 2.0
    sdo: tuple[SdoPoll, ...] = ()
    given: frozenset[str] = frozenset()

    @classmethod
    def of(cls, device: Device) -> DriveSettings:
        """The settings of a device whose protocol kind is diff_drive or cia402_drive."""
        settings = device.protocol.settings if device.protocol is not None else None
        if not isinstance(settings, DriveSettings):
            raise ValueError(f"device {device.name} has no CiA 402 settings")
        return settings


def parse_can_device(
    report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
) -> Device | None:
    """A device on a CANopen bus: one of the CiA 402 profiles."""
    profile = get_str(report, node, "profile", path, required=True)
    if profile is None:
        return None
    if profile not in PROFILES:
        at = value_of(report, node, "profile", path) or node
        report.error(at, join(path, "profile"), f"unknown CANopen profile '{profile}'",
                     did_you_mean(profile, PROFILES) or f"known: {', '.join(PROFILES)}")
        return None
    return _drive_device(report, name, node, path, profile, context)


def _drive_device(report: Report, name: str, node: MapNode, path: str, profile: str, context: Context
                  ) -> Device | None:
    diff = profile == "diff_drive"
    check_keys(report, node, path, DIFF_KEYS if diff else SINGLE_KEYS)
    bus = get_str(report, node, "bus", path, required=True)
    drives = _drives(report, node, path, context) if diff else _single(report, node, path, context)
    given: dict[str, float | int] = {}
    ok = drives is not None
    for key, lo, hi in (("gear_ratio", 1e-6, 1e6), ("wheel_radius", 1e-4, 100.0), ("track_width", 1e-3, 100.0),
                        ("max_wheel_speed", 1e-6, 1e6), ("max_speed", 1e-6, 1e6)):
        if key in (DIFF_KEYS if diff else SINGLE_KEYS):
            value = _positive(report, node, key, path, lo, hi)
            ok = ok and value is not False
            if isinstance(value, float):
                given[key] = value
    cpr = get_int(report, node, "encoder_cpr", path, 1, 1 << 24)
    mode = get_int(report, node, "mode", path, 0, 127)
    if mode is not None and mode not in MODES:
        report.error(value_of(report, node, "mode", path) or node, join(path, "mode"),
                     f"mode {mode} is not a velocity mode", "3 (profile velocity) or 9 (cyclic synchronous velocity)")
        ok = False
    command = get_str(report, node, "command", path) if diff else None
    if command is not None and command not in COMMANDS:
        report.error(value_of(report, node, "command", path) or node, join(path, "command"),
                     f"command '{command}' is not one of {', '.join(COMMANDS)}", did_you_mean(command, COMMANDS))
        ok = False
    timing = _timing(report, node, path)
    joints = _joints(report, node, path) if diff else DEFAULT_JOINTS
    prefix = _prefix(report, node, path, "wheel" if diff else name)
    polled, sdo = _sdo(report, node, path, drives or {}, diff)
    deadman = get_duration(report, node, "deadman", path) or DEFAULT_DEADMAN
    poll = get_duration(report, node, "poll", path) or DEFAULT_POLL
    stale = get_duration(report, node, "stale_after", path) or DEFAULT_STALE
    if not ok or bus is None or drives is None or prefix is None or timing is None or sdo is None or joints is None:
        return None
    _deadman_warning(report, node, path, deadman)
    bus_model = context.buses.get(bus)
    if mode == 9 and isinstance(bus_model, CanopenBus) and bus_model.sync is None:
        report.warn(value_of(report, node, "mode", path) or node, join(path, "mode"),
                    f"mode 9 (cyclic synchronous velocity) on bus '{bus}', which has no sync: a cyclic synchronous "
                    "mode expects a SYNC every cycle (many drives take no new target, or fault, without one)",
                    f"give buses.{bus} a sync period, e.g. sync: 10ms, or use mode 3")
    shape = Shape(profile, prefix, tuple(drives), command or "twist",
                  _float(given.get("max_wheel_speed" if diff else "max_speed")), deadman, stale, polled, joints)
    _register(context, node, path, shape)
    given.update(timing)
    if cpr is not None:
        given["encoder_cpr"] = cpr
    if mode is not None:
        given["mode"] = mode
    settings = _settings(profile, tuple(drives.values()), command or "twist", sdo, given)
    return Device(name, bus, 0, poll, segments(shape), protocol=DeviceProtocol(profile, settings))


def _settings(profile: str, drives: tuple[NodeSpec, ...], command: str, sdo: tuple[SdoPoll, ...],
              given: dict[str, float | int]) -> DriveSettings:
    """The driver's settings: what the map gave, the defaults for the rest."""
    d = DriveSettings(profile, drives)

    def number(key: str, default: float) -> float:
        return float(given.get(key, default))

    return DriveSettings(
        profile, drives, gear_ratio=number("gear_ratio", d.gear_ratio), encoder_cpr=int(given.get("encoder_cpr",
        d.encoder_cpr)), mode=int(given.get("mode", d.mode)), wheel_radius=number("wheel_radius", d.wheel_radius),
        track_width=number("track_width", d.track_width), command=command,
        max_wheel_speed=_float(given.get("max_wheel_speed")), max_speed=_float(given.get("max_speed")),
        heartbeat=number("heartbeat", d.heartbeat), heartbeat_timeout=number("heartbeat_timeout", d.heartbeat_timeout),
        consumer_timeout=number("consumer_timeout", d.consumer_timeout),
        event_timer=number("event_timer", d.event_timer), inhibit=number("inhibit", d.inhibit),
        boot_timeout=number("boot_timeout", d.boot_timeout), sdo=sdo, given=frozenset(given),
    )


def _deadman_warning(report: Report, node: MapNode, path: str, deadman: float) -> None:
    """As for any command segment: an unmodified robin_bridge never advances the writer sequence."""
    at = value_of(report, node, "deadman", path) or node
    report.warn(at, join(path, "deadman"), f"the motion command's deadman ({deadman:g} s) arms only once the "
                f"writer advances the writer sequence; {UNGUARDED}", WRITERS)


def _float(value: float | int | None) -> float | None:
    return None if value is None else float(value)


def _positive(report: Report, node: MapNode, key: str, path: str, lo: float, hi: float) -> float | bool | None:
    """The key's number within lo..hi as a float; None when absent; False when wrong (recorded)."""
    at = value_of(report, node, key, path)
    if at is None:
        return None
    number = get_number(report, node, key, path)
    if number is None:
        return False
    if not lo <= number <= hi:
        report.error(at, join(path, key), f"{key} {number} is out of range {lo:g}..{hi:g}")
        return False
    return float(number)


def _timing(report: Report, node: MapNode, path: str) -> dict[str, float] | None:
    out: dict[str, float] = {}
    ok = True
    limits = {"heartbeat": (0.001, 65.535), "consumer_timeout": (0.001, 65.535), "heartbeat_timeout": (0.001, 60.0),
              "event_timer": (0.001, 65.535), "inhibit": (0.0, 6.5535), "boot_timeout": (0.01, 60.0)}
    for key, (lo, hi) in limits.items():
        at = value_of(report, node, key, path)
        value = get_duration(report, node, key, path)
        if at is None:
            continue
        if value is None:
            ok = False
        elif not lo <= value <= hi:
            report.error(at, join(path, key), f"{key} {value:g} s is out of range {lo:g}..{hi:g} s",
                         "CANopen times are 16-bit counts of ms (inhibit: of 100 us)")
            ok = False
        else:
            out[key] = value
    beat, loss = out.get("heartbeat", 0.1), out.get("heartbeat_timeout")
    if loss is not None and loss <= beat:
        report.error(value_of(report, node, "heartbeat_timeout", path) or node, join(path, "heartbeat_timeout"),
                     f"heartbeat_timeout {loss:g} s must be longer than the drives' heartbeat {beat:g} s")
        ok = False
    return out if ok else None


def _joints(report: Report, node: MapNode, path: str) -> tuple[str, str] | None:
    """`joints: {left: NAME, right: NAME}`: the names JointState carries (each defaults on its own)."""
    if value_of(report, node, "joints", path) is None:
        return DEFAULT_JOINTS
    mapping = get_map(report, node, "joints", path)
    if mapping is None:
        return None
    where = join(path, "joints")
    check_keys(report, mapping, where, ROLES)
    out: list[str] = []
    ok = True
    for role, default in zip(ROLES, DEFAULT_JOINTS, strict=True):
        at = value_of(report, mapping, role, where)
        value = get_str(report, mapping, role, where)
        if at is not None and value is None:
            ok = False  # not text: recorded by get_str
            continue
        joint = default if value is None else value
        if at is not None and not (0 < len(joint) <= JOINT_NAME_LENGTH and joint.isascii() and joint.isprintable()):
            report.error(at, join(where, role), f"joint name {joint!r} must be 1..{JOINT_NAME_LENGTH} printable ASCII "
                         "characters", "the name of the joint in the robot description (URDF), e.g. left_wheel_joint")
            ok = False
        out.append(joint)
    if ok and out[0] == out[1]:
        report.error(value_of(report, mapping, "right", where) or mapping, join(where, "right"),
                     f"both wheels are named '{out[0]}': JointState needs one name per joint")
        ok = False
    return (out[0], out[1]) if ok else None


def _prefix(report: Report, node: MapNode, path: str, default: str) -> str | None:
    prefix = get_str(report, node, "prefix", path)
    at = value_of(report, node, "prefix", path)
    if prefix is not None and isinstance(at, ScalarNode) and not check_name(report, at, join(path, "prefix"),
                                                                           "segment"):
        return None
    return prefix or default


def _register(context: Context, node: MapNode, path: str, shape: Shape) -> None:
    """Every generated segment name joins the cross-device duplicate check, located at `profile:`."""
    entry = node.entry("prefix") or node.entry("profile")
    at = entry.value if entry is not None else node
    for segment in names(shape):
        key = ScalarNode(at.line, at.column, segment, segment, at.file)
        context.sites.segments.append((key, join(path, segment)))


# -- drives and their EDS files -----------------------------------------------------------------------------------


def _drives(report: Report, node: MapNode, path: str, context: Context) -> dict[str, NodeSpec] | None:
    mapping = get_map(report, node, "drives", path, required=True)
    if mapping is None:
        return None
    dpath = join(path, "drives")
    check_keys(report, mapping, dpath, ROLES)
    drives: dict[str, NodeSpec] = {}
    specs: dict[str, MapNode] = {}
    ok = True
    for role in ROLES:
        entry = mapping.entry(role)
        if entry is None:
            report.error(mapping, dpath, f"missing required key '{role}'",
                         "a differential drive has a left and a right drive")
            ok = False
            continue
        spec = as_map(report, entry.value, join(dpath, role))
        parsed = _drive(report, role, spec, join(dpath, role), context) if spec is not None else None
        ok = ok and parsed is not None
        if parsed is not None and spec is not None:
            drives[role], specs[role] = parsed, spec
    if ok and drives["left"].node == drives["right"].node:
        at = value_of(report, specs["right"], "node", dpath) or specs["right"]
        report.error(at, join(dpath, "right.node"), f"node {drives['right'].node} is also the left drive's",
                     "every CANopen node has its own id")
        ok = False
    return drives if ok else None


def _single(report: Report, node: MapNode, path: str, context: Context) -> dict[str, NodeSpec] | None:
    parsed = _drive(report, "drive", node, path, context, keys=False)
    return None if parsed is None else {"drive": parsed}


def _drive(report: Report, role: str, spec: MapNode, path: str, context: Context, keys: bool = True
           ) -> NodeSpec | None:
    if keys:
        check_keys(report, spec, path, DRIVE_KEYS)
    node_id = get_int(report, spec, "node", path, 1, 127, required=True)
    invert = get_bool(report, spec, "invert", path)
    eds = _eds(report, spec, path, context)
    if node_id is None or eds is False:
        return None
    return NodeSpec(role, node_id, Path(eds) if isinstance(eds, str) else None, bool(invert))


def _eds(report: Report, spec: MapNode, path: str, context: Context) -> str | bool | None:
    """The EDS file's resolved path (None: the shipped generic servo EDS), checked; False when wrong."""
    text = get_str(report, spec, "eds", path)
    at = value_of(report, spec, "eds", path)
    if text is None or at is None:
        return False if at is not None else None
    file = (context.base / text).resolve()
    where = join(path, "eds")
    if not file.is_file():
        report.error(at, where, f"EDS file '{text}' not found", "paths are relative to the map's directory")
        return False
    od = _load(report, at, where, file)
    if od is None:
        return False
    missing = [index for index in REQUIRED_OBJECTS if index not in od]
    for index in missing:
        report.error(at, where, f"EDS file '{text}' has no object 0x{index:04X} ({REQUIRED_OBJECTS[index]})",
                     "the CiA 402 driver writes or maps it")
    bad = _unmappable(od) if not missing else []
    for index, data_type in bad:
        report.error(at, where, f"EDS file '{text}': 0x{index:04X} has data type 0x{data_type:02X}, which cannot "
                     "be mapped into a PDO")
    return False if missing or bad else str(file)


def _load(report: Report, at: Node, where: str, file: Path) -> Any:
    import canopen  # only maps with CANopen devices need it

    try:
        return canopen.import_od(str(file))
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        report.error(at, where, f"cannot read EDS file '{file.name}': {type(exc).__name__}: {first}")
        return None


def _unmappable(od: Any) -> list[tuple[int, int]]:
    from gatewayd.codecs.pdo import DATA_TYPES

    out = []
    for index in MAPPED:
        data_type = getattr(od[index], "data_type", None)
        if data_type not in DATA_TYPES:
            out.append((index, data_type or 0))
    return out


# -- SDO-polled fields --------------------------------------------------------------------------------------------


def _sdo(report: Report, node: MapNode, path: str, drives: dict[str, NodeSpec], diff: bool
         ) -> tuple[tuple[Polled, ...], tuple[SdoPoll, ...] | None]:
    mapping = get_map(report, node, "sdo", path)
    if mapping is None:
        return (), (() if value_of(report, node, "sdo", path) is None else None)
    spath = join(path, "sdo")
    polled: list[Polled] = []
    polls: list[SdoPoll] = []
    ok = True
    for entry in mapping.entries:
        sub = join(spath, entry.name)
        spec = as_map(report, entry.value, sub)
        if not check_name(report, entry.key, sub, "field") or spec is None:
            ok = False
            continue
        check_keys(report, spec, sub, SDO_KEYS)
        role = get_str(report, spec, "drive", sub, required=diff) or ("drive" if not diff else None)
        if role is not None and diff and role not in ROLES:
            report.error(value_of(report, spec, "drive", sub) or spec, join(sub, "drive"),
                         f"drive '{role}' is not one of {', '.join(ROLES)}", did_you_mean(role, ROLES))
            role = None
        index = get_int(report, spec, "index", sub, 0x1000, 0xFFFF, required=True)
        subindex = get_int(report, spec, "subindex", sub, 0, 255)
        prim = get_choice(report, spec, "type", sub, Prim) or Prim.LREAL
        scale = get_number(report, spec, "scale", sub)
        unit = get_str(report, spec, "unit", sub)
        if role is None or index is None:
            ok = False
            continue
        polled.append(Polled(entry.name, prim, unit))
        polls.append(SdoPoll(entry.name, role, index, subindex or 0, 1.0 if scale is None else float(scale)))
    return tuple(polled), (tuple(polls) if ok else None)


# -- writing a drive device back (`gatewayctl validate --expand`) -----------------------------------------------

def render_device(device: Device) -> dict[str, Any]:
    """A diff_drive or cia402_drive device as map YAML that parses back to an equal Device."""
    settings = DriveSettings.of(device)
    diff = settings.kind == "diff_drive"
    command, _, state = device.segments
    out: dict[str, Any] = {"bus": device.bus, "profile": settings.kind}
    if diff:
        out["drives"] = {spec.role: _drive_yaml(spec) for spec in settings.drives}
    else:
        out.update(_drive_yaml(settings.drives[0]))
    for key in (*NUMBERS, *TIMING, "encoder_cpr", "mode"):
        if key in settings.given:
            value = getattr(settings, key)
            out[key] = format_duration(float(value)) if key in TIMING else value
    if diff:
        out["command"] = settings.command
        joints = {role: state.field(f"{role}_joint").constant for role in ROLES}
        if tuple(joints.values()) != DEFAULT_JOINTS:
            out["joints"] = joints
    out["prefix"] = command.name.removesuffix("_cmd")
    out["deadman"] = format_duration(command.deadman or DEFAULT_DEADMAN)
    out["poll"] = format_duration(device.poll)
    out["stale_after"] = format_duration(state.stale_after or DEFAULT_STALE)
    if settings.sdo:
        out["sdo"] = {poll.name: _sdo_yaml(poll, state, diff) for poll in settings.sdo}
    return out


def _drive_yaml(spec: NodeSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"node": spec.node}
    if spec.invert:
        out["invert"] = True
    if spec.eds is not None:
        out["eds"] = str(spec.eds)
    return out


def _sdo_yaml(poll: SdoPoll, state: Segment, diff: bool) -> dict[str, Any]:
    field = state.field(poll.name)
    out: dict[str, Any] = {"index": poll.index, "subindex": poll.subindex, "scale": poll.scale}
    if diff:
        out["drive"] = poll.role
    if isinstance(field.type, Scalar):
        out["type"] = field.type.prim.value
    if field.unit is not None:
        out["unit"] = field.unit
    return out
