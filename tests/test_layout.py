"""Segment struct layouts: Python's offsets, sizes and packed bytes against gcc's, over many generated structs."""

from __future__ import annotations

import dataclasses
import platform
import struct
import subprocess
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gatewayd.codegen.header import render_header
from gatewayd.errors import SegmentError
from gatewayd.model import (
    Array,
    Config,
    CType,
    Device,
    Direction,
    Field,
    GatewaySettings,
    Member,
    Prim,
    Scalar,
    String,
    StructType,
    Time,
)
from gatewayd.model import Segment as SegmentSpec
from gatewayd.shm.layout import (
    HASH_PREFIX,
    Layout,
    canonical,
    check_abi,
    fnv1a64,
    layout_of,
    leaves,
    size_align,
)
from tests import cpeer

needs_gcc = pytest.mark.skipif(not cpeer.gcc_available(), reason="gcc is needed to compare with the compiler")

# ---------------------------------------------------------------------------------------------------------------
# generated structs

SCALARS = st.sampled_from([Scalar(p) for p in Prim])
ELEMENTARY = st.one_of(SCALARS, st.builds(String, st.integers(1, 12)), st.just(Time()))


def named(members: Sequence[Member]) -> StructType:
    """A struct type named after its content: equal content, equal name; different content, different name."""
    return StructType(f"gwt_{zlib.crc32(repr(members).encode()):08x}", tuple(members))


def members_of(element: st.SearchStrategy[CType]) -> st.SearchStrategy[tuple[Member, ...]]:
    return st.lists(element, min_size=1, max_size=6).map(
        lambda types: tuple(Member(f"m{i}", t) for i, t in enumerate(types))
    )


def arrays(element: st.SearchStrategy[CType]) -> st.SearchStrategy[CType]:
    return st.builds(lambda e, low, n: Array(e, low, low + n - 1), element, st.integers(-2, 3), st.integers(1, 4))


TYPES: st.SearchStrategy[CType] = st.recursive(
    ELEMENTARY,
    lambda inner: st.one_of(arrays(inner), members_of(inner).map(named)),
    max_leaves=12,
)


@st.composite
def segments(draw: st.DrawFn, index: int = 0) -> SegmentSpec:
    types = draw(st.lists(TYPES, min_size=1, max_size=8))
    return SegmentSpec(f"gwt_seg{index}", Direction.TO_ROS, tuple(Field(f"f{i}", t) for i, t in enumerate(types)))


@st.composite
def batches(draw: st.DrawFn) -> list[SegmentSpec]:
    count = draw(st.integers(1, 12))
    return [draw(segments(i)) for i in range(count)]


def value_of(ctype: CType) -> st.SearchStrategy[Any]:
    """Any value the type can hold exactly (strings may be longer: they are cut)."""
    if isinstance(ctype, Scalar):
        p = ctype.prim
        if p is Prim.BOOL:
            return st.booleans()
        if p is Prim.REAL:
            return st.floats(width=32, allow_nan=False)
        if p is Prim.LREAL:
            return st.floats(allow_nan=False)
        low, high = p.int_range
        return st.integers(low, high)
    if isinstance(ctype, String):
        return st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E), max_size=ctype.length + 4)
    if isinstance(ctype, Time):
        return st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))
    if isinstance(ctype, Array):
        return st.lists(value_of(ctype.element), max_size=ctype.count + 1).map(tuple)
    return st.fixed_dictionaries({}, optional={m.name: value_of(m.type) for m in ctype.members})


def values_of(spec: SegmentSpec) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({}, optional={f.name: value_of(f.type) for f in spec.fields})


def expected(ctype: CType, value: Any) -> Any:
    """What unpack(pack(value)) must give: zero-filled, strings cut to n bytes, arrays cut or padded."""
    if isinstance(ctype, Scalar):
        if value is None:
            return False if ctype.prim is Prim.BOOL else (0.0 if ctype.prim.is_float else 0)
        return value
    if isinstance(ctype, String):
        return (value or "").encode()[: ctype.length].decode()
    if isinstance(ctype, Time):
        return value if value is not None else (0, 0)
    if isinstance(ctype, Array):
        items = list(value or ())[: ctype.count]
        items += [None] * (ctype.count - len(items))
        return tuple(expected(ctype.element, v) for v in items)
    return {m.name: expected(m.type, (value or {}).get(m.name)) for m in ctype.members}


