"""Raw CAN frames <-> DBC signal values: one decoder and one encoder generated per message, built once.

A classic CAN frame carries 0..8 data bytes. A DBC signal is a bit field of it, in one of two orders:

    little-endian (Intel, `@1`): `start` is the least significant bit, counted from bit 0 of byte 0 upward;
        the field is `(int.from_bytes(data, "little") >> start) & mask`.
    big-endian (Motorola, `@0`): `start` is the *most* significant bit in the DBC's sawtooth numbering
        (byte 0 holds bits 7..0, byte 1 bits 15..8, ...); counted in network order (bit 0 = the first bit on
        the wire, the top bit of byte 0) the MSB sits at `8 * (start // 8) + 7 - start % 8`, and the field is
        `(int.from_bytes(data, "big") >> (8 * length - msb - bits)) & mask`.

Signed fields are two's complement (`((raw ^ sign) - sign)`); float signals (`SIG_VALTYPE_`) reinterpret the
32 or 64 raw bits as IEEE 754. The physical value is `raw * scale + offset`, computed exactly as cantools
does, so both agree bit for bit (property-tested); choices are not decoded (segments hold numbers). A
multiplexed message decodes its multiplexer first and then the signals of that multiplexer value only.

Why generated code: cantools' generic `decode_message` goes through bitstruct, a dict per byte order and a
conversion call per signal, tens of µs per frame; a saturated 1 Mbit/s bus brings 7,400 frames a second
(docs/performance.md). The function generated here is two `int.from_bytes` and one shift-and-mask expression
per signal. Signal names enter the source only as `repr()` literals, numbers as `repr()` of ints and floats
(which round-trips them exactly). Messages the generator does not handle (nested multiplexing, containers)
fall back to cantools' own decode and encode, with the same interface. Pure: no IO, no clock.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from gatewayd.errors import EncodeError, FrameError
from gatewayd.model import Value

__all__ = ["MessageCodec", "compile_message", "point_key"]

Decoded = dict[str, int | float]
Decoder = Callable[[bytes | bytearray], Decoded]  # python-can's Message.data is a bytearray
Encoder = Callable[[Mapping[str, Value]], bytes]

_FLOATS = {32: struct.Struct("<f"), 64: struct.Struct("<d")}


def point_key(message: str, signal: str) -> str:
    """The `Point.key` of a DBC signal: `Message.Signal`."""
    return f"{message}.{signal}"


@dataclass(frozen=True, slots=True)
class MessageCodec:
    """One DBC message, compiled: `decode(data)` gives the values by point key (FrameError on a wrong length
    or an unknown multiplexer value); `encode(values)` takes every signal's physical value by point key and
    gives the frame's bytes (EncodeError when a value does not fit its bits). `generated` is False for the
    cantools fallback."""

    name: str
    frame_id: int
    extended: bool
    length: int
    keys: tuple[str, ...]
    multiplexed: bool
    decode: Decoder
    encode: Encoder
    generated: bool


def compile_message(message: Any) -> MessageCodec:
    """The codec of a cantools `Message` (from a loaded DBC): generated code where possible, else cantools."""
    keys = tuple(point_key(message.name, s.name) for s in message.signals)
    multiplexed = bool(message.is_multiplexed())
    generated = _generatable(message)
    if generated:
        decode, encode = _generate(message)
    else:
        decode, encode = _fallback(message)
    return MessageCodec(message.name, int(message.frame_id), bool(message.is_extended_frame), int(message.length),
                        keys, multiplexed, decode, encode, generated)


def _generatable(message: Any) -> bool:
    """Plain messages, and messages with one top-level multiplexer whose multiplexed signals are not
    multiplexers themselves; float signals only of 32 or 64 bits; finite, nonzero scales."""
    if getattr(message, "is_container", False):
        return False
    muxes = [s for s in message.signals if s.is_multiplexer]
    if len(muxes) > 1 or any(m.multiplexer_ids for m in muxes):
        return False
    for s in message.signals:
        if s.is_float and s.length not in _FLOATS:
            return False
        if not (math.isfinite(s.scale) and math.isfinite(s.offset)) or s.scale == 0:
            return False
    return True


# ---------------------------------------------------------------------------------------------------------------
# source generation


def _literal(number: object) -> str:
    if type(number) not in (int, float):
        raise TypeError(f"unexpected number {number!r}")
    return repr(number)


def _scaling(signal: Any) -> tuple[object, object]:
    """(scale, offset) as cantools applies them: identity for 1/0, ints when both are integral."""
    scale, offset = signal.scale, signal.offset
    if scale == 1 and offset == 0:
        return 1, 0
    integral = not signal.is_float and float(scale).is_integer() and float(offset).is_integer()
    return (int(scale), int(offset)) if integral else (scale, offset)


def _raw_expr(signal: Any, length: int) -> str:
    """The raw value of a signal from `v` (the data as a little-endian int) or `b` (as a big-endian int)."""
    mask = (1 << signal.length) - 1
    if signal.byte_order == "little_endian":
        shifted = f"(v >> {signal.start})" if signal.start else "v"
    else:
        msb = 8 * (signal.start // 8) + 7 - signal.start % 8
        shift = 8 * length - msb - signal.length
        shifted = f"(b >> {shift})" if shift else "b"
    raw = f"({shifted} & {mask:#x})"
    if signal.is_float:
        return f"_f{signal.length}.unpack({raw}.to_bytes({signal.length // 8}, 'little'))[0]"
    if signal.is_signed:
        sign = 1 << (signal.length - 1)
        return f"(({raw} ^ {sign:#x}) - {sign:#x})"
    return raw


def _value_expr(signal: Any, length: int) -> str:
    raw = _raw_expr(signal, length)
    scale, offset = _scaling(signal)
    expr = raw if scale == 1 and type(scale) is int else f"{raw} * {_literal(scale)}"
    if offset == 0 and type(offset) is int:
        return expr
    assert isinstance(offset, int | float)
    return f"{expr} - {_literal(-offset)}" if offset < 0 else f"{expr} + {_literal(offset)}"


def _items(signals: list[Any], prefix: str, length: int) -> list[str]:
    return [f"{point_key(prefix, s.name)!r}: {_value_expr(s, length)}" for s in signals]


def _decode_source(message: Any) -> str:
    length = int(message.length)
    mux = next((s for s in message.signals if s.is_multiplexer), None)
    plain = [s for s in message.signals if not s.multiplexer_ids]
    lines = [
        "def decode(data):",
        f"    if len(data) != {length}:",
        "        raise _wrong(len(data))",
        "    v = int.from_bytes(data, 'little')",
    ]
    if any(s.byte_order == "big_endian" for s in message.signals):
        lines.append("    b = int.from_bytes(data, 'big')")
    if mux is None:
        lines.append(f"    return {{{', '.join(_items(plain, message.name, length))}}}")
        return "\n".join(lines) + "\n"
    lines.append(f"    m = {_raw_expr(mux, length)}")
    lines.append(f"    out = {{{', '.join(_items(plain, message.name, length))}}}")
    by_id: dict[int, list[Any]] = {}
    for s in message.signals:
        for mux_id in s.multiplexer_ids or ():
            by_id.setdefault(int(mux_id), []).append(s)
    keyword = "if"
    for mux_id, signals in sorted(by_id.items()):
        lines.append(f"    {keyword} m == {mux_id}:")
        lines.append(f"        out.update({{{', '.join(_items(signals, message.name, length))}}})")
        keyword = "elif"
    lines.append("    else:" if by_id else "    if False:")
    lines.append("        raise _unknown_mux(m)")
    lines.append("    return out")
    return "\n".join(lines) + "\n"


def _encode_source(message: Any) -> str:
    """Every signal's raw value from its physical one (cantools' own conversion), range-checked, or-ed in."""
    length = int(message.length)
    lines = ["def encode(values):", "    v = 0", "    b = 0"]
    for k, s in enumerate(message.signals):
        mask = (1 << s.length) - 1
        key = repr(point_key(message.name, s.name))
        if s.is_float:
            lines.append(f"    r = int.from_bytes(_f{s.length}.pack(_raw{k}(values[{key}])), 'little')")
        else:
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, mask)
            lines.append(f"    r = _raw{k}(values[{key}])")
            lines.append(f"    if not {lo} <= r <= {hi}:")
            lines.append(f"        raise _range({key}, values[{key}], r)")
        if s.byte_order == "little_endian":
            lines.append(f"    v |= (r & {mask:#x}) << {s.start}")
        else:
            msb = 8 * (s.start // 8) + 7 - s.start % 8
            lines.append(f"    b |= (r & {mask:#x}) << {8 * length - msb - s.length}")
    lines.append(f"    return (v | int.from_bytes(b.to_bytes({length}, 'big'), 'little')).to_bytes({length}, 'little')")
    return "\n".join(lines) + "\n"


def _generate(message: Any) -> tuple[Decoder, Encoder]:
    length = int(message.length)
    name = message.name

    def wrong(got: int) -> FrameError:
        return FrameError(f"{name}: {got} data bytes, the DBC says {length}")

    def unknown_mux(got: int) -> FrameError:
        return FrameError(f"{name}: multiplexer value {got} is not in the DBC")

    def out_of_range(key: str, value: object, raw: object) -> EncodeError:
        return EncodeError(f"{key}: {value!r} (raw {raw!r}) does not fit the signal's bits")

    env: dict[str, Any] = {"_wrong": wrong, "_unknown_mux": unknown_mux, "_range": out_of_range,
                           "_f32": _FLOATS[32], "_f64": _FLOATS[64]}
    for k, s in enumerate(message.signals):
        env[f"_raw{k}"] = s.conversion.numeric_scaled_to_raw
    source = _decode_source(message)
    if not message.is_multiplexed():
        source += _encode_source(message)
    exec(compile(source, f"<gatewayd.codecs.dbc {name}>", "exec"), env)  # generated code: see the module docstring
    decode: Decoder = env["decode"]
    encode: Encoder = env.get("encode") or _fallback(message)[1]
    return decode, encode


def _fallback(message: Any) -> tuple[Decoder, Encoder]:
    """cantools' generic decode and encode behind the same interface (strict length, point keys)."""
    from cantools.database import DecodeError
    from cantools.database import EncodeError as CantoolsEncodeError

    prefix = f"{message.name}."
    length = int(message.length)
    names = {point_key(message.name, s.name): s.name for s in message.signals}

    def decode(data: bytes | bytearray) -> Decoded:
        if len(data) != length:
            raise FrameError(f"{message.name}: {len(data)} data bytes, the DBC says {length}")
        try:
            values = message.decode(bytes(data), decode_choices=False, scaling=True)
        except DecodeError as exc:
            raise FrameError(f"{message.name}: {exc}") from exc
        return {prefix + k: v for k, v in values.items()}

    def encode(values: Mapping[str, Value]) -> bytes:
        given = {names[k]: v for k, v in values.items() if k in names}
        try:
            return bytes(message.encode(given, scaling=True, padding=False, strict=False))
        except (CantoolsEncodeError, KeyError, ValueError, TypeError) as exc:
            raise EncodeError(f"{message.name}: {exc}") from exc

    return decode, encode
