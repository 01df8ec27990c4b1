"""Segment values ↔ ROS 2 message dicts (gatewayd.ros.convert), checked through rosbags' CDR; and the helpers.

rosbags is the stand-in for rclpy in the ROS 2 tests (ROS 2 is not installable here). A dict that
gatewayd.ros.convert produces is turned into the typestore's message object (unmentioned fields at their ROS
defaults, as a fresh rclpy message has them), serialised to CDR as a ROS 2 publisher would put it on the wire,
deserialised again, and turned back into a dict.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg

from gatewayd.codegen.ros2 import binding
from gatewayd.model import (
    Array,
    Config,
    Device,
    Direction,
    Field,
    GatewaySettings,
    Member,
    Prim,
    RosMapping,
    Scalar,
    Segment,
    String,
    StructType,
    Time,
)
from gatewayd.ros.convert import Binding, Carry, diagnostic_status, from_message, to_message
from gatewayd.ros.genmsg import generated_types
from gatewayd.ros.mapping import resolve
from gatewayd.ros.msgdefs import ROS2
from gatewayd.shm.layout import layout_of
from gatewayd.shm.meta import Meta

_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8, "int16": np.int16,
    "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}


def store(generated: Mapping[str, str] | None = None, package: str = "") -> Any:
    """A fresh ROS 2 typestore, with the generated .msg texts (name -> text) of `package` registered."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in (generated or {}).items():
        types.update(get_types_from_msg(text, f"{package}/msg/{name}"))
    if types:
        typestore.register(types)
    return typestore


def build(typestore: Any, msgtype: str, values: Mapping[str, Any]) -> Any:
    """The typestore object of `msgtype` from a message dict; missing fields get their defaults."""
    cls = typestore.types[msgtype]
    kwargs = {}
    for name, (kind, detail) in typestore.fielddefs[msgtype][1]:
        kwargs[name] = _value(typestore, int(kind), detail, values.get(name))
    return cls(**kwargs)


def _value(typestore: Any, kind: int, detail: Any, value: Any) -> Any:
    if kind == _NAME:
        return build(typestore, detail, value or {})
    if kind == _BASE:
        base = detail[0]
        if value is not None:
            return value
        return "" if base == "string" else (0.0 if base.startswith("float") else (False if base == "bool" else 0))
    (element_kind, element), count = detail
    length = int(count) if kind == _ARRAY else len(value or ())
    items = list(value) if value is not None else [None] * length
    if int(element_kind) == _BASE and element[0] != "string":
        defaults = [_value(typestore, _BASE, element, None) for _ in range(length)]
        filled = [v if v is not None else d for v, d in zip(items, defaults, strict=True)]
        return np.array(filled, dtype=_DTYPES[element[0]])
    return [_value(typestore, int(element_kind), element, v) for v in items]