def leaf_values(ctype: CType, value: Any) -> list[Any]:
    """An expected() value flattened in leaves() order, Time as its two members."""
    if isinstance(ctype, (Scalar, String)):
        return [value]
    if isinstance(ctype, Time):
        return list(value)
    if isinstance(ctype, Array):
        return [x for item in value for x in leaf_values(ctype.element, item)]
    return [x for m in ctype.members for x in leaf_values(m.type, value[m.name])]


# ---------------------------------------------------------------------------------------------------------------
# the compiler's view


def config_of(specs: Sequence[SegmentSpec]) -> Config:
    return Config(Path("generated.yaml"), GatewaySettings(), (), (Device("dev", "bus", 1, 0.1, tuple(specs)),))


_FORMATS = {Prim.REAL: ("%.9g", "double"), Prim.LREAL: ("%.17g", "double")}


def c_program(specs: Sequence[SegmentSpec], blobs: Sequence[bytes]) -> str:
    """Print sizeof/_Alignof of every struct, offsetof/sizeof of every leaf, and each leaf's value in a blob."""
    lines = ['#include "segments.h"', "#include <stdio.h>", "#include <string.h>", "int main(void) {"]
    for spec, blob in zip(specs, blobs, strict=True):
        t = f"struct {spec.name}"
        data = ", ".join(str(b) for b in blob)
        lines.append(f"  {{ static const unsigned char blob[] = {{{data}}}; {t} s; memcpy(&s, blob, sizeof s);")
        lines.append(f'  printf("{spec.name} size %zu %zu\\n", sizeof({t}), _Alignof({t}));')
        for leaf in leaves(layout_of(spec)):
            at = f"offsetof({t}, {leaf.path}), sizeof(s.{leaf.path})"
            where = f'printf("{spec.name} {leaf.path} %zu %zu ", {at});'
            if isinstance(leaf.type, String):
                show = f'printf("[%s]\\n", s.{leaf.path});'
            elif leaf.type.prim.is_float:
                fmt, cast = _FORMATS[leaf.type.prim]
                show = f'printf("{fmt}\\n", ({cast})s.{leaf.path});'
            elif leaf.type.prim.is_signed:
                show = f'printf("%lld\\n", (long long)s.{leaf.path});'
            else:
                show = f'printf("%llu\\n", (unsigned long long)s.{leaf.path});'
            lines.append(f"  {where} {show}")
        lines.append("  }")
    lines += ["  return 0;", "}", ""]
    return "\n".join(lines)


def compile_and_run(tmp: Path, specs: Sequence[SegmentSpec], blobs: Sequence[bytes]) -> list[str]:
    (tmp / "segments.h").write_text(render_header(config_of(specs)))
    (tmp / "probe.c").write_text(c_program(specs, blobs))
    exe = tmp / "probe"
    cc = ["gcc", "-std=c11", "-Wall", "-Werror", "-Wno-overflow", "-O0", str(tmp / "probe.c"), "-o", str(exe)]
    built = subprocess.run(cc, capture_output=True, text=True, timeout=60, check=False)
    assert built.returncode == 0, built.stderr[:4000]
    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=30, check=True).stdout.splitlines()


def same_value(leaf_type: Scalar | String, printed: str, value: Any) -> bool:
    if isinstance(leaf_type, String):
        return printed == f"[{value}]"
    if leaf_type.prim is Prim.REAL:
        return struct.pack("=f", float(printed)) == struct.pack("=f", value)
    if leaf_type.prim is Prim.LREAL:
        return float(printed) == value
    return int(printed) == int(value)


