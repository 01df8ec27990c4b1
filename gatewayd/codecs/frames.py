"""Stream deframing that resyncs on garbage, and the configurable text record (`protocol: frames`).

A serial device's bytes arrive in arbitrary chunks, with line noise, truncated frames (a device reset in the
middle of one) and the tail of a frame sent before we listened. `Deframer` holds the bytes not yet used and
hands out only whole frames its subclass has checked (delimiters, length, checksum): a candidate at a start
marker is complete and good (taken), complete and bad (counted in `bad`, skipped), or incomplete (kept, unless
a complete good frame follows it: then the candidate was truncated, and is counted bad). Bytes that belong to
no good frame are counted in `junk`. It never raises, whatever it is fed, and its buffer is bounded.

A text record (`TextFormat`) is one line such as a BMS prints on its own:

    #1234,-56,SOC=87,5C\r\n       start "#", separator ",", end "\r\n", xor8 checksum "5C"
     ^^^^^^^^^^^^^^^^ body: what the checksum covers (between start and the checksum's separator)

Fields are taken from the body by position (`index`, counted from 0 after splitting at the separator, the
checksum not included) or by a regular expression whose first group is the value (`regex`).

A binary record (`BinaryFormat`) has a fixed length: start bytes, the payload, a checksum at the end
(covering the payload), and its fields at byte offsets with a wire encoding and byte order:

    AA 55 | 14 5A | FC 18 | 50 | ... | 3E      start AA 55, u16 centivolts, i16 centiamps, u8 SOC, sum8
"""

from __future__ import annotations

import enum
import math
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from gatewayd.codecs.checksums import Checksum

__all__ = ["ENCODINGS", "BinaryDeframer", "BinaryField", "BinaryFormat", "Check", "Deframer", "FieldSpec",
           "Malformed", "TextDeframer", "TextFormat", "decode_binary", "decode_record", "encode_binary",
           "encode_record"]


class Malformed(ValueError):
    """A frame that passed its framing checks but whose content cannot be decoded (too short, a bad number)."""


class Check(enum.Enum):
    """What a deframer makes of the bytes at a start marker."""

    GOOD = "good"
    BAD = "bad"
    MORE = "more"  # not complete yet


class Deframer:
    """Whole checked frames out of a byte stream; subclasses say where frames start and when one is good."""

    lookahead = True  # a complete good frame after an incomplete candidate proves the candidate truncated

    def __init__(self, max_buffer: int = 1024) -> None:
        self._buf = bytearray()
        self._max = max_buffer
        self.frames = 0  # good frames handed out
        self.bad = 0  # candidates refused: bad checksum, bad end marker or length, truncated
        self.junk = 0  # bytes dropped that were part of no good frame

    def find(self, buf: bytearray, pos: int) -> int:
        """Index of the first possible frame start at or after `pos`, or -1."""
        raise NotImplementedError

    def check(self, buf: bytearray, i: int) -> tuple[Check, int]:
        """(verdict, frame length) of the candidate starting at `i` (the length matters only when GOOD)."""
        raise NotImplementedError

    def feed(self, data: bytes | bytearray | memoryview) -> list[bytes]:
        """Every whole good frame completed by `data`, in order."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
        pos = 0
        while pos < len(buf):
            i = self.find(buf, pos)
            if i < 0:
                self.junk += len(buf) - pos
                pos = len(buf)
                break
            self.junk += i - pos
            verdict, length = self.check(buf, i)
            if verdict is Check.GOOD:
                out.append(bytes(buf[i : i + length]))
                self.frames += 1
                pos = i + length
            elif verdict is Check.BAD:
                self.bad += 1
                self.junk += 1
                pos = i + 1
            else:
                later = self._good_after(buf, i) if self.lookahead else -1
                if later < 0:
                    pos = i
                    break
                self.bad += 1
                self.junk += later - i
                pos = later
        del buf[:pos]
        if len(buf) > self._max:  # a candidate that can never complete: keep only the newest bytes
            excess = len(buf) - self._max
            self.junk += excess
            self.bad += 1
            del buf[:excess]
        return out

    def _good_after(self, buf: bytearray, i: int) -> int:
        """The next start after `i` holding a complete good frame (-1: none yet); bad ones on the way count."""
        j = self.find(buf, i + 1)
        bad = 0
        while j >= 0:
            verdict = self.check(buf, j)[0]
            if verdict is Check.GOOD:
                self.bad += bad
                return j
            bad += verdict is Check.BAD
            j = self.find(buf, j + 1)
        return -1

    def reset(self) -> None:
        """Forget buffered bytes (before a new request: a late half reply must not join the next one)."""
        self.junk += len(self._buf)
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held, waiting for the rest of a frame."""
        return len(self._buf)