def plain(obj: Any) -> Any:
    """A typestore object (or value) as dicts, lists and Python numbers."""
    if dataclasses.is_dataclass(obj):
        # ROS 2 field names are lower case: upper-case names are the message's constants, __msgtype__ rosbags'
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.name.islower() and not f.name.startswith("__")}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def round_trip(typestore: Any, msgtype: str, values: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the message as built, the message after serialize_cdr -> deserialize_cdr), both as plain dicts."""
    message = build(typestore, msgtype, values)
    raw = typestore.serialize_cdr(message, msgtype)
    back = typestore.deserialize_cdr(raw, msgtype)
    return plain(message), plain(back)


def contains(whole: Any, part: Any) -> bool:
    """Every value of `part` (a message dict) is in `whole` at the same place."""
    if isinstance(part, Mapping):
        return isinstance(whole, Mapping) and all(k in whole and contains(whole[k], v) for k, v in part.items())
    if isinstance(part, list):
        return isinstance(whole, list) and len(whole) == len(part) and all(map(contains, whole, part))
    return bool(whole == part)


# ---------------------------------------------------------------------------------------------------------------
# the conversion core, without a daemon

MSGS = "unit_msgs"
JOINT = StructType("Joint", (Member("position", Scalar(Prim.REAL)), Member("homed", Scalar(Prim.BOOL))))
ARM = Segment(
    "arm_state",
    Direction.TO_ROS,
    (
        Field("joints", Array(JOINT, 1, 3)),
        Field("uptime", Time()),
        Field("code", Scalar(Prim.BYTE)),
        Field("levels", Array(Scalar(Prim.INT), 0, 2)),
        Field("name", String(8)),
    ),
)
ARM_CMD = dataclasses.replace(ARM, name="arm_cmd", direction=Direction.TO_DEVICE)
VALUES = {
    "joints": ({"position": 0.5, "homed": True}, {"position": -1.0, "homed": False}, {"position": 2.0, "homed": True}),
    "uptime": (12, 500),
    "code": -3,
    "levels": (1, -2, 3),
    "name": "arm",
}


def bound(segment: Segment, ros: RosMapping | None = None) -> tuple[Binding, Config]:
    segment = dataclasses.replace(segment, ros=ros)
    device = Device("dev", "bus", 1, 0.1, (segment,))
    config = Config(Path("unit.yaml"), GatewaySettings(), (), (device,))
    return binding(device, segment, resolve(device, segment, MSGS, ROS2), MSGS), config


def test_generated_struct_message_round_trips_through_cdr() -> None:
    """Structs, arrays of structs, time and a ROS 2 byte (int8 there) survive dict -> CDR -> dict -> segment."""
    b, config = bound(ARM)
    message = to_message(b, VALUES, 1_700_000_000_123_456_789)
    assert message["header"] == {"stamp": {"sec": 1_700_000_000, "nanosec": 123_456_789}}
    assert message["joints"][1] == {"position": -1.0, "homed": False}
    assert message["uptime"] == {"sec": 12, "nanosec": 500}
    typestore = store(generated_types(config, MSGS, ROS2), MSGS)
    built, back = round_trip(typestore, b.type, message)
    assert back == built and contains(back, message)
    cmd, _ = bound(ARM_CMD)
    assert from_message(cmd, ARM_CMD, {k: v for k, v in back.items() if k != "header"}) == VALUES
    layout_of(ARM_CMD).pack(from_message(cmd, ARM_CMD, back))  # what comes back is packable as is


def test_multiarray_spreads_arrays_and_counts_bools() -> None:
    """A *MultiArray carries scalars and array elements in order, BOOL as 1/0; back, each field takes its slice."""
    fields = (Field("on", Scalar(Prim.BOOL)), Field("v", Array(Scalar(Prim.REAL), 0, 1)), Field("n", Scalar(Prim.DINT)),
              Field("s", String(4)))
    b, _ = bound(Segment("m", Direction.TO_ROS, fields), RosMapping(type="std_msgs/Float32MultiArray"))
    message = to_message(b, {"on": True, "v": (0.5, 1.5), "n": -4, "s": "x"}, 0)
    assert message == {"data": [1.0, 0.5, 1.5, -4.0]}
    assert contains(round_trip(store(), b.type, message)[1], message)
    cmd_fields = (Field("a", Scalar(Prim.REAL)), Field("v", Array(Scalar(Prim.LREAL), 0, 1)))
    cmd = Segment("c", Direction.TO_DEVICE, cmd_fields)
    b, _ = bound(cmd, RosMapping(type="std_msgs/Float32MultiArray"))
    _, back = round_trip(store(), b.type, {"data": [0.25, 0.5, 1.5, 9.0]})
    assert from_message(b, cmd, back) == {"a": 0.25, "v": (0.5, 1.5)}  # a longer array leaves the rest out


def test_octets_and_fixed_arrays_keep_their_shape() -> None:
    """ROS 2 `byte` is spelled by the caller (bytes for rclpy); a fixed array mapped element-wise keeps its length."""
    octet = Carry(("level",), "lvl", None, "octet")
    b = Binding("s", "d", Direction.TO_ROS, "t", "diagnostic_msgs/msg/DiagnosticStatus", False, (octet,))
    assert to_message(b, {"lvl": 2}, 0, octet=lambda v: bytes([v])) == {"level": b"\x02"}
    seg = Segment("c", Direction.TO_DEVICE, (Field("lvl", Scalar(Prim.USINT)),))
    assert from_message(b, seg, {"level": b"\x02"}) == {"lvl": 2}
    element = Carry(("position",), "x", 1, "float", 3)
    b = Binding("s", "d", Direction.TO_ROS, "t", "geometry_msgs/msg/Vector3", False, (element,))
    assert to_message(b, {"x": 4.0}, 0) == {"position": [0.0, 4.0, 0.0]}


def test_a_time_beyond_int32_seconds_is_refused() -> None:
    """A TIME of 2**31 s or more (uint32 in the segment) does not fit ROS 2's int32 Time.sec: ValueError, no wrap."""
    seg = Segment("t", Direction.TO_ROS, (Field("when", Time()),))
    b, _ = bound(seg)
    assert to_message(b, {"when": (2**31 - 1, 5)}, 0)["when"] == {"sec": 2**31 - 1, "nanosec": 5}
    with pytest.raises(ValueError, match="int32"):
        to_message(b, {"when": (2**31, 0)}, 0)


