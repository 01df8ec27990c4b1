"""The DBC protocol: devices on `kind: can` buses, a DBC file, and segments made of its messages (one field per
signal); its settings (`DbcSettings`: the file and its compiled messages), its keys and its `--expand` form.

    charger:
      bus: can1
      dbc: can/charger.dbc                     # relative to the map's directory
      segments:
        charger_state: {direction: to_ros, messages: [ChargerStatus], stale_after: 1s}
        charger_cmd:   {direction: to_device, messages: [ChargerControl], cycle: 100ms}

The DBC is loaded with cantools here, once (the driver takes the messages compiled here), so a missing file, a
syntax error or an unknown message name is a located map error. Each signal becomes a field named after it, of a C
type chosen from its length, sign and scaling (`signal_prim`), with the DBC's unit and min/max; its point is
`Message.Signal`, and the driver applies the DBC's scale and offset. `signals:` overrides a signal's field name,
type, safe value or range rule. A command field's safe value defaults to the DBC's `GenSigStartValue` where the DBC
gives one; a segment's `cycle` to the DBC's `GenMsgCycleTime`; a state segment's `stale_after` to three cycle times.

Above the 400-line budget on purpose: the device, its segments, the overrides and the signal typing are one
section of the map and are read together; the signal typing (bottom) is pure and could move out first.
Every key is documented in docs/devices/can_dbc.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gatewayd.codecs.dbc import MessageCodec, compile_message
from gatewayd.config.devices import parse_settings
from gatewayd.config.durations import duration
from gatewayd.config.names import IDENTIFIER, check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    describe,
    get_choice,
    get_duration,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.rosmap import parse_ros
from gatewayd.config.structs import get_type
from gatewayd.config.values import safe_value
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode, SeqNode
from gatewayd.errors import GatewayError
from gatewayd.hints import did_you_mean
from gatewayd.model import (
    C_KEYWORDS,
    Device,
    DeviceProtocol,
    Direction,
    Field,
    OnRange,
    Point,
    Prim,
    Scalar,
    Segment,
    Value,
    type_name,
)

if TYPE_CHECKING:
    from gatewayd.config.protocol_devices import Context

DEVICE_KEYS = ("bus", "dbc", "poll", "segments")
SEGMENT_KEYS = ("direction", "messages", "stale_after", "cycle", "deadman", "signals", "ros")
ONLY_TO_ROS = {"stale_after": "'stale_after' ages received messages, so it applies to to_ros segments only"}
ONLY_TO_DEVICE = {
    "cycle": "'cycle' is how often gatewayd sends a command frame, so it applies to to_device segments only",
    "deadman": "'deadman' guards commands, so it applies to to_device segments only",
}
SIGNAL_KEYS = ("name", "type", "safe", "on_range")
SIGNAL_ONLY_TO_DEVICE = {
    "safe": "'safe' is sent to the device when commands stop, so it applies to to_device segments only",
    "on_range": "'on_range' says what an out-of-range command does, so it applies to to_device segments only",
}
_INTS = (Prim.USINT, Prim.SINT, Prim.UINT, Prim.INT, Prim.UDINT, Prim.DINT, Prim.ULINT, Prim.LINT)
_NUMERIC = frozenset((*_INTS, Prim.BOOL, Prim.REAL, Prim.LREAL, Prim.BYTE))
MIN_CYCLE = 0.001


@dataclass(frozen=True, slots=True)
class DbcSettings:
    """A DBC device's file (absolute) and every message of it, compiled once when the map is read. Two devices
    with the same file are equal (the compiled messages follow from it)."""

    path: str
    messages: Mapping[str, MessageCodec] = field(default_factory=dict, compare=False, repr=False)


def load_codecs(path: str) -> dict[str, MessageCodec]:
    """Every message of a DBC file, compiled (for the simulators); GatewayError if it cannot be loaded."""
    # cantools here, not at module import: only maps with raw-CAN devices pay for it
    from cantools.database import load_file
    from cantools.database.can import Database
    from cantools.database.errors import Error

    try:
        db = load_file(path, database_format="dbc", strict=True)
    except (OSError, Error) as exc:
        raise GatewayError(f"cannot load DBC file {path}: {exc}") from exc
    if not isinstance(db, Database):  # pragma: no cover - database_format="dbc" loads a CAN database
        raise GatewayError(f"{path} is not a CAN database")
    return {m.name: compile_message(m) for m in db.messages}


def parse_dbc_device(report: Report, name: str, node: MapNode, path: str, kind: str, context: Context
                     ) -> Device | None:
    """The Device of a map entry on a `kind: can` bus, or None when it is wrong (every mistake recorded)."""
    check_keys(report, node, path, DEVICE_KEYS)
    settings = parse_settings(report, node, path, context.bus_kinds)
    loaded = _load_dbc(report, node, path, context.base)
    segments_node = get_map(report, node, "segments", path, required=True)
    if segments_node is None or loaded is None:
        return None
    dbc_path, db = loaded
    segments = _segments(report, segments_node, join(path, "segments"), db, context)
    if segments is None or settings.bus is None:
        return None
    poll = settings.poll
    if value_of(report, node, "poll", path) is None:  # commands are looked at every poll: as often as sent
        poll = min([poll, *(s.cycle for s in segments if s.cycle is not None)])
    codecs = {m.name: compile_message(m) for m in db.messages}
    protocol = DeviceProtocol("dbc", DbcSettings(str(dbc_path), codecs))
    return Device(name, settings.bus, 0, poll, segments, protocol=protocol)


# ---------------------------------------------------------------------------------------------------------------
# the DBC file


def _load_dbc(report: Report, node: MapNode, path: str, base: Path) -> tuple[Path, Any] | None:
    """(absolute path, cantools Database), or None with the reason at the `dbc:` value."""
    text = get_str(report, node, "dbc", path, required=True)
    at = value_of(report, node, "dbc", path)
    if text is None or at is None:
        return None
    where = join(path, "dbc")
    file = (base / text).resolve()
    # here, not at module import: only maps with raw-CAN devices pay for cantools
    from cantools.database import load_file
    from cantools.database.can import Database
    from cantools.database.errors import UnsupportedDatabaseFormatError

    try:
        db = load_file(str(file), database_format="dbc", strict=True)
    except OSError as exc:
        report.error(at, where, f"cannot read DBC file '{text}': {exc.strerror or exc}",
                     "paths in the map are relative to the map's own directory")
        return None
    except UnsupportedDatabaseFormatError as exc:
        report.error(at, where, f"DBC file '{text}' is not valid: {_parse_error(exc)}")
        return None
    if not isinstance(db, Database):  # pragma: no cover - database_format="dbc" loads a CAN database
        report.error(at, where, f"DBC file '{text}' is not a CAN database")
        return None
    if not db.messages:
        report.error(at, where, f"DBC file '{text}' defines no messages")
        return None
    return file, db


def _parse_error(exc: Exception) -> str:
    """cantools' complaint without its `DBC: "..."` wrapping: the syntax error's line and column, or what is
    inconsistent (overlapping signals, a signal beyond its message)."""
    cause = exc.__cause__
    line, column = getattr(cause, "line", None), getattr(cause, "column", None)
    if line is not None and column is not None:
        return f"invalid syntax at line {line}, column {column}"
    return str(cause) if cause is not None else str(exc)


# ---------------------------------------------------------------------------------------------------------------
# segments


def _segments(
    report: Report, node: MapNode, path: str, db: Any, context: Context
) -> tuple[Segment, ...] | None:
    if not node.entries:
        report.error(node, path, "a device needs at least one segment")
        return None
    segments: list[Segment] = []
    ok = True
    sent: dict[str, str] = {}  # message sent by a to_device segment -> that segment's name
    for entry in node.entries:
        sub = join(path, entry.name)
        named = check_name(report, entry.key, sub, "segment")
        if named:
            context.sites.segments.append((entry.key, sub))
        segment = _segment(report, entry.name, entry.value, sub, db, sent)
        ok = ok and named and segment is not None
        if segment is not None:
            segments.append(segment)
    return tuple(segments) if ok and segments else None


def _segment(report: Report, name: str, node: Node, path: str, db: Any, sent: dict[str, str]) -> Segment | None:
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    direction = get_choice(report, mapping, "direction", path, Direction, required=True)
    elsewhere = {Direction.TO_ROS: ONLY_TO_DEVICE, Direction.TO_DEVICE: ONLY_TO_ROS, None: {}}[direction]
    check_keys(report, mapping, path, [k for k in SEGMENT_KEYS if k not in elsewhere], elsewhere)
    messages, ok = _messages(report, mapping, path, db, direction)
    if not messages or direction is None:
        return None
    if direction is Direction.TO_DEVICE:
        ok = _send_once(report, messages, name, sent, path) and ok
    overrides = _overrides(report, mapping, path, messages, direction)
    fields = _fields(report, messages, path, direction, overrides)
    ros = parse_ros(report, mapping, path, fields)
    cycles = [m.cycle_time / 1000 for _, m in messages if m.cycle_time]
    if direction is Direction.TO_ROS:
        stale_after = get_duration(report, mapping, "stale_after", path)
        if stale_after is None and len(cycles) == len(messages):
            stale_after = 3 * max(cycles)
        if fields is None or not ok:
            return None
        return Segment(name, direction, fields, stale_after=stale_after, ros=ros)
    cycle = _cycle(report, mapping, path, cycles)
    deadman = get_duration(report, mapping, "deadman", path)
    if fields is None or not ok or cycle is False:
        return None
    return Segment(name, direction, fields, deadman=deadman, ros=ros, cycle=cycle)


def _cycle(report: Report, mapping: MapNode, path: str, cycles: list[float]) -> float | bool | None:
    """The send period: `cycle:`, else the DBC's shortest GenMsgCycleTime, else None (sent when commanded);
    False when it is wrong (recorded)."""
    cycle = get_duration(report, mapping, "cycle", path)
    cycle_node = value_of(report, mapping, "cycle", path)
    if cycle is not None and cycle < MIN_CYCLE and cycle_node is not None:
        report.error(cycle_node, join(path, "cycle"), f"cycle {cycle * 1000:g}ms is below 1ms",
                     "a CAN bus carries at most about 7,400 frames a second in all")
        return False
    if cycle is None and cycles:
        return min(cycles)
    return cycle


Messages = list[tuple[Node, Any]]  # (the name's node in `messages:`, the cantools Message)


def _messages(
    report: Report, mapping: MapNode, path: str, db: Any, direction: Direction | None
) -> tuple[Messages, bool]:
    """The listed messages the DBC has (each once; multiplexed ones only received), and whether all were."""
    node = value_of(report, mapping, "messages", path, required=True)
    if node is None:
        return [], False
    where = join(path, "messages")
    if not isinstance(node, SeqNode) or not node.items:
        got = "an empty list" if isinstance(node, SeqNode) else describe(node)
        report.error(node, where, f"expected a list of DBC message names, got {got}")
        return [], False
    known = {m.name: m for m in db.messages}
    found: Messages = []
    ok = True
    for i, item in enumerate(node.items):
        text = item.value if isinstance(item, ScalarNode) else None
        if not isinstance(text, str) or text not in known:
            shown = f"'{text}'" if isinstance(text, str) else describe(item)
            hint = did_you_mean(text, known) if isinstance(text, str) else None
            report.error(item, f"{where}[{i}]", f"unknown DBC message {shown}",
                         hint or f"the DBC has {_names(known)}")
            ok = False
            continue
        message = known[text]
        if any(m is message for _, m in found):
            report.error(item, f"{where}[{i}]", f"message '{text}' is listed twice")
            ok = False
        elif direction is Direction.TO_DEVICE and message.is_multiplexed():
            report.error(item, f"{where}[{i}]", f"message '{text}' is multiplexed; gatewayd does not send those",
                         "receive it in a to_ros segment")
            ok = False
        else:
            found.append((item, message))
    return found, ok


def _names(known: Mapping[str, Any]) -> str:
    names = sorted(known)
    return ", ".join(names) if len(names) <= 8 else ", ".join(names[:8]) + f", ... ({len(names)} messages)"


def _send_once(report: Report, messages: Messages, segment: str, sent: dict[str, str], path: str) -> bool:
    """A message is sent by one to_device segment only: two would fight over its frame."""
    ok = True
    for item, message in messages:
        other = sent.setdefault(message.name, segment)
        if other != segment:
            report.error(item, join(path, "messages"), f"message '{message.name}' is already sent by segment "
                         f"'{other}'", "each command frame has one source")
            ok = False
    return ok


# ---------------------------------------------------------------------------------------------------------------
# per-signal overrides


@dataclass(frozen=True, slots=True)
class Override:
    """What `signals: {NAME: {...}}` changes for one signal; `at` is its key in the map."""

    at: ScalarNode
    path: str
    name: str | None
    type_node: MapNode | None
    safe: Node | None
    on_range: OnRange | None


def _overrides(
    report: Report, mapping: MapNode, path: str, messages: Messages, direction: Direction
) -> dict[str, Override]:
    """Overrides by point key (`Message.Signal`); a bare `Signal` names it in whichever listed message has it."""
    node = get_map(report, mapping, "signals", path)
    if node is None:
        return {}
    spath = join(path, "signals")
    by_key: dict[str, str] = {}
    bare: dict[str, list[str]] = {}
    for _, message in messages:
        for signal in message.signals:
            key = f"{message.name}.{signal.name}"
            by_key[key] = key
            bare.setdefault(signal.name, []).append(key)
    found: dict[str, Override] = {}
    for entry in node.entries:
        sub = join(spath, entry.name)
        found_key = by_key.get(entry.name)
        if found_key is None and len(bare.get(entry.name, ())) == 1:
            found_key = bare[entry.name][0]
        if found_key is None:
            if len(bare.get(entry.name, ())) > 1:
                report.error(entry.key, sub, f"signal '{entry.name}' is in several of the listed messages",
                             f"name one: {', '.join(bare[entry.name])}")
            else:
                report.error(entry.key, sub, f"no signal '{entry.name}' in the listed messages",
                             did_you_mean(entry.name, [*bare, *by_key]))
            continue
        override = _override(report, entry.key, entry.value, sub, direction)
        if override is not None:
            found[found_key] = override
    return found


def _override(report: Report, key: ScalarNode, node: Node, path: str, direction: Direction) -> Override | None:
    mapping = as_map(report, node, path)
    if mapping is None:
        return None
    elsewhere = SIGNAL_ONLY_TO_DEVICE if direction is Direction.TO_ROS else {}
    check_keys(report, mapping, path, [k for k in SIGNAL_KEYS if k not in elsewhere], elsewhere)
    name: str | None = get_str(report, mapping, "name", path)
    name_node = value_of(report, mapping, "name", path)
    if name is not None and isinstance(name_node, ScalarNode) and not check_name(report, name_node,
                                                                                 join(path, "name"), "field"):
        name = None
    on_range = None if direction is Direction.TO_ROS else get_choice(report, mapping, "on_range", path, OnRange)
    safe = None if direction is Direction.TO_ROS else value_of(report, mapping, "safe", path)
    typed = mapping if mapping.entry("type") is not None else None
    return Override(key, path, name, typed, safe, on_range)


# ---------------------------------------------------------------------------------------------------------------
# fields


def _fields(
    report: Report, messages: Messages, path: str, direction: Direction, overrides: Mapping[str, Override]
) -> tuple[Field, ...] | None:
    fields: list[Field] = []
    seen: dict[str, str] = {}
    ok = True
    for item, message in messages:
        for signal in message.signals:
            key = f"{message.name}.{signal.name}"
            override = overrides.get(key)
            field = _field(report, message, signal, direction, override)
            if field is None:
                ok = False
                continue
            at: Node = override.at if override is not None else item
            where = override.path if override is not None else join(path, "messages")
            if override is None or override.name is None:
                ok = _field_name_ok(report, field.name, key, at, where) and ok
            if field.name in seen:
                report.error(at, where, f"signal {key} would be field '{field.name}', as {seen[field.name]} is",
                             f"rename one under signals: {{{signal.name}: {{name: ...}}}}")
                ok = False
            seen[field.name] = key
            fields.append(field)
    return tuple(fields) if ok else None


def _field_name_ok(report: Report, name: str, key: str, at: Node, where: str) -> bool:
    if IDENTIFIER.fullmatch(name) is None or name in C_KEYWORDS:
        report.error(at, where, f"signal {key} cannot be a field named '{name}' (a C or C++ keyword, or too long)",
                     f"rename it under signals: {{{key.split('.', 1)[1]}: {{name: ...}}}}")
        return False
    return True


def _field(
    report: Report, message: Any, signal: Any, direction: Direction, override: Override | None
) -> Field | None:
    key = f"{message.name}.{signal.name}"
    prim = signal_prim(signal)
    if override is not None and override.type_node is not None:
        chosen = _override_type(report, override, signal, prim)
        if chosen is None:
            return None
        prim = chosen
    lo, hi = signal_bounds(signal)
    if prim is Prim.REAL:
        lo, hi = _within_real(lo), _within_real(hi)
    safe: Value | None = None
    if direction is Direction.TO_DEVICE:
        safe = _initial(signal, prim, lo, hi)
        if override is not None and override.safe is not None:
            scaling = (Fraction(1), Fraction(0), _frac(lo), _frac(hi))
            safe = safe_value(report, override.safe, join(override.path, "safe"), Scalar(prim), None, scaling)
            if safe is None:
                return None
    on_range = override.on_range if override is not None and override.on_range is not None else OnRange.CLAMP
    name = override.name if override is not None and override.name is not None else signal.name
    return Field(name=name, type=Scalar(prim), unit=signal.unit or None, minimum=lo, maximum=hi,
                 on_range=on_range, safe=safe, point=Point(key))


def _override_type(report: Report, override: Override, signal: Any, default: Prim) -> Prim | None:
    """The `type:` of an override: a numeric scalar able to hold every value the signal can take."""
    assert override.type_node is not None
    ctype = get_type(report, override.type_node, override.path, {})
    at = value_of(report, override.type_node, "type", override.path) or override.at
    where = join(override.path, "type")
    if ctype is None:
        return None
    if not isinstance(ctype, Scalar) or ctype.prim not in _NUMERIC:
        report.error(at, where, f"a signal's field must be a number or BOOL, not {type_name(ctype)}")
        return None
    prim = ctype.prim
    if prim.is_float:
        return prim
    raw_lo, raw_hi = _physical_range(signal)
    if not _integral(signal):
        report.error(at, where, f"signal {signal.name} has scale {signal.scale:g} and offset {signal.offset:g}, "
                     f"so its values are not integers; {prim.value} cannot hold them",
                     f"use REAL or LREAL; the default here is {default.value}")
        return None
    lo, hi = prim.int_range
    if raw_lo < lo or raw_hi > hi:
        report.error(at, where, f"signal {signal.name} ranges {_show(raw_lo)}..{_show(raw_hi)}, beyond "
                     f"{prim.value}'s {lo}..{hi}", f"the default here is {default.value}")
        return None
    return prim


# ---------------------------------------------------------------------------------------------------------------
# C types and ranges from a signal (pure)


def _integral(signal: Any) -> bool:
    return not signal.is_float and float(signal.scale).is_integer() and float(signal.offset).is_integer()


def _raw_range(signal: Any) -> tuple[int, int]:
    bits = int(signal.length)
    if signal.is_signed:
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


def _physical_range(signal: Any) -> tuple[Fraction, Fraction]:
    """Every value the signal's raw bits can carry, scaled (exact): raw * scale + offset at both ends."""
    raw_lo, raw_hi = _raw_range(signal)
    scale, offset = Fraction(signal.scale), Fraction(signal.offset)
    ends = sorted((raw_lo * scale + offset, raw_hi * scale + offset))
    return ends[0], ends[1]