# ---------------------------------------------------------------------------------------------------------------
# configurable text records


@dataclass(frozen=True, slots=True)
class TextFormat:
    """How a device delimits and checks its text records.

    `start` may be empty (a record then runs from the previous end marker); `end` is required. `checksum`
    None: unchecked. The checksum is the text after the last `checksum_separator` (default `separator`; both
    None: the last hex digits of the record), as hex digits of either case, and covers the body before it.
    """

    start: bytes
    end: bytes
    separator: bytes | None = None
    checksum: Checksum | None = None
    checksum_separator: bytes | None = None
    max_length: int = 512

    @property
    def check_separator(self) -> bytes | None:
        """Where the checksum's digits begin (None: the last 2 x width characters)."""
        return self.checksum_separator if self.checksum_separator is not None else self.separator


class TextDeframer(Deframer):
    """Records between `start` and `end`, checksum verified; yields the body (without checksum)."""

    def __init__(self, fmt: TextFormat) -> None:
        super().__init__(max_buffer=2 * fmt.max_length + len(fmt.start) + len(fmt.end))
        self.fmt = fmt
        self.lookahead = bool(fmt.start)

    def find(self, buf: bytearray, pos: int) -> int:
        if not self.fmt.start:
            return pos if pos < len(buf) else -1
        return buf.find(self.fmt.start, pos)

    def check(self, buf: bytearray, i: int) -> tuple[Check, int]:
        fmt = self.fmt
        body_at = i + len(fmt.start)
        end = buf.find(fmt.end, body_at)
        if end < 0:
            too_long = len(buf) - body_at > fmt.max_length
            return (Check.BAD if too_long else Check.MORE), 0
        if end - body_at > fmt.max_length:
            return Check.BAD, 0
        if fmt.start and buf.find(fmt.start, body_at, end) >= 0:
            return Check.BAD, 0  # another record began before this one ended: this one was cut short
        if fmt.checksum is not None and split_checksum(fmt, bytes(buf[body_at:end])) is None:
            return Check.BAD, 0
        return Check.GOOD, end + len(fmt.end) - i

    def body(self, frame: bytes) -> bytes:
        """A good frame's body: delimiters and checksum removed."""
        record = frame[len(self.fmt.start) : len(frame) - len(self.fmt.end)]
        if self.fmt.checksum is None:
            return record
        split = split_checksum(self.fmt, record)
        return split if split is not None else b""


def split_checksum(fmt: TextFormat, record: bytes) -> bytes | None:
    """The body of a record whose checksum is right, else None."""
    assert fmt.checksum is not None
    digits = 2 * fmt.checksum.width
    sep = fmt.check_separator
    if sep is None:
        body, text = record[:-digits], record[-digits:]
    else:
        at = record.rfind(sep)
        if at < 0:
            return None
        body, text = record[:at], record[at + len(sep) :]
    text = text.strip()
    if len(text) != digits:
        return None
    try:
        given = int(text, 16)
    except ValueError:
        return None
    return body if given == fmt.checksum.compute(body) else None


class Kind(enum.Enum):
    """What a text field becomes: a number, a truth value or text."""

    NUMBER = "number"
    BOOL = "bool"
    TEXT = "text"


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One value in a record: `key` to publish it under, found at `index` or by `regex` (its group 1)."""

    key: str
    kind: Kind
    index: int | None = None
    regex: re.Pattern[str] | None = None


_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"0", "false", "no", "off"})


def decode_record(fmt: TextFormat, fields: Sequence[FieldSpec], body: bytes) -> dict[str, float | int | bool | str]:
    """Every field's raw value from one record's body; Malformed if any is missing or unreadable.

    Numbers are returned unscaled (int when written as an integer, else float). Latin-1 decoding maps every
    byte to a character, so no byte sequence fails to decode.
    """
    text = body.decode("latin-1")
    parts = text.split(fmt.separator.decode("latin-1")) if fmt.separator else [text]
    out: dict[str, float | int | bool | str] = {}
    for spec in fields:
        if spec.index is not None:
            if spec.index >= len(parts):
                raise Malformed(f"{spec.key}: the record has {len(parts)} fields, none at index {spec.index}")
            raw = parts[spec.index]
        elif spec.regex is not None:
            match = spec.regex.search(text)
            if match is None or match.lastindex is None:
                raise Malformed(f"{spec.key}: {spec.regex.pattern!r} does not match")
            raw = match.group(1) or ""
        else:
            raise Malformed(f"{spec.key}: neither index nor regex")
        out[spec.key] = convert(spec, raw.strip())
    return out


def convert(spec: FieldSpec, raw: str) -> float | int | bool | str:
    """One field's text as the value its kind asks for; Malformed when it is not one."""
    if spec.kind is Kind.TEXT:
        return raw
    if spec.kind is Kind.BOOL:
        low = raw.lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
    try:
        number: float | int = int(raw, 10)
    except ValueError:
        try:
            number = float(raw)
        except ValueError:
            raise Malformed(f"{spec.key}: {raw[:20]!r} is not a number") from None
        if not math.isfinite(number):
            raise Malformed(f"{spec.key}: {raw[:20]!r} is not a finite number") from None
    if spec.kind is Kind.BOOL:
        return number != 0
    return number


