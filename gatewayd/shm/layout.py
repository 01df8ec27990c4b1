"""The C layout of a segment's struct on the board's ABI: offsets, padding, size, layout hash; pack/unpack.

The ABI rule is natural alignment, which x86_64, aarch64 and armhf (ARM EABI) share: every elementary type is
aligned to its own size (LREAL/LINT/ULINT to 8), a struct to its most aligned member, a struct's size is rounded
up to its alignment, and members sit in declaration order. i386 aligns 8-byte types to 4 inside structs; a
process on such an ABI cannot share segments with these layouts, so `check_abi()` refuses it.

Packing is `gatewayd.shm.packing`'s job: one precompiled `struct.Struct` per layout.
"""

from __future__ import annotations

import platform
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from gatewayd.errors import SegmentError
from gatewayd.model import Array, CType, Prim, Scalar, Segment, String, StructType, Time, Value, type_name
from gatewayd.shm.packing import PACK_ERRORS, Codec, compile_codec

# A C type's member list as this module needs it: anything with `name` and `type` (model.Field, model.Member).
_Members = Sequence[Any]


@dataclass(frozen=True, slots=True)
class Slot:
    """Where one field sits in the struct."""

    name: str
    type: CType
    offset: int
    size: int


@dataclass(frozen=True, slots=True)
class Leaf:
    """One elementary C object inside a struct, by its C access path (`pose.x`, `joints[2]`, `stamp.secs`).

    Tests and the C peers use leaves to compare offsets with a compiler and to read or write single values.
    """

    path: str
    type: Scalar | String
    offset: int
    size: int


@dataclass(frozen=True, slots=True)
class Layout:
    """A segment struct's layout. `hash` is the 64-bit layout hash defined in docs/segments.md."""

    name: str
    size: int
    align: int
    hash: int
    slots: tuple[Slot, ...]
    _codec: Codec = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_codec", compile_codec(self.slots, self.size, struct_slots))

    def pack(self, values: Mapping[str, Value]) -> bytes:
        """The struct's bytes; fields missing from `values` are zero, strings truncated and NUL-terminated."""
        try:
            return self._codec.pack(values)
        except PACK_ERRORS as e:
            raise ValueError(self._explain(values, e)) from e

    def unpack(self, data: bytes) -> dict[str, Value]:
        """Every field's value from the struct's bytes (exactly `size` of them)."""
        if len(data) != self.size:
            raise ValueError(f"{self.name}: {len(data)} bytes given, the struct has {self.size}")
        return self._codec.unpack(data)

    def slot(self, name: str) -> Slot:
        """The slot of field `name` (KeyError if the struct has none)."""
        for s in self.slots:
            if s.name == name:
                return s
        raise KeyError(name)

    def _explain(self, values: Mapping[str, Value], error: Exception) -> str:
        """Name the first field whose value cannot be packed (error path only)."""
        for s in self.slots:
            if values.get(s.name) is not None:
                try:
                    compile_codec((Slot(s.name, s.type, 0, s.size),), s.size, struct_slots).pack_sparse(values)
                except PACK_ERRORS:
                    return f"{self.name}.{s.name}: cannot store {values[s.name]!r} as {type_name(s.type)}"
        return f"{self.name}: cannot pack values: {error}"


# ---------------------------------------------------------------------------------------------------------------
# sizes, alignment, offsets


def size_align(ctype: CType) -> tuple[int, int]:
    """sizeof and alignof of a C type on the target ABI."""
    if isinstance(ctype, Scalar):
        return ctype.prim.size, ctype.prim.size
    if isinstance(ctype, String):
        return ctype.length + 1, 1
    if isinstance(ctype, Time):
        return 8, 4
    if isinstance(ctype, Array):
        size, align = size_align(ctype.element)
        return size * ctype.count, align
    _, size, align = _place(ctype.members)
    return size, align


