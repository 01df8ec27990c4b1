"""Modbus RTU framing: CRC-16/MODBUS, PDU <-> ADU, frame lengths, and frame splitters that resync on garbage.

An RTU frame (ADU) on the line, one character per byte, frames separated by at least 3.5 characters of
silence (Modbus over serial line v1.02, 2.5.1):

    +------+-----------------------------+---------+---------+
    | unit | PDU: function, data...      | CRC low | CRC high|
    +------+-----------------------------+---------+---------+
     1 byte  1..253 bytes                  CRC-16/MODBUS of unit + PDU, low byte first

Unit 0 is the broadcast address: every slave acts on a broadcast write and none answers. An exception reply
is `unit, function | 0x80, code, CRC` (5 bytes). Nothing in a frame says whether it is a request or a reply,
nor how long it is: the length follows from the function code (and, for some functions, a byte count
inside the frame), which is why the splitters below need to be told which direction they read.

Pure functions and two small buffers; no IO and no clock. The line's silence (the end-of-frame marker when a
length cannot be known) is reported by the IO layer through `RequestSplitter.idle()`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "BROADCAST",
    "EXCEPTION_LENGTH",
    "MAX_ADU",
    "BadFrame",
    "ReplyScan",
    "RequestSplitter",
    "crc16",
    "crc_ok",
    "decode_adu",
    "encode_adu",
    "reply_length",
    "request_length",
    "scan_reply",
]

BROADCAST = 0
MAX_ADU = 256  # unit + PDU (at most 253 bytes) + CRC
EXCEPTION_LENGTH = 5
_ERROR_FLAG = 0x80


def _crc_table() -> tuple[int, ...]:
    # CRC-16/MODBUS: polynomial 0x8005 reflected (0xA001), initial value 0xFFFF, no final XOR.
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


class BadFrame(ValueError):
    """Bytes that are not one valid RTU frame (too short, too long, or a CRC mismatch)."""


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MODBUS of `data`; on the wire it follows the data low byte first."""
    crc = 0xFFFF
    table = _CRC_TABLE
    for byte in data:
        crc = (crc >> 8) ^ table[(crc ^ byte) & 0xFF]
    return crc


def encode_adu(unit: int, pdu: bytes) -> bytes:
    """The RTU frame carrying `pdu` to (or from) `unit`: the unit byte, the PDU, then the CRC."""
    if not 0 <= unit <= 255:
        raise ValueError(f"unit id {unit} is outside 0..255")
    if not 1 <= len(pdu) <= MAX_ADU - 3:
        raise ValueError(f"a PDU holds 1..{MAX_ADU - 3} bytes, not {len(pdu)}")
    body = bytes((unit,)) + pdu
    crc = crc16(body)
    return body + bytes((crc & 0xFF, crc >> 8))


def crc_ok(adu: bytes | bytearray | memoryview) -> bool:
    """Whether the last two bytes are the CRC of the rest (a frame of at least 4 bytes)."""
    if len(adu) < 4:
        return False
    crc = crc16(adu[:-2])
    return adu[-2] == crc & 0xFF and adu[-1] == crc >> 8


def decode_adu(adu: bytes | bytearray) -> tuple[int, bytes]:
    """(unit, PDU) of one complete frame; BadFrame when the length or the CRC is wrong."""
    if not 4 <= len(adu) <= MAX_ADU:
        raise BadFrame(f"an RTU frame has 4..{MAX_ADU} bytes, not {len(adu)}")
    if not crc_ok(adu):
        raise BadFrame(f"CRC mismatch in {bytes(adu).hex(' ')}")
    return adu[0], bytes(adu[1:-2])


# ---------------------------------------------------------------------------------------------------------------
# lengths


def reply_length(request_pdu: bytes) -> int:
    """The frame length of a normal (non-exception) reply to this request PDU (functions 1-6, 15, 16).

    Knowing it lets a master take a reply as complete at its last byte instead of waiting 3.5 characters
    of silence. ValueError for a function this master does not send.
    """
    function = request_pdu[0]
    if function in (1, 2):  # unit, function, byte count, ceil(count / 8) bytes of bits, CRC
        return 5 + (int.from_bytes(request_pdu[3:5], "big") + 7) // 8
    if function in (3, 4):  # unit, function, byte count, 2 bytes per register, CRC
        return 5 + 2 * int.from_bytes(request_pdu[3:5], "big")
    if function in (5, 6, 15, 16):  # unit, function, address, value or quantity, CRC
        return 8
    raise ValueError(f"no reply length known for function {function}")


# Request frame lengths by function: a fixed length, or (position of a byte count, length without its data).
_REQUEST_FIXED = {1: 8, 2: 8, 3: 8, 4: 8, 5: 8, 6: 8, 7: 4, 8: 8, 11: 4, 12: 4, 17: 4, 22: 10}
_REQUEST_COUNTED = {15: (6, 9), 16: (6, 9), 23: (10, 13)}


