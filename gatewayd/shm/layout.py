"""The C layout of a segment's struct on the board's ABI: offsets, padding, size, layout hash; pack/unpack."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from gatewayd.model import CType, Segment, Value


@dataclass(frozen=True, slots=True)
class Slot:
    """Where one field sits in the struct."""

    name: str
    type: CType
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

    def pack(self, values: Mapping[str, Value]) -> bytes:
        """The struct's bytes; fields missing from `values` are zero, strings truncated and NUL-terminated."""
        raise NotImplementedError

    def unpack(self, data: bytes) -> dict[str, Value]:
        """Every field's value from the struct's bytes."""
        raise NotImplementedError


def size_align(ctype: CType) -> tuple[int, int]:
    """sizeof and alignof of a C type on the target ABI."""
    raise NotImplementedError


def layout_of(segment: Segment) -> Layout:
    """The layout of a segment's struct (cached per segment by the caller if needed)."""
    raise NotImplementedError