def signal_prim(signal: Any) -> Prim:
    """The C type of a signal's field: REAL/LREAL for float signals and fractional scaling (LREAL above 24
    raw bits, which float's mantissa cannot carry), BOOL for a plain single bit, else the smallest integer
    type holding every scaled value (LREAL if none does)."""
    if signal.is_float:
        return Prim.REAL if signal.length <= 32 and signal.scale == 1 and signal.offset == 0 else Prim.LREAL
    if not _integral(signal):
        return Prim.REAL if signal.length <= 24 else Prim.LREAL
    if signal.length == 1 and not signal.is_signed and signal.scale == 1 and signal.offset == 0:
        return Prim.BOOL
    lo, hi = _physical_range(signal)
    for prim in _INTS:
        low, high = prim.int_range
        if low <= lo and hi <= high:
            return prim
    return Prim.LREAL


def signal_bounds(signal: Any) -> tuple[float | None, float | None]:
    """(min, max) of a signal's values: the DBC's range (`[0|0]` means none) within what its bits can carry."""
    lo: Fraction | None
    hi: Fraction | None
    if signal.is_float:
        lo = hi = None
    else:
        lo, hi = _physical_range(signal)
    dbc_lo, dbc_hi = signal.minimum, signal.maximum
    if dbc_lo is not None and dbc_hi is not None and dbc_lo == 0 and dbc_hi == 0:
        dbc_lo = dbc_hi = None
    if dbc_lo is not None:
        lo = Fraction(dbc_lo) if lo is None else max(lo, Fraction(dbc_lo))
    if dbc_hi is not None:
        hi = Fraction(dbc_hi) if hi is None else min(hi, Fraction(dbc_hi))
    return (None if lo is None else float(lo)), (None if hi is None else float(hi))


