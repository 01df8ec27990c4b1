"""Pack field values into a segment struct's bytes and back, through one precompiled `struct.Struct`.

The struct is flattened to its elementary items in byte order (nested structs and arrays inlined, STRING[n]
as an `n+1`-byte `s` item, Time as two `I`), padding spelled as explicit `x` bytes, host byte order with no
alignment of its own (`=`), so the format spans exactly `sizeof` bytes.

The hot path (every field present) is one Python function generated per layout, as `dataclasses` and
`collections.namedtuple` generate theirs: a loop over fields costs about 0.1-0.2 µs per field on a board,
which alone would eat the publish budget (docs/performance.md). Field names enter the generated source only as
`repr()` string literals. Anything unusual (missing fields, None, a value of the wrong type) falls back to a
plain per-field loop that zero-fills and names the offending field.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from gatewayd.model import Array, CType, Prim, Scalar, String, StructType, Time, Value

# Flatten one Python value into the struct's elementary items.
_Flatten = Callable[[Any], Sequence[object]]
# Rebuild one Python value from the flat items starting at an index.
_Build = Callable[[tuple[Any, ...], int], Value]

PACK_ERRORS = (struct.error, TypeError, ValueError, AttributeError, IndexError, KeyError)


class Placed(Protocol):
    """A member at its offset (layout.Slot)."""

    @property
    def name(self) -> str: ...

    @property
    def type(self) -> CType: ...

    @property
    def offset(self) -> int: ...

    @property
    def size(self) -> int: ...


class Placer(Protocol):
    """Lays out a struct type's members: (placed members, sizeof)."""

    def __call__(self, ctype: StructType) -> tuple[Sequence[Placed], int]: ...


@dataclass(frozen=True, slots=True)
class _Part:
    """How one field converts: its flat zero, flatten/build functions and number of flat items."""

    name: str
    ctype: CType
    zero: tuple[object, ...]
    flatten: _Flatten
    build: _Build
    width: int


@dataclass(frozen=True, slots=True)
class Codec:
    """The packer of one struct layout (see the module docstring)."""

    struct: struct.Struct
    parts: tuple[_Part, ...]
    fast_pack: Callable[[Mapping[str, Value]], bytes]
    fast_unpack: Callable[[bytes], dict[str, Value]]

    def pack(self, values: Mapping[str, Value]) -> bytes:
        """The struct's bytes; missing or None fields are zero. Raises PACK_ERRORS on a bad value."""
        try:
            return self.fast_pack(values)
        except PACK_ERRORS:
            return self.pack_sparse(values)

    def pack_sparse(self, values: Mapping[str, Value]) -> bytes:
        """The slow path of `pack`: one field at a time, missing or None fields as zero."""
        flat: list[object] = []
        for p in self.parts:
            v = values.get(p.name)
            flat.extend(p.zero if v is None else p.flatten(v))
        return self.struct.pack(*flat)

    def unpack(self, data: bytes) -> dict[str, Value]:
        """Every field's value from exactly `struct.size` bytes."""
        return self.fast_unpack(data)


def compile_codec(slots: Sequence[Placed], size: int, place: Placer) -> Codec:
    """The codec of a struct whose fields sit at `slots` and whose sizeof is `size`."""
    compiler = _Compiler(place)
    fmt = "=" + compiler.format_members(slots, size)
    packer = struct.Struct(fmt)
    parts = tuple(compiler.part(s.name, s.type) for s in slots)
    return Codec(packer, parts, *_generate(packer, parts))


@dataclass(frozen=True, slots=True)
class _Compiler:
    place: Placer

    def format_members(self, slots: Sequence[Placed], size: int) -> str:
        out: list[str] = []
        pos = 0
        for s in slots:
            if s.offset > pos:
                out.append(f"{s.offset - pos}x")
            out.append(self.format(s.type))
            pos = s.offset + s.size
        if size > pos:
            out.append(f"{size - pos}x")
        return "".join(out)

    def format(self, ctype: CType) -> str:
        """The struct format of one C object, spanning exactly its sizeof (padding included)."""
        if isinstance(ctype, Scalar):
            return ctype.prim.struct_char
        if isinstance(ctype, String):
            return f"{ctype.length + 1}s"
        if isinstance(ctype, Time):
            return "II"
        if isinstance(ctype, Array):
            if isinstance(ctype.element, Scalar):
                return f"{ctype.count}{ctype.element.prim.struct_char}"
            return self.format(ctype.element) * ctype.count
        return self.format_members(*self.place(ctype))

    def part(self, name: str, ctype: CType) -> _Part:
        if isinstance(ctype, Scalar):
            if ctype.prim is Prim.BOOL:
                return _Part(name, ctype, (0,), _flatten_bool, _build_bool, 1)
            zero: object = 0.0 if ctype.prim.is_float else 0
            return _Part(name, ctype, (zero,), _flatten_one, _build_one, 1)
        if isinstance(ctype, String):
            return _Part(name, ctype, (b"",), _string_flattener(ctype.length), _build_string, 1)
        if isinstance(ctype, Time):
            return _Part(name, ctype, (0, 0), _flatten_time, _build_time, 2)
        if isinstance(ctype, Array):
            return self.array_part(name, ctype)
        return self.struct_part(name, ctype)

    def array_part(self, name: str, ctype: Array) -> _Part:
        count = ctype.count
        e = self.part("", ctype.element)
        zero = e.zero * count
        if isinstance(ctype.element, Scalar) and ctype.element.prim is not Prim.BOOL:
            # A shorter sequence is zero-filled, a longer one cut (robin_bridge copies min(len, max) elements).
            def flatten_scalars(v: Any) -> Sequence[object]:
                items = list(v[:count])
                if len(items) < count:
                    items.extend(e.zero * (count - len(items)))
                return items

            def build_scalars(flat: tuple[Any, ...], i: int) -> Value:
                return flat[i : i + count]

            return _Part(name, ctype, zero, flatten_scalars, build_scalars, count)

        def flatten(v: Any) -> Sequence[object]:
            out: list[object] = []
            n = len(v)
            for k in range(count):
                out.extend(e.flatten(v[k]) if k < n and v[k] is not None else e.zero)
            return out

        def build(flat: tuple[Any, ...], i: int) -> Value:
            return tuple(e.build(flat, i + k * e.width) for k in range(count))

        return _Part(name, ctype, zero, flatten, build, count * e.width)

    def struct_part(self, name: str, ctype: StructType) -> _Part:
        members = tuple(self.part(m.name, m.type) for m in ctype.members)
        zero = tuple(z for m in members for z in m.zero)
        starts: list[int] = []
        width = 0
        for m in members:
            starts.append(width)
            width += m.width

        def flatten(v: Any) -> Sequence[object]:
            out: list[object] = []
            for m in members:
                mv = v.get(m.name)
                out.extend(m.zero if mv is None else m.flatten(mv))
            return out

        def build(flat: tuple[Any, ...], i: int) -> Value:
            return {m.name: m.build(flat, i + start) for m, start in zip(members, starts, strict=True)}

        return _Part(name, ctype, zero, flatten, build, width)