def request_length(head: bytes | bytearray) -> int | None:
    """The frame length of the request that begins `head`: None while too few bytes say it, 0 if no request
    can begin so (an unknown function code: the first byte is garbage)."""
    if len(head) < 2:
        return None
    function = head[1]
    if function in _REQUEST_FIXED:
        return _REQUEST_FIXED[function]
    if function in _REQUEST_COUNTED:
        at, base = _REQUEST_COUNTED[function]
        return None if len(head) <= at else base + head[at]
    return 0


# ---------------------------------------------------------------------------------------------------------------
# a slave's side: requests out of a byte stream


class RequestSplitter:
    """Cuts a byte stream into request frames, dropping garbage one byte at a time until a frame fits.

    A frame is taken as soon as its length is known and its CRC matches, so back-to-back frames split
    without waiting for silence. A byte that cannot begin a request for one of `units` (unit 0 always
    counts: broadcast) is garbage. Call `idle()` when the line has been silent for 3.5 characters: whatever
    is left is then no frame's beginning, and a frame may still hide behind a false start in it.
    """

    def __init__(self, units: frozenset[int] | None = None) -> None:
        self._units = None if units is None else units | {BROADCAST}
        self._buffer = bytearray()
        self.junk = 0  # bytes dropped as garbage so far
        self.crc_errors = 0  # whole-length candidates that failed their CRC (corrupt, or garbage looking like one)

    @property
    def pending(self) -> int:
        """Bytes held that may still begin a frame."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[bytes]:
        """Add received bytes; every complete request frame found, in order."""
        self._buffer += data
        return self._extract(silent=False)

    def idle(self) -> list[bytes]:
        """The line went silent: frames that were hiding behind garbage, and the rest dropped as garbage."""
        return self._extract(silent=True)

    def _extract(self, *, silent: bool) -> list[bytes]:
        frames: list[bytes] = []
        buf = self._buffer
        while buf:
            if self._units is not None and buf[0] not in self._units:
                length: int | None = 0
            else:
                length = request_length(buf)
            if length is None:  # too few bytes to tell the length
                if not silent:
                    break
            elif length and len(buf) >= length:
                if crc_ok(buf[:length]):
                    frames.append(bytes(buf[:length]))
                    del buf[:length]
                    continue
                self.crc_errors += 1
            elif length and not silent:  # a frame still arriving
                break
            del buf[:1]  # garbage, or a false start: resync one byte further on
            self.junk += 1
        return frames


# ---------------------------------------------------------------------------------------------------------------
# a master's side: the reply to the request in flight


@dataclass(frozen=True, slots=True)
class ReplyScan:
    """What a receive buffer holds of the reply a master awaits.

    `adu`: the reply (CRC checked; an exception reply is 5 bytes), or None while it is not (all) there.
    `skipped`: bytes before the reply, or before the first place it may still begin when `adu` is None;
    they are garbage and can be dropped. `corrupt`: places where a reply of the right unit, function and
    length sat with a wrong CRC.
    """

    adu: bytes | None
    skipped: int
    corrupt: int


def scan_reply(buffer: bytes | bytearray, unit: int, function: int, length: int) -> ReplyScan:
    """Find the reply of `unit` to `function` (normal length `length`) in a receive buffer, past any garbage.

    Every offset is tried, so garbage in front never hides the reply. A valid frame of this unit and
    function but of another length (a late reply to an earlier request with another count) is skipped.
    """
    n = len(buffer)
    corrupt = 0
    first_open: int | None = None  # the first offset whose candidate is still incomplete
    for i in range(n):
        if buffer[i] != unit:
            continue
        if i + 1 == n:
            first_open = i if first_open is None else first_open
            break
        got = buffer[i + 1]
        if got == function | _ERROR_FLAG:
            want = EXCEPTION_LENGTH
        elif got == function:
            want = length
            own = _counted_length(buffer, i, function)
            if own is not None and own != want and i + own <= n and crc_ok(buffer[i : i + own]):
                continue  # a whole, valid frame that answers something else
        else:
            continue
        if n - i < want:
            first_open = i if first_open is None else first_open
            continue
        if crc_ok(buffer[i : i + want]):
            return ReplyScan(bytes(buffer[i : i + want]), i, corrupt)
        corrupt += 1
    return ReplyScan(None, n if first_open is None else first_open, corrupt)


def _counted_length(buffer: bytes | bytearray, i: int, function: int) -> int | None:
    """A read reply's own length from its byte count (functions 1-4), if that byte is there."""
    if function in (1, 2, 3, 4) and i + 2 < len(buffer):
        return 5 + buffer[i + 2]
    return None