def _within_real(x: float | None) -> float | None:
    """A bound a REAL field can state (a 64-bit signal's extremes are beyond float's range: no bound)."""
    return None if x is None or abs(x) > 3.4028234663852886e38 else x


def _frac(x: float | None) -> Fraction | None:
    return None if x is None else Fraction(x)


def _show(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{float(x):g}"


def _initial(signal: Any, prim: Prim, lo: float | None, hi: float | None) -> Value | None:
    """The DBC's start value (GenSigStartValue, raw) as the field's safe value; None without one or when it
    lies outside the field's range."""
    raw = signal.raw_initial
    if raw is None:
        return None
    value = Fraction(raw) * Fraction(signal.scale) + Fraction(signal.offset)
    if (lo is not None and value < Fraction(lo)) or (hi is not None and value > Fraction(hi)):
        return None
    if prim is Prim.BOOL:
        return value != 0
    if prim.is_float:
        return float(value)
    return int(value) if value.denominator == 1 else None



# ---------------------------------------------------------------------------------------------------------------
# back to map text (gatewayctl validate --expand)


def render_device(device: Device) -> dict[str, Any]:
    """A DBC device as map keys that parse back to an equal Device: every field as an explicit override (its
    name, type, and for commands its safe value and range rule), the DBC by its absolute path."""
    assert device.protocol is not None and isinstance(device.protocol.settings, DbcSettings)
    out: dict[str, Any] = {"bus": device.bus, "dbc": device.protocol.settings.path, "poll": duration(device.poll)}
    segments: dict[str, Any] = {}
    for segment in device.segments:
        entry: dict[str, Any] = {"direction": segment.direction.value,
                                 "messages": list(dict.fromkeys(_message_of(f) for f in segment.fields))}
        for key, seconds in (("stale_after", segment.stale_after), ("cycle", segment.cycle),
                             ("deadman", segment.deadman)):
            if seconds is not None:
                entry[key] = duration(seconds)
        entry["signals"] = {f.point.key: _render_field(f, segment.direction) for f in segment.fields if f.point}
        segments[segment.name] = entry
    out["segments"] = segments
    return out


def _message_of(field: Field) -> str:
    assert field.point is not None
    return field.point.key.split(".", 1)[0]


def _render_field(field: Field, direction: Direction) -> dict[str, Any]:
    out: dict[str, Any] = {"name": field.name, "type": type_name(field.type)}
    if direction is Direction.TO_DEVICE:
        if field.safe is not None:
            out["safe"] = field.safe
        if field.on_range is not OnRange.CLAMP:
            out["on_range"] = field.on_range.value
    return out