def _flatten_one(v: Any) -> Sequence[object]:
    return (v,)


def _build_one(flat: tuple[Any, ...], i: int) -> Value:
    return flat[i]  # type: ignore[no-any-return]


def _flatten_bool(v: Any) -> Sequence[object]:
    return (1 if v else 0,)


def _build_bool(flat: tuple[Any, ...], i: int) -> Value:
    return bool(flat[i])


def _flatten_time(v: Any) -> Sequence[object]:
    secs, nsecs = v
    return (secs, nsecs)


def _build_time(flat: tuple[Any, ...], i: int) -> Value:
    return (flat[i], flat[i + 1])


def _string_flattener(length: int) -> _Flatten:
    # snprintf(dst, length + 1, "%s", src): at most `length` bytes, then NUL; struct's "Ns" pads with NULs.
    def flatten(v: Any) -> Sequence[object]:
        if not isinstance(v, str):
            raise TypeError(f"a STRING needs a str, not {type(v).__name__}")
        raw = v.encode("utf-8")
        if len(raw) > length:
            # Cut at a character boundary: ROS strings must stay valid UTF-8 (snprintf would cut mid-character).
            raw = raw[:length].decode("utf-8", "ignore").encode("utf-8")
        return (raw,)

    return flatten


def _build_string(flat: tuple[Any, ...], i: int) -> Value:
    raw: bytes = flat[i]
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _short() -> Any:
    raise ValueError("an array of another length: packed by the sparse path")


def _generate(
    packer: struct.Struct, parts: Sequence[_Part]
) -> tuple[Callable[[Mapping[str, Value]], bytes], Callable[[bytes], dict[str, Value]]]:
    """Generate the hot-path pack (KeyError if a field is missing) and unpack functions of one layout."""
    env: dict[str, Any] = {"_pack": packer.pack, "_unpack": packer.unpack, "_bs": _build_string, "_short": _short}
    args: list[str] = []
    items: list[str] = []
    index = 0
    for k, p in enumerate(parts):
        key = repr(p.name)
        if isinstance(p.ctype, Scalar) and p.ctype.prim is not Prim.BOOL:
            args.append(f"v[{key}]")
            items.append(f"{key}: f[{index}]")
        elif isinstance(p.ctype, Scalar):
            args.append(f"1 if v[{key}] else 0")
            items.append(f"{key}: f[{index}] != 0")
        elif (isinstance(p.ctype, Array) and isinstance(p.ctype.element, Scalar)
              and p.ctype.element.prim is not Prim.BOOL):
            # Inlined: a sequence of exactly `count` numbers packs as is; any other length (or a bad item)
            # makes struct raise and `Codec.pack` takes the sparse path, which pads or cuts per the rules.
            env[f"_b{k}"] = p.build
            args.append(f"*(_a if len(_a := v[{key}]) == {p.ctype.count} else _short())")
            items.append(f"{key}: _b{k}(f, {index})")
        elif isinstance(p.ctype, String):
            env[f"_f{k}"] = p.flatten
            args.append(f"*_f{k}(v[{key}])")
            items.append(f"{key}: _bs(f, {index})")
        else:
            env[f"_f{k}"] = p.flatten
            env[f"_b{k}"] = p.build
            args.append(f"*_f{k}(v[{key}])")
            items.append(f"{key}: _b{k}(f, {index})")
        index += p.width
    source = (
        f"def pack(v):\n    return _pack({', '.join(args)})\n"
        f"def unpack(data):\n    f = _unpack(data)\n    return {{{', '.join(items)}}}\n"
    )
    exec(compile(source, "<gatewayd.shm.packing>", "exec"), env)  # generated code: see the module docstring
    return env["pack"], env["unpack"]
