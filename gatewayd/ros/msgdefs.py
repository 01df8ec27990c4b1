"""ROS message definitions as the mapping checks need them, read from rosbags' ROS 1 and ROS 2 type stores.

rosbags is imported only when a definition is first asked for (a map without `ros:` types never loads it);
each store is built once per process and kept (it is immutable data, like a loaded module).

Type names: the map may write `pkg/Name` (ROS 1) or `pkg/msg/Name` (ROS 2); `normalise` gives the ROS 2
form every other function here takes. ROS time and duration are the leaves `time` and `duration` (rosbags
spells them `builtin_interfaces/msg/Time|Duration` in both stores).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

ROS1 = "ros1"
ROS2 = "ros2"
DIALECTS = (ROS1, ROS2)
STORE_NAMES = {ROS1: "ROS 1 noetic", ROS2: "ROS 2 jazzy"}

_TYPE = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)\Z")
TIME_TYPES = {"builtin_interfaces/msg/Time": "time", "builtin_interfaces/msg/Duration": "duration"}

# Integer ranges of ROS base types; `byte` is int8 in ROS 1 and an unsigned octet in ROS 2, `char` uint8 in both.
_INT_RANGES = {
    "int8": (-(1 << 7), (1 << 7) - 1),
    "uint8": (0, (1 << 8) - 1),
    "int16": (-(1 << 15), (1 << 15) - 1),
    "uint16": (0, (1 << 16) - 1),
    "int32": (-(1 << 31), (1 << 31) - 1),
    "uint32": (0, (1 << 32) - 1),
    "int64": (-(1 << 63), (1 << 63) - 1),
    "uint64": (0, (1 << 64) - 1),
    "char": (0, 255),
}
FLOATS = ("float32", "float64")


def int_range(base: str, dialect: str) -> tuple[int, int] | None:
    """The inclusive range of an integer ROS base type (None for bool, floats, string, messages)."""
    if base == "byte":
        return (-128, 127) if dialect == ROS1 else (0, 255)
    return _INT_RANGES.get(base)


@dataclass(frozen=True, slots=True)
class MsgField:
    """One field of a message definition.

    `base` is a ROS base type (`float64`, `string`, `bool`, ...), `time`/`duration`, or a message type in ROS 2
    form. `length` is None for a single value, 0 for a variable-length sequence (`T[]`, or bounded `T[<=n]`,
    `bound` n), n for a fixed array `T[n]`.
    """

    name: str
    base: str
    length: int | None = None
    bound: int = 0

    @property
    def is_message(self) -> bool:
        """A nested message (time and duration are leaves, not messages)."""
        return "/" in self.base

    @property
    def is_array(self) -> bool:
        """A fixed array or a sequence."""
        return self.length is not None

    def spelled(self) -> str:
        """The field's type as a .msg file writes it (ROS 2 names), for messages."""
        size = "" if self.length is None else ("[]" if self.length == 0 else f"[{self.length}]")
        return f"{self.base}{size}"


def normalise(name: str) -> str | None:
    """`pkg/Name` or `pkg/msg/Name` → `pkg/msg/Name`; None if it is neither."""
    m = _TYPE.match(name)
    return f"{m.group(1)}/msg/{m.group(2)}" if m else None


def ros1_name(name: str) -> str:
    """`pkg/msg/Name` → `pkg/Name` (ROS 1 spelling)."""
    pkg, _, rest = name.partition("/msg/")
    return f"{pkg}/{rest}" if rest else name


@functools.cache  # one immutable store per dialect and process: building one costs ~0.1 s
def _store(dialect: str) -> Mapping[str, Any]:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if dialect == ROS1 else Stores.ROS2_JAZZY)
    fielddefs: Mapping[str, Any] = store.fielddefs
    return fielddefs


def known_types(dialect: str) -> tuple[str, ...]:
    """Every message type of a dialect's store (ROS 2 form), sorted."""
    return tuple(sorted(t for t in _store(dialect) if t not in TIME_TYPES))


def fields_of(msgtype: str, dialect: str) -> tuple[MsgField, ...] | None:
    """The fields of `msgtype` (ROS 2 form) in a dialect's store; None if the store has no such type."""
    definition = _store(dialect).get(msgtype)
    if definition is None:
        return None
    return tuple(_field(name, desc) for name, desc in definition[1])


def _field(name: str, desc: tuple[Any, Any]) -> MsgField:
    # rosbags: (Nodetype, detail); BASE=1 (type, bound), NAME=2 'pkg/msg/T', ARRAY=3 (elem, n), SEQUENCE=4 (elem, bound)
    kind, detail = int(desc[0]), desc[1]
    if kind in (3, 4):
        element = _field(name, detail[0])
        length = int(detail[1]) if kind == 3 else 0
        return MsgField(name, element.base, length, 0 if kind == 3 else int(detail[1]))
    if kind == 2:
        return MsgField(name, TIME_TYPES.get(detail, detail))
    return MsgField(name, str(detail[0]))