def encode_record(fmt: TextFormat, parts: Sequence[str]) -> bytes:
    """A whole record carrying `parts` (joined by the separator), with its checksum: what a device sends."""
    sep = fmt.separator or b""
    body = sep.join(p.encode("latin-1") for p in parts)
    tail = b""
    if fmt.checksum is not None:
        tail = (fmt.check_separator or b"") + fmt.checksum.hex(body).encode("ascii")
    return fmt.start + body + tail + fmt.end


# ---------------------------------------------------------------------------------------------------------------
# configurable binary records


# Wire encodings of binary fields: name -> struct format character.
ENCODINGS = {"int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i", "uint32": "I", "int64": "q",
             "uint64": "Q", "float32": "f", "float64": "d"}


@dataclass(frozen=True, slots=True)
class BinaryFormat:
    """A fixed-length binary record: `start` bytes, then the payload, then the checksum (if any).

    `length` counts the whole record, start and checksum included. The checksum covers the bytes between
    `start` and itself and is sent `checksum_order` first ("big": high byte first; CRC-16/MODBUS devices
    usually send "little").
    """

    start: bytes
    length: int
    checksum: Checksum | None = None
    checksum_order: str = "big"

    @property
    def check_width(self) -> int:
        """Bytes the checksum takes at the end."""
        return self.checksum.width if self.checksum is not None else 0


@dataclass(frozen=True, slots=True)
class BinaryField:
    """One value in a binary record: `count` values of `encoding` from byte `offset` (from the record's
    first byte), `byte_order` "big" or "little"."""

    key: str
    offset: int
    encoding: str
    byte_order: str = "big"
    count: int = 1

    @property
    def size(self) -> int:
        """Bytes it occupies."""
        return struct.calcsize("<" + ENCODINGS[self.encoding]) * self.count


class BinaryDeframer(Deframer):
    """Fixed-length records at their start bytes, checksum verified; yields whole records."""

    def __init__(self, fmt: BinaryFormat) -> None:
        super().__init__(max_buffer=4 * fmt.length)
        self.fmt = fmt

    def find(self, buf: bytearray, pos: int) -> int:
        return buf.find(self.fmt.start, pos)

    def check(self, buf: bytearray, i: int) -> tuple[Check, int]:
        fmt = self.fmt
        if len(buf) - i < fmt.length:
            return Check.MORE, 0
        if fmt.checksum is not None:
            end = i + fmt.length - fmt.check_width
            given = int.from_bytes(buf[end : i + fmt.length], "little" if fmt.checksum_order == "little" else "big")
            if given != fmt.checksum.compute(memoryview(buf)[i + len(fmt.start) : end]):
                return Check.BAD, 0
        return Check.GOOD, fmt.length


def decode_binary(fields: Sequence[BinaryField], frame: bytes) -> dict[str, float | int | tuple[float | int, ...]]:
    """Every field's raw value(s) from one whole record (a tuple for count > 1); Malformed for a NaN."""
    out: dict[str, float | int | tuple[float | int, ...]] = {}
    for f in fields:
        order = "<" if f.byte_order == "little" else ">"
        values = struct.unpack_from(f"{order}{f.count}{ENCODINGS[f.encoding]}", frame, f.offset)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise Malformed(f"{f.key}: not a finite number")
        out[f.key] = values if f.count > 1 else values[0]
    return out


def encode_binary(fmt: BinaryFormat, payload: bytes) -> bytes:
    """A whole record around `payload` (padded with zeros to fit), with its checksum: what a device sends."""
    room = fmt.length - len(fmt.start) - fmt.check_width
    if len(payload) > room:
        raise ValueError(f"the payload has {len(payload)} bytes, the record room for {room}")
    body = payload.ljust(room, b"\0")
    tail = b""
    if fmt.checksum is not None:
        value = fmt.checksum.compute(body)
        tail = value.to_bytes(fmt.check_width, "little" if fmt.checksum_order == "little" else "big")
    return fmt.start + body + tail