def _place(members: _Members) -> tuple[tuple[Slot, ...], int, int]:
    """Members at their natural offsets, plus the struct's size (rounded to its alignment) and alignment."""
    slots: list[Slot] = []
    offset = 0
    align = 1
    for m in members:
        size, a = size_align(m.type)
        offset = _round_up(offset, a)
        slots.append(Slot(m.name, m.type, offset, size))
        offset += size
        align = max(align, a)
    return tuple(slots), _round_up(offset, align), align


def struct_slots(ctype: StructType) -> tuple[tuple[Slot, ...], int]:
    """A named struct type's members at their offsets, and its sizeof."""
    slots, size, _ = _place(ctype.members)
    return slots, size


def _round_up(n: int, align: int) -> int:
    return (n + align - 1) // align * align


def layout_of(segment: Segment) -> Layout:
    """The layout of a segment's struct (cached per segment by the caller if needed)."""
    slots, size, align = _place(segment.fields)
    return Layout(segment.name, size, align, fnv1a64(canonical(slots, size).encode()), slots)


def leaves(layout: Layout) -> tuple[Leaf, ...]:
    """Every elementary C object of the struct in byte order, with its access path."""
    out: list[Leaf] = []
    for s in layout.slots:
        _leaves_of(s.name, s.type, s.offset, out)
    return tuple(out)


def _leaves_of(path: str, ctype: CType, offset: int, out: list[Leaf]) -> None:
    if isinstance(ctype, (Scalar, String)):
        out.append(Leaf(path, ctype, offset, size_align(ctype)[0]))
    elif isinstance(ctype, Time):
        out.append(Leaf(f"{path}.secs", Scalar(Prim.UDINT), offset, 4))
        out.append(Leaf(f"{path}.nsecs", Scalar(Prim.UDINT), offset + 4, 4))
    elif isinstance(ctype, Array):
        step = size_align(ctype.element)[0]
        for i in range(ctype.count):
            _leaves_of(f"{path}[{i}]", ctype.element, offset + i * step, out)
    else:
        for s in _place(ctype.members)[0]:
            _leaves_of(f"{path}.{s.name}", s.type, offset + s.offset, out)


def check_abi() -> None:
    """Refuse to share segments from a process whose C ABI does not align 8-byte types to 8 (i386)."""
    double_in_struct = struct.calcsize("@cd")
    machine = platform.machine().lower()
    if double_in_struct != 16 or machine in ("i386", "i486", "i586", "i686", "x86"):
        raise SegmentError(
            f"this host's C ABI ({machine or 'unknown'}: a char+double struct is {double_in_struct} bytes, "
            "not 16) aligns 8-byte types differently from the boards gatewayd supports (x86_64, aarch64, "
            "armhf); its segment layouts would not match a peer's. Run gatewayd on a 64-bit or armhf system."
        )


# ---------------------------------------------------------------------------------------------------------------
# layout hash (docs/segments.md, "Layout hash")

_FNV_OFFSET = 0xCBF29CE484222325
_FNV_PRIME = 0x100000001B3
_MASK64 = (1 << 64) - 1

HASH_PREFIX = "gwlayout1;"


def fnv1a64(data: bytes) -> int:
    """FNV-1a, 64 bits: for each byte, xor it in, then multiply by the FNV prime modulo 2**64."""
    h = _FNV_OFFSET
    for b in data:
        h = ((h ^ b) * _FNV_PRIME) & _MASK64
    return h


def canonical(slots: Sequence[Slot], size: int) -> str:
    """The canonical ASCII description the layout hash is taken over (grammar in docs/segments.md)."""
    return f"{HASH_PREFIX}{size}{_describe_struct(slots)}"


def _describe_struct(slots: Sequence[Slot]) -> str:
    return "{" + ";".join(f"{s.name}:{_describe(s.type)}@{s.offset}+{s.size}" for s in slots) + "}"


def _describe(ctype: CType) -> str:
    if isinstance(ctype, Scalar):
        return ctype.prim.value
    if isinstance(ctype, String):
        return f"STRING[{ctype.length}]"
    if isinstance(ctype, Time):
        return "TIME"
    if isinstance(ctype, Array):
        return f"ARRAY[{ctype.count}]{_describe(ctype.element)}"
    return _describe_struct(_place(ctype.members)[0])
