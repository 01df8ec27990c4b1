"""Raw Modbus values <-> 16-bit register words: integer, float, string and bit encodings, byte and word order.

Pure functions, no IO. The Modbus convention is the default: big-endian bytes, big-endian words.

    float32 1.0 = 0x3F800000     word_order big:    [0x3F80, 0x0000]   ("ABCD")
                                 word_order little: [0x0000, 0x3F80]   ("CDAB")
                                 byte_order little: [0x803F, 0x0000]   ("BADC")
    string "AB" (count 2)        byte_order big:    [0x4142, 0x0000]   (high byte first, NUL padded)

Strings are Latin-1 (IEC STRING is single-byte), two characters per register; word order does not apply.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Literal

from gatewayd.errors import EncodeError
from gatewayd.model import Encoding, Order, Register

STRING_CHARSET = "latin-1"

_STRUCT_FORMAT: dict[Encoding, str] = {
    Encoding.INT16: "h",
    Encoding.UINT16: "H",
    Encoding.INT32: "i",
    Encoding.UINT32: "I",
    Encoding.INT64: "q",
    Encoding.UINT64: "Q",
    Encoding.FLOAT32: "f",
    Encoding.FLOAT64: "d",
}
_PACKERS = {enc: struct.Struct(">" + fmt) for enc, fmt in _STRUCT_FORMAT.items()}


def _byteorder(register: Register) -> Literal["big", "little"]:
    return "big" if register.byte_order is Order.BIG else "little"


def encoding_range(encoding: Encoding) -> tuple[int, int]:
    """Inclusive raw range of an integer encoding (BIT is 0..1); floats and strings raise ValueError."""
    if encoding is Encoding.BIT:
        return 0, 1
    if encoding.is_float or encoding is Encoding.STRING:
        raise ValueError(f"{encoding.value} is not an integer encoding")
    bits = 16 * encoding.words
    if encoding.value.startswith("u"):
        return 0, (1 << bits) - 1
    return -(1 << (bits - 1)), (1 << (bits - 1)) - 1


def pack_raw(register: Register, raw: int | float | str | bool) -> tuple[int, ...]:
    """One raw (unscaled) value as register words per the register's encoding and byte/word order.

    Raises EncodeError when the value does not fit the encoding (out of range, float32 overflow, a string
    that is not Latin-1). Strings are truncated to `register.count` registers and NUL padded. For BIT on a
    register with `bit` set, the result is the word with only that bit set or clear (a mask, not a
    read-modify-write).
    """
    encoding = register.encoding
    if encoding is Encoding.BIT:
        if isinstance(raw, str):
            raise EncodeError(f"a bit cannot hold the string {raw!r}")
        flag = bool(raw)
        if register.table.is_bits or register.bit is None:
            return (int(flag),)
        return ((1 << register.bit) if flag else 0,)
    if encoding is Encoding.STRING:
        if not isinstance(raw, str):
            raise EncodeError(f"a string register holds text, not {raw!r}")
        return _string_words(raw, register)
    if isinstance(raw, str):
        raise EncodeError(f"{encoding.value} cannot hold the string {raw!r}")
    if encoding.is_float:
        try:
            data = _PACKERS[encoding].pack(float(raw))
        except OverflowError:
            raise EncodeError(f"{raw!r} does not fit {encoding.value}") from None
        return _words_of(data, register)
    if isinstance(raw, float):
        if not raw.is_integer():
            raise EncodeError(f"{encoding.value} needs an integer, not {raw!r}")
        raw = int(raw)
    low, high = encoding_range(encoding)
    if not low <= raw <= high:
        raise EncodeError(f"{raw} does not fit {encoding.value} ({low}..{high})")
    return _words_of(_PACKERS[encoding].pack(raw), register)


def unpack_raw(register: Register, words: Sequence[int]) -> int | float | str | bool:
    """The raw (unscaled) value in these words, the inverse of `pack_raw`.

    BIT gives a bool (a coil, `bit` of a register, or a register without `bit`: nonzero); integer
    encodings an int, float encodings a float, STRING the text with trailing NULs stripped.
    """
    encoding = register.encoding
    if encoding is Encoding.BIT:
        word = words[0]
        if register.table.is_bits or register.bit is None:
            return word != 0
        return bool((word >> register.bit) & 1)
    if encoding is Encoding.STRING:
        return string_of(words[: register.count], register)
    n = encoding.words
    if len(words) < n:
        raise ValueError(f"{encoding.value} needs {n} registers, got {len(words)}")
    value: int | float = _PACKERS[encoding].unpack(_bytes_of(words[:n], register))[0]
    return value


def _words_of(data: bytes, register: Register) -> tuple[int, ...]:
    # `data` is big-endian: the most significant word first.
    byteorder = _byteorder(register)
    words = [int.from_bytes(data[i : i + 2], byteorder) for i in range(0, len(data), 2)]
    if register.word_order is Order.LITTLE:
        words.reverse()
    return tuple(words)


def _bytes_of(words: Sequence[int], register: Register) -> bytes:
    byteorder = _byteorder(register)
    try:
        chunks = [w.to_bytes(2, byteorder) for w in words]
    except OverflowError:
        raise ValueError(f"not 16-bit registers: {list(words)}") from None
    if register.word_order is Order.LITTLE:
        chunks.reverse()
    return b"".join(chunks)


def _string_words(text: str, register: Register) -> tuple[int, ...]:
    try:
        data = text.encode(STRING_CHARSET)
    except UnicodeEncodeError:
        raise EncodeError(f"{text!r} is not {STRING_CHARSET} text") from None
    size = 2 * register.count
    data = data[:size].ljust(size, b"\0")
    byteorder = _byteorder(register)
    return tuple(int.from_bytes(data[i : i + 2], byteorder) for i in range(0, size, 2))


def string_of(words: Sequence[int], register: Register) -> str:
    """The text in these words (two characters per register), trailing NULs stripped."""
    byteorder = _byteorder(register)
    try:
        data = b"".join(w.to_bytes(2, byteorder) for w in words)
    except OverflowError:
        raise ValueError(f"not 16-bit registers: {list(words)}") from None
    return data.rstrip(b"\0").decode(STRING_CHARSET)
