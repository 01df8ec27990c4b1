"""Segment values ↔ ROS 2 message dicts, and the per-segment relay a ROS 2 node runs; no rclpy, no rosbags.

The generated ROS 2 node (`gatewayctl codegen ros2`) is thin glue around this module: it builds one `Relay`
per segment from the bindings the generator wrote, turns the dicts below into rclpy messages and back, and
owns the timers. Everything that decides *what* is published or written lives here, so it is tested without
ROS 2 (against the real daemon, with rosbags serialising the dicts to CDR).

Message dicts use ROS 2 field names: nested messages are dicts, arrays lists, time `{"sec", "nanosec"}`.
What a message field holds is described by a `Kind`, computed by the generator from the message definitions
(so the node needs neither rosbags nor the definitions at run time):

    "bool" | "int" | "float" | "octet" | "string" | "time"      a single value (octet: ROS 2 `byte`)
    ("array", Kind)                                             a fixed array or a sequence
    ("struct", (("member", Kind), ...))                         a nested message filled from a struct

Behaviour (the same as the ROS 1 node's): a to_ros segment is published when its sidecar `seq` advances,
stamped (`header.stamp`) with the sample's wall-clock time; every command message is written whole, in one
semaphore hold, advancing the writer sequence (so a deadman stays satisfied while commands flow); each
segment's quality is reported as a diagnostic_msgs/DiagnosticStatus.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias

from gatewayd.errors import SegmentError
from gatewayd.model import (
    Array,
    CType,
    Direction,
    Prim,
    Quality,
    Result,
    RosQos,
    Scalar,
    Segment,
    String,
    StructType,
    Time,
    Value,
)
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.meta import Meta
from gatewayd.shm.peer import Peer, Sample

Kind: TypeAlias = str | tuple[str, Any]
Octet = Callable[[int], object]  # how a ROS 2 `byte` is spelled: int for rosbags, bytes([v]) for rclpy

# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR, STALE = 0, 1, 2, 3
_QUALITY_LEVEL = {
    Quality.GOOD: OK,
    Quality.NOT_YET: WARN,
    Quality.STALE: STALE,
    Quality.COMM_LOST: ERROR,
    Quality.DEVICE_ERROR: ERROR,
}
_RESULT_LEVEL = {Result.REFUSED: WARN, Result.DEVICE_ERROR: ERROR}
_SEC_MAX = 2**31 - 1  # builtin_interfaces/Time.sec is int32 (a segment's TIME has uint32 seconds)


@dataclass(frozen=True, slots=True)
class Carry:
    """One segment field at one place of the message.

    `index` None: the whole message field at `msg_path`; else the field's value (an ARRAY: its elements) fills
    elements from `index` on (the MultiArray rule, or `position[1]: field`). `length`: the message field's
    fixed array length (None: a single value or a sequence), so a partly filled fixed array keeps its size.
    """

    msg_path: tuple[str, ...]
    field: str
    index: int | None
    kind: Kind
    length: int | None = None


@dataclass(frozen=True, slots=True)
class Binding:
    """A segment as one ROS 2 topic: what the generator resolved from the map (`gatewayd.ros.mapping`)."""

    segment: str
    device: str
    direction: Direction
    topic: str
    type: str  # pkg/msg/Name
    stamped: bool
    carries: tuple[Carry, ...]
    qos: RosQos = field(default_factory=RosQos)
    silent_after: float = 3.0  # seconds without a sidecar heartbeat after which gatewayd counts as gone


def time_of_ns(ns: int) -> dict[str, int]:
    """builtin_interfaces/Time of a CLOCK_REALTIME nanosecond count."""
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


# ---------------------------------------------------------------------------------------------------------------
# segment -> message


def to_message(binding: Binding, values: Mapping[str, Value], stamp_ns: int, octet: Octet = int) -> dict[str, Any]:
    """The message dict of one sample: mapped fields set, `header.stamp` from the sample; the rest absent
    (the node's fresh message keeps its defaults there)."""
    msg: dict[str, Any] = {}
    if binding.stamped:
        msg["header"] = {"stamp": time_of_ns(stamp_ns)}
    for carry in binding.carries:
        try:
            _carry(msg, carry, values[carry.field], octet)
        except ValueError as e:
            raise ValueError(f"{carry.field}: {e}") from None
    return msg


def _carry(msg: dict[str, Any], carry: Carry, value: Value, octet: Octet) -> None:
    if carry.index is None:
        _put(msg, carry.msg_path, _out(value, carry.kind, octet))
    else:
        target = _list_at(msg, carry.msg_path, carry.kind, carry.length, octet)
        elements = value if isinstance(value, tuple) else (value,)
        for k, element in enumerate(elements):
            position = carry.index + k
            while len(target) <= position:
                target.append(_default(carry.kind, octet))
            target[position] = _out(element, carry.kind, octet)


def _out(value: Any, kind: Kind, octet: Octet) -> Any:
    if isinstance(kind, tuple):
        if kind[0] == "array":
            assert isinstance(value, tuple), value
            return [_out(v, kind[1], octet) for v in value]
        assert isinstance(value, Mapping), value
        return {name: _out(value[name], member, octet) for name, member in kind[1]}
    if kind == "time":
        assert isinstance(value, tuple)
        if value[0] > _SEC_MAX:
            raise ValueError("a TIME beyond 2**31 - 1 s does not fit ROS 2 Time.sec (int32)")
        return {"sec": int(value[0]), "nanosec": int(value[1])}
    if kind == "string":
        return str(value)
    if kind == "bool":
        return bool(value)
    if kind == "float":
        return float(value)
    if kind == "octet":
        return octet(int(value) & 0xFF)
    return int(value)


def _default(kind: Kind, octet: Octet) -> Any:
    return {"float": 0.0, "bool": False, "string": "", "octet": octet(0)}.get(kind, 0) if isinstance(kind, str) else 0


def _put(msg: dict[str, Any], path: Sequence[str], value: Any) -> None:
    for name in path[:-1]:
        msg = msg.setdefault(name, {})
    msg[path[-1]] = value


def _list_at(msg: dict[str, Any], path: Sequence[str], kind: Kind, length: int | None, octet: Octet) -> list[Any]:
    parent = msg
    for name in path[:-1]:
        parent = parent.setdefault(name, {})
    target: list[Any] = parent.setdefault(path[-1], [])
    while length is not None and len(target) < length:
        target.append(_default(kind, octet))
    return target


# ---------------------------------------------------------------------------------------------------------------
# message -> segment


def from_message(binding: Binding, segment: Segment, msg: Mapping[str, Any]) -> dict[str, Value]:
    """The segment fields a command message carries (fields it does not map keep their bytes in the segment).

    ValueError when the message lacks a mapped field or holds a value of the wrong shape.
    """
    out: dict[str, Value] = {}
    for carry in binding.carries:
        ctype = segment.field(carry.field).type
        raw = _get(msg, carry.msg_path)
        if carry.index is None:
            out[carry.field] = _in(raw, ctype)
        elif isinstance(ctype, Array):
            out[carry.field] = tuple(_in(v, ctype.element) for v in list(raw)[carry.index : carry.index + ctype.count])
        else:
            out[carry.field] = _in(list(raw)[carry.index], ctype)
    return out


def _get(msg: Mapping[str, Any], path: Sequence[str]) -> Any:
    value: Any = msg
    for name in path:
        if not isinstance(value, Mapping) or name not in value:
            raise ValueError(f"the message has no field {'.'.join(path)}")
        value = value[name]
    return value


def _in(raw: Any, ctype: CType) -> Value:
    if isinstance(ctype, Array):
        return tuple(_in(v, ctype.element) for v in list(raw))
    if isinstance(ctype, StructType):
        return {m.name: _in(_get(raw, (m.name,)), m.type) for m in ctype.members}
    if isinstance(ctype, Time):
        return (int(_get(raw, ("sec",))), int(_get(raw, ("nanosec",))))
    if isinstance(ctype, String):
        return str(raw)
    assert isinstance(ctype, Scalar)
    if isinstance(raw, bytes | bytearray):
        raw = int.from_bytes(raw[:1], "little", signed=ctype.prim.is_signed)
    if ctype.prim is Prim.BOOL:
        return bool(raw)
    if ctype.prim.is_float:
        return float(raw)
    if isinstance(raw, float) and not raw.is_integer():
        raise ValueError(f"{raw} is not an integer")
    return int(raw)


# ---------------------------------------------------------------------------------------------------------------
# diagnostics


def diagnostic_status(
    binding: Binding, meta: Meta | None, problem: str | None, now_mono_ns: int, octet: Octet = int
) -> dict[str, Any]:
    """The segment's diagnostic_msgs/DiagnosticStatus: its quality (and, to_device, its last result)."""
    values = [("segment", binding.segment), ("direction", binding.direction.value)]
    if meta is None or not meta.valid:
        level, text = STALE, problem or "no gatewayd sidecar: is gatewayd running this map?"
    else:
        silent = (now_mono_ns - meta.heartbeat_mono_ns) / 1e9
        level, text = _QUALITY_LEVEL[meta.quality], meta.quality.name
        if binding.direction is Direction.TO_DEVICE and meta.applied_seq:
            level = max(level, _RESULT_LEVEL.get(meta.result, OK))
            text += f", last command {meta.result.name}"
        if binding.direction is Direction.TO_DEVICE and meta.holding_safe:
            text += ", the device holds the safe values"  # deadman fired, or no command delivered yet
        if silent > binding.silent_after:
            level, text = STALE, f"gatewayd silent for {silent:.1f} s"
        if problem:
            level, text = ERROR, problem
        values += [("quality", meta.quality.name), ("seq", str(meta.seq)), ("daemon_pid", str(meta.daemon_pid))]
        if binding.direction is Direction.TO_DEVICE and not meta.writer_seq:
            values.append(("age_s", "never written"))  # no writer has commanded through it yet
        elif meta.update_mono_ns:
            values.append(("age_s", f"{(now_mono_ns - meta.update_mono_ns) / 1e9:.3f}"))
        else:
            values.append(("age_s", "no sample yet"))
        if binding.direction is Direction.TO_DEVICE:
            values += [
                ("writer_seq", str(meta.writer_seq)),
                ("applied_seq", str(meta.applied_seq)),
                ("result", meta.result.name),
                ("holding_safe", "true" if meta.holding_safe else "false"),
            ]
    return {
        "level": octet(level),
        "name": f"gatewayd/{binding.device}/{binding.segment}",
        "message": text,
        "hardware_id": binding.device,
        "values": [{"key": k, "value": v} for k, v in values],
    }


def diagnostic_array(statuses: Sequence[Mapping[str, Any]], stamp_ns: int) -> dict[str, Any]:
    """diagnostic_msgs/DiagnosticArray of the statuses, stamped `stamp_ns`."""
    return {"header": {"stamp": time_of_ns(stamp_ns)}, "status": list(statuses)}


# ---------------------------------------------------------------------------------------------------------------
# the per-segment relay


class Relay:
    """One segment's ROS side: `poll()` for to_ros (a message dict per new sample), `command()` for to_device.

    Never raises for a missing or not yet valid segment while polling (gatewayd may start later): `problem`
    says what is wrong and `changed()` tells the node when to log it or publish diagnostics again. Problems
    have three sources, each cleared only by its own success, so a persistent one is reported once: reading
    the segment, publishing a sample (`publish_failed`), writing a command.
    """

    def __init__(self, binding: Binding, segment: Segment, *, octet: Octet = int, layout: Layout | None = None):
        self.binding = binding
        self.segment = segment
        self.octet = octet
        self.peer = Peer(binding.segment, layout or layout_of(segment), write=binding.direction is Direction.TO_DEVICE)
        self.meta: Meta | None = None
        self._read_problem: str | None = None
        self._sample_problem: str | None = None
        self._command_problem: str | None = None
        self._reported: tuple[int | None, str | None] | None = None

    @property
    def problem(self) -> str | None:
        """What is wrong now (None: nothing): the segment cannot be read, a sample or a command did not go."""
        return self._read_problem or self._sample_problem or self._command_problem

    def poll(self) -> dict[str, Any] | None:
        """to_ros: the message of a sample gatewayd published since the last poll, else None (also for a
        sample ROS 2 cannot carry, such as a TIME beyond 2038: `problem` says so)."""
        try:
            sample = self.peer.poll()
        except SegmentError as e:
            self._read_problem = str(e)
            return None
        self._read_problem = None
        self.meta = self.peer.last_meta
        if sample is None:
            return None
        try:
            message = to_message(self.binding, sample.values, sample.stamp_ns, self.octet)
        except ValueError as e:
            self.publish_failed(str(e))
            return None
        self._sample_problem = None
        return message

    def publish_failed(self, why: str) -> None:
        """The node could not publish the last sample's message (rclpy refused a value)."""
        self._sample_problem = f"not published: {why}"

    def command(self, msg: Mapping[str, Any]) -> int:
        """to_device: write the message's fields, advancing the writer sequence; the new writer sequence.

        SegmentError when the segment cannot be written now, ValueError when the message does not fit (both
        also become `problem` until a command goes through).
        """
        try:
            seq = self.peer.write(from_message(self.binding, self.segment, msg))
        except (SegmentError, ValueError) as e:
            self._command_problem = f"command not written: {e}"
            raise
        self._command_problem = None
        return seq

    def status(self, now_mono_ns: int | None = None) -> dict[str, Any]:
        """The DiagnosticStatus dict now (reads the sidecar of a to_device segment first)."""
        if self.binding.direction is Direction.TO_DEVICE:
            self.refresh()
        now = time.monotonic_ns() if now_mono_ns is None else now_mono_ns
        return diagnostic_status(self.binding, self.meta, self.problem, now, self.octet)

    def changed(self) -> bool:
        """True once after the segment's quality, result or problem changed (publish diagnostics, log)."""
        meta = self.meta
        key = (None if meta is None else (meta.quality << 8) | meta.result, self.problem)
        if key == self._reported:
            return False
        self._reported = key
        return True

    def refresh(self) -> None:
        """Read the sidecar again (a to_device segment's result, or to check on an idle one)."""
        try:
            sample: Sample = self.peer.read()
        except SegmentError as e:
            self._read_problem = str(e)
            return
        self._read_problem = None
        self.meta = sample.meta

    def close(self) -> None:
        """Release the segment (unlinks nothing)."""
        self.peer.close()