def test_a_command_that_does_not_fit_is_a_value_error() -> None:
    """A message without a mapped field, or with a fraction for an integer field, is refused before any write."""
    cmd, _ = bound(ARM_CMD)
    with pytest.raises(ValueError, match="no field uptime"):
        from_message(cmd, ARM_CMD, {k: v for k, v in VALUES.items() if k != "uptime"})
    seg = Segment("c", Direction.TO_DEVICE, (Field("n", Scalar(Prim.INT)),))
    b = Binding("c", "d", Direction.TO_DEVICE, "t", "x/msg/Y", False, (Carry(("n",), "n", None, "int"),))
    with pytest.raises(ValueError, match="not an integer"):
        from_message(b, seg, {"n": 1.5})


def test_diagnostic_levels() -> None:
    """GOOD is OK, STALE is STALE, COMM_LOST is ERROR, a refused command is a warning, a silent daemon STALE."""
    from gatewayd.model import Quality, Result
    from gatewayd.ros.convert import ERROR, OK, STALE, WARN

    b, _ = bound(ARM)
    now = 10**12
    meta = Meta(1, 1, Direction.TO_ROS, Quality.GOOD, heartbeat_mono_ns=now, update_mono_ns=now - 10**8, seq=4)
    assert diagnostic_status(b, meta, None, now)["level"] == OK
    assert diagnostic_status(b, dataclasses.replace(meta, quality=Quality.STALE), None, now)["level"] == STALE
    assert diagnostic_status(b, dataclasses.replace(meta, quality=Quality.COMM_LOST), None, now)["level"] == ERROR
    assert diagnostic_status(b, meta, None, now + 10**10)["level"] == STALE  # no heartbeat for 10 s
    assert diagnostic_status(b, None, "no segment", now)["message"] == "no segment"
    cmd, _ = bound(ARM_CMD)
    refused = dataclasses.replace(meta, direction=Direction.TO_DEVICE, applied_seq=3, result=Result.REFUSED)
    status = diagnostic_status(cmd, refused, None, now)
    assert status["level"] == WARN and status["message"] == "GOOD, last command REFUSED"
    assert {"key": "result", "value": "REFUSED"} in status["values"]
    never = dataclasses.replace(meta, direction=Direction.TO_DEVICE, writer_seq=0)
    assert {"key": "age_s", "value": "never written"} in diagnostic_status(cmd, never, None, now)["values"]
    written = dataclasses.replace(never, writer_seq=5)
    assert {"key": "age_s", "value": "0.100"} in diagnostic_status(cmd, written, None, now)["values"]
    no_sample = dataclasses.replace(meta, update_mono_ns=0)
    assert {"key": "age_s", "value": "no sample yet"} in diagnostic_status(b, no_sample, None, now)["values"]


# ---------------------------------------------------------------------------------------------------------------
# every elementary type, property-tested through CDR

ALL_PRIMS = Segment(
    "every_cmd",
    Direction.TO_DEVICE,
    (
        *(Field(p.value.lower(), Scalar(p)) for p in Prim),
        Field("text", String(12)),
        Field("when", Time()),
        Field("reals", Array(Scalar(Prim.REAL), 0, 3)),
        Field("joint", JOINT),
        Field("joints", Array(JOINT, 0, 1)),
    ),
)


def _scalar(prim: Prim) -> st.SearchStrategy[Any]:
    if prim is Prim.BOOL:
        return st.booleans()
    if prim.is_float:
        return st.floats(allow_nan=False, allow_infinity=False, width=32 if prim is Prim.REAL else 64)
    lo, hi = prim.int_range
    return st.integers(lo, hi)


_JOINT = st.fixed_dictionaries({"position": _scalar(Prim.REAL), "homed": st.booleans()})
_VALUES = st.fixed_dictionaries(
    {p.value.lower(): _scalar(p) for p in Prim}
    | {
        "text": st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=12),
        # ROS 2's Time.sec is int32: a segment's uint32 seconds beyond 2**31 - 1 (the year 2038) do not fit
        "when": st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999)),
        "reals": st.tuples(*[_scalar(Prim.REAL)] * 4),
        "joint": _JOINT,
        "joints": st.tuples(_JOINT, _JOINT),
    }
)


@settings(max_examples=60, deadline=None)
@given(values=_VALUES)
def test_every_type_survives_message_cdr_and_back(values: dict[str, Any]) -> None:
    """segment values -> generated message dict -> CDR -> dict -> segment values is the identity, for every type."""
    b, config = bound(ALL_PRIMS)
    typestore = _every_store(config)
    message = to_message(b, values, 0)
    built, back = round_trip(typestore, b.type, message)
    assert back == built
    assert from_message(b, ALL_PRIMS, back) == values
    assert layout_of(ALL_PRIMS).unpack(layout_of(ALL_PRIMS).pack(values)) == values  # and the segment holds them


_STORES: dict[str, Any] = {}


def _every_store(config: Config) -> Any:
    if "every" not in _STORES:  # registering the generated types once per run keeps hypothesis fast
        _STORES["every"] = store(generated_types(config, MSGS, ROS2), MSGS)
    return _STORES["every"]
