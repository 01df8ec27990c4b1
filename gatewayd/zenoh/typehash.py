"""ROS 2 message types for one distro: RIHS01 hashes and CDR bytes of message dicts, through rosbags.

rmw_zenoh puts the type hash in every data key and token, and a subscriber only hears the exact key, so the
hash must be the one the ROS nodes compiled: rosbags' `hash_rihs01` implements rosidl's algorithm, and its
per-distro stores give each distro's definitions. Humble's rmw_zenoh writes `TypeHashNotSupported` instead.
Generated types (segments without a standard `type:`) are registered from gatewayd.ros.genmsg's .msg text.

Message dicts are gatewayd.ros.convert's: nested messages as dicts (absent fields take their defaults),
arrays as lists, time as {"sec", "nanosec"}. rosbags wants numeric arrays as numpy arrays of the right
dtype; `build` and `unbuild` do that conversion both ways. CDR is little-endian with its 4-byte header.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

NO_HASH = "TypeHashNotSupported"  # Humble's rmw_zenoh (no RIHS01 support in its rosidl)
STORES = {"humble": "ROS2_HUMBLE", "iron": "ROS2_IRON", "jazzy": "ROS2_JAZZY", "kilted": "ROS2_KILTED",
          "lyrical": "ROS2_LYRICAL", "rolling": "LATEST"}
_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8, "int8": np.int8,
           "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
           "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags Nodetype


class TypeStore:
    """The message types of one ROS 2 distro, plus generated ones (`{'pkg/msg/Name': '.msg text'}`)."""

    def __init__(self, distro: str, generated: Mapping[str, str] | None = None) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        if distro not in STORES:
            raise ValueError(f"unknown ROS 2 distro {distro!r} (one of {', '.join(STORES)})")
        self.distro = distro
        self._store = get_typestore(getattr(Stores, STORES[distro]))
        for name, text in (generated or {}).items():
            self._store.register(get_types_from_msg(text, name))
        self._hashes: dict[str, str] = {}

    def knows(self, msgtype: str) -> bool:
        """Whether the distro (or a generated type) defines `msgtype` (pkg/msg/Name)."""
        return msgtype in self._store.fielddefs

    def hash(self, msgtype: str) -> str:
        """The type-hash chunk of keys and tokens: `RIHS01_<sha256>`, or Humble's `TypeHashNotSupported`."""
        if self.distro == "humble":
            return NO_HASH
        found = self._hashes.get(msgtype)
        if found is None:
            found = self._hashes[msgtype] = str(self._store.hash_rihs01(msgtype))
        return found

    def serialize(self, msgtype: str, msg: Mapping[str, Any]) -> bytes:
        """CDR (little-endian, header `00 01 00 00`) of a message dict."""
        return bytes(self._store.serialize_cdr(self.build(msgtype, msg), msgtype))

    def deserialize(self, msgtype: str, data: bytes) -> dict[str, Any]:
        """The message dict of CDR bytes; ValueError when they are not a `msgtype`."""
        try:
            obj = self._store.deserialize_cdr(data, msgtype)
        except Exception as exc:  # rosbags raises assorted errors (struct, index, its own) for bad bytes
            raise ValueError(f"not a valid {msgtype} in CDR: {exc}") from exc
        out = self.unbuild(obj)
        assert isinstance(out, dict)
        return out

    def unbuild(self, obj: Any) -> Any:
        """A rosbags message object as plain dicts, lists and numbers (constants left out)."""
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            _, fields = self._store.fielddefs[getattr(obj, "__msgtype__")]  # noqa: B009 -- rosbags sets it per class
            return {name: self.unbuild(getattr(obj, name)) for name, _ in fields}
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, list | tuple):
            return [self.unbuild(v) for v in obj]
        if isinstance(obj, np.generic):
            return obj.item()
        return obj

    def build(self, msgtype: str, msg: Mapping[str, Any]) -> Any:
        """The rosbags message object of a dict, every absent field at its default."""
        cls = self._store.types[msgtype]
        _, fields = self._store.fielddefs[msgtype]
        kwargs = {name: self._value(desc, msg[name]) if name in msg else self._default(desc)
                  for name, desc in fields}
        return cls(**kwargs)

    def _value(self, desc: Any, value: Any) -> Any:
        kind, detail = int(desc[0]), desc[1]
        if kind == _NAME:
            return self.build(detail, value)
        if kind in (_ARRAY, _SEQUENCE):
            element = detail[0]
            if int(element[0]) == _BASE and element[1][0] in _DTYPES:
                return np.array(value, dtype=_DTYPES[element[1][0]])
            return [self._value(element, v) for v in value]
        return value

    def _default(self, desc: Any) -> Any:
        kind, detail = int(desc[0]), desc[1]
        if kind == _NAME:
            return self.build(detail, {})
        if kind == _ARRAY:
            element, length = detail
            if int(element[0]) == _BASE and element[1][0] in _DTYPES:
                return np.zeros(length, dtype=_DTYPES[element[1][0]])
            return [self._default(element) for _ in range(length)]
        if kind == _SEQUENCE:
            element = detail[0]
            if int(element[0]) == _BASE and element[1][0] in _DTYPES:
                return np.zeros(0, dtype=_DTYPES[element[1][0]])
            return []
        base = detail[0]
        if base == "string":
            return ""
        if base == "bool":
            return False
        return 0.0 if base in ("float32", "float64") else 0