@needs_gcc
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(specs=batches(), data=st.data())
def test_layout_matches_gcc(tmp_path_factory: pytest.TempPathFactory, specs: list[SegmentSpec], data: Any) -> None:
    """For random nested structs, gcc's sizeof/alignof/offsetof and its reading of our packed bytes equal ours."""
    tmp = tmp_path_factory.mktemp("probe")
    values = [data.draw(values_of(s)) for s in specs]
    layouts = [layout_of(s) for s in specs]
    out = iter(compile_and_run(tmp, specs, [lay.pack(v) for lay, v in zip(layouts, values, strict=True)]))
    for spec, lay, vals in zip(specs, layouts, values, strict=True):
        assert next(out) == f"{spec.name} size {lay.size} {lay.align}"
        want = [x for f in spec.fields for x in leaf_values(f.type, expected(f.type, vals.get(f.name)))]
        for leaf, value in zip(leaves(lay), want, strict=True):
            name, path, offset, size, printed = next(out).split(" ", 4)
            assert (name, path, int(offset), int(size)) == (spec.name, leaf.path, leaf.offset, leaf.size)
            assert same_value(leaf.type, printed, value), (leaf, printed, value)
    assert next(out, None) is None


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_pack_unpack_round_trip(data: Any) -> None:
    """unpack(pack(v)) gives v back, with missing fields zero, strings cut to n bytes and arrays to n items."""
    spec = data.draw(segments())
    lay = layout_of(spec)
    values = data.draw(values_of(spec))
    packed = lay.pack(values)
    assert len(packed) == lay.size
    assert lay.unpack(packed) == {f.name: expected(f.type, values.get(f.name)) for f in spec.fields}


@settings(max_examples=100, deadline=None)
@given(spec=segments())
def test_layout_rules(spec: SegmentSpec) -> None:
    """Fields in order, each at a multiple of its alignment, no overlap, size a multiple of the alignment."""
    lay = layout_of(spec)
    end = 0
    for slot in lay.slots:
        size, align = size_align(slot.type)
        assert slot.offset % align == 0 and slot.offset >= end and slot.size == size
        end = slot.offset + slot.size
    assert lay.size % lay.align == 0 and lay.size - end < lay.align
    assert lay.align == max(size_align(f.type)[1] for f in spec.fields)


# ---------------------------------------------------------------------------------------------------------------
# fixed cases


def example() -> Layout:
    spec = SegmentSpec(
        "conveyor_state",
        Direction.TO_ROS,
        (
            Field("part_present", Scalar(Prim.BOOL)),
            Field("belt_speed", Scalar(Prim.REAL)),
            Field("parts_count", Scalar(Prim.UDINT)),
            Field("temperature", Scalar(Prim.LREAL)),
            Field("label", String(16)),
        ),
    )
    return layout_of(spec)


def test_issue_example_layout() -> None:
    """The issue's conveyor_state: LREAL aligned to 8, STRING[16] as char[17], size rounded to 48."""
    lay = example()
    assert [(s.name, s.offset, s.size) for s in lay.slots] == [
        ("part_present", 0, 1),
        ("belt_speed", 4, 4),
        ("parts_count", 8, 4),
        ("temperature", 16, 8),
        ("label", 24, 17),
    ]
    assert (lay.size, lay.align) == (48, 8)


def test_layout_hash_worked_example() -> None:
    """The canonical string and FNV-1a 64 hash given in docs/segments.md are what the code computes."""
    lay = example()
    text = canonical(lay.slots, lay.size)
    assert text == (
        "gwlayout1;48{part_present:BOOL@0+1;belt_speed:REAL@4+4;parts_count:UDINT@8+4;"
        "temperature:LREAL@16+8;label:STRING[16]@24+17}"
    )
    assert text.startswith(HASH_PREFIX)
    assert lay.hash == fnv1a64(text.encode()) == 0x8F3B772C2CD07820
    assert fnv1a64(b"") == 0xCBF29CE484222325 and fnv1a64(b"a") == 0xAF63DC4C8601EC8C  # FNV's test vectors
    docs = Path(__file__).parent.parent / "docs" / "segments.md"
    assert text in docs.read_text() and "0x8f3b772c2cd07820" in docs.read_text()


def test_hash_changes_with_names_types_and_offsets() -> None:
    """Renaming a field, changing its type or moving it changes the hash; the segment's name does not."""
    base = example()
    spec = SegmentSpec("other_name", Direction.TO_DEVICE, tuple(Field(s.name, s.type) for s in base.slots))
    assert layout_of(spec).hash == base.hash
    renamed = dataclasses_replace_field(spec, 0, name="present")
    retyped = dataclasses_replace_field(spec, 1, type=Scalar(Prim.DINT))
    moved = SegmentSpec("x", Direction.TO_ROS, spec.fields[::-1])
    assert len({base.hash, layout_of(renamed).hash, layout_of(retyped).hash, layout_of(moved).hash}) == 4


def dataclasses_replace_field(spec: SegmentSpec, index: int, **changes: Any) -> SegmentSpec:
    fields = list(spec.fields)
    fields[index] = dataclasses.replace(fields[index], **changes)
    return dataclasses.replace(spec, fields=tuple(fields))


def test_time_is_two_uint32_aligned_to_4() -> None:
    """ROS time is {uint32 secs; uint32 nsecs}: 8 bytes aligned to 4, so it packs right after a BOOL+pad."""
    spec = SegmentSpec("t", Direction.TO_ROS, (Field("b", Scalar(Prim.BOOL)), Field("stamp", Time())))
    lay = layout_of(spec)
    assert (lay.slot("stamp").offset, lay.size, lay.align) == (4, 12, 4)
    assert lay.unpack(lay.pack({"stamp": (3, 4)})) == {"b": False, "stamp": (3, 4)}


def test_strings_are_cut_and_nul_terminated_like_snprintf() -> None:
    """A too-long string keeps at most n bytes and a NUL, cut at a character boundary (ROS strings are UTF-8)."""
    spec = SegmentSpec("s", Direction.TO_ROS, (Field("s", String(4)),))
    lay = layout_of(spec)
    assert lay.pack({"s": "abcdefgh"}) == b"abcd\0"
    assert lay.pack({"s": "ab"}) == b"ab\0\0\0"
    assert lay.pack({"s": "aé€"}) == "aé".encode() + b"\0\0"  # the 3-byte € does not fit: dropped whole
    assert lay.unpack(lay.pack({"s": "aé€"}))["s"] == "aé"


def test_bad_values_name_the_field() -> None:
    """A value the C type cannot hold is a ValueError naming the field and the type."""
    lay = example()
    with pytest.raises(ValueError, match=r"conveyor_state\.parts_count: cannot store -1 as UDINT"):
        lay.pack({"parts_count": -1})
    with pytest.raises(ValueError, match=r"conveyor_state\.label: cannot store 5 as STRING\[16\]"):
        lay.pack({"label": 5})
    assert lay.pack({"part_present": None}) == bytes(48)


def test_this_host_abi_is_accepted() -> None:
    """x86_64/aarch64/armhf align double to 8 in structs: check_abi accepts this host."""
    assert struct.calcsize("@cd") == 16
    check_abi()


def test_i386_abi_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """On an i386-style ABI (double aligned to 4 in structs) segments are refused with a SegmentError."""
    monkeypatch.setattr(platform, "machine", lambda: "i686")
    with pytest.raises(SegmentError, match="aligns 8-byte types differently"):
        check_abi()


def test_nested_struct_and_arrays_pack_where_c_puts_them() -> None:
    """Arrays of structs and structs with arrays inline their padding: element stride is the struct's size."""
    point = StructType("pt", (Member("x", Scalar(Prim.LREAL)), Member("ok", Scalar(Prim.BOOL))))
    spec = SegmentSpec("n", Direction.TO_ROS, (Field("c", Scalar(Prim.CHAR)), Field("pts", Array(point, 1, 2))))
    lay = layout_of(spec)
    assert [(leaf.path, leaf.offset) for leaf in leaves(lay)] == [
        ("c", 0),
        ("pts[0].x", 8),
        ("pts[0].ok", 16),
        ("pts[1].x", 24),
        ("pts[1].ok", 32),
    ]
    packed = lay.pack({"pts": ({"x": 1.0}, {"ok": True})})
    assert struct.unpack_from("=d", packed, 8) == (1.0,) and packed[32] == 1 and lay.size == 40
